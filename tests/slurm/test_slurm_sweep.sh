#!/usr/bin/env bash
# The Slurm test (ctest label slurm): starts a real single-node cluster (cluster.sh), submits a
# 4-task sweep with `mscs-twin sweep --slurm`, waits for its merge job, and checks that the merged
# results equal a local run of the same sweep byte for byte.
#   test_slurm_sweep.sh MSCS_TWIN CONFIG
# Exit 77 (ctest: skipped) when Slurm is not installed, unless TWIN_REQUIRE_SLURM=1 (CI).
set -euo pipefail
mscs=$1 config=$2
here=$(cd "$(dirname "$0")" && pwd)
PATH=$PATH:/usr/sbin:/sbin
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null ||
   ! command -v sbatch >/dev/null; then
  if [[ ${TWIN_REQUIRE_SLURM:-0} == 1 ]]; then
    echo "slurm test: slurmctld, slurmd, slurm-client or munge is not installed" >&2
    exit 1
  fi
  echo "slurm test skipped: install slurmctld slurmd slurm-client munge (ci/install-deps does)"
  exit 77
fi
work=$(mktemp -d /tmp/twslurm.XXXXXX)  # short: the daemons' socket paths live under it
chmod 755 "$work"                       # munged wants its socket's folders searchable by all
cleanup() {
  "$here/cluster.sh" stop "$work/c" >/dev/null 2>&1 || true
  rm -rf "$work"
}
trap cleanup EXIT
conf=$("$here/cluster.sh" start "$work/c")  # a failed start ends the test here (set -e)
eval "$conf"
cd "$work"
"$mscs" sweep --config "$config" --out "$work/slurm" --slurm --array-size 4 --partition debug
# The array, then the merge job that depends on it; a failed task leaves the merge pending with
# DependencyNeverSatisfied, which ends the wait at once.
deadline=$((SECONDS + 900))
while true; do
  queue=$(squeue -h -o '%i %r') || { echo "slurm test: squeue failed" >&2; exit 1; }
  [[ -n $queue ]] || break
  if grep -q DependencyNeverSatisfied <<< "$queue"; then
    echo "slurm test: an array task failed" >&2
    tail -n 5 "$work"/slurm/slurm/logs/* >&2 || true
    exit 1
  fi
  if ((SECONDS > deadline)); then
    echo "slurm test: the jobs did not finish in 900 s" >&2
    squeue >&2
    exit 1
  fi
  sleep 1
done
if [[ ! -f $work/slurm/results.csv ]]; then
  echo "slurm test: the merge job wrote no results.csv" >&2
  tail -n 5 "$work"/slurm/slurm/logs/* >&2 || true
  exit 1
fi
# The same sweep run here (2 threads a cell, where the tasks had 1).
"$mscs" sweep --config "$config" --out "$work/local" --jobs 1 --threads 2
"$mscs" sweep merge "$work/local" --out "$work/local_merged" --without-timings
"$mscs" sweep merge "$work/slurm" --out "$work/slurm_merged" --without-timings
cmp "$work/local_merged/results.csv" "$work/slurm_merged/results.csv"
cmp "$work/local_merged/results.json" "$work/slurm_merged/results.json"
rows=$(($(wc -l < "$work/slurm_merged/results.csv") - 1))
[[ $rows -eq 4 ]] || { echo "slurm test: $rows rows, expected 4" >&2; exit 1; }
if grep -q ',missing,\|,failed,' "$work/slurm_merged/results.csv"; then
  echo "slurm test: cells missing or failed" >&2
  exit 1
fi
echo "slurm test: 4 array tasks + merge job; merged results equal the local run byte for byte"
