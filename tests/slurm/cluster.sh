#!/usr/bin/env bash
# Start/stop a throw-away single-node Slurm cluster (munged + slurmctld + slurmd)
# on localhost. Everything (keys, sockets, config, state, logs, pid files) lives in
# STATE_DIR, so it never touches /etc/slurm, /etc/munge or a system cluster and
# needs no systemd. Needs Debian packages: munge slurmctld slurmd slurm-client.
#
#   tests/slurm/cluster.sh start STATE_DIR   # prints: export SLURM_CONF=STATE_DIR/slurm.conf
#   tests/slurm/cluster.sh stop  STATE_DIR   # idempotent, safe after a failed start
set -euo pipefail

usage() { echo "usage: $0 start|stop STATE_DIR" >&2; exit 2; }
[[ $# -eq 2 ]] || usage
cmd=$1 dir=$2
PATH=$PATH:/usr/sbin:/sbin   # munged/slurmd/slurmctld live in sbin

log() { echo "cluster.sh: $*" >&2; }

# Pid in file $1 is alive and ours (its command line names STATE_DIR), so a stale
# pid file never makes us signal an unrelated process.
alive() { [[ -s $1 ]] && grep -qF "$dir/" "/proc/$(cat "$1")/cmdline" 2>/dev/null; }
# Not exited; a zombie (exited, not yet reaped) has an empty cmdline.
running() { grep -q . "/proc/$1/cmdline" 2>/dev/null; }

# SIGTERM the daemons whose pid files are given, wait (up to 15 s each) for exit.
stop_pids() {
  local f p pids=()
  for f in "$@"; do
    if alive "$f"; then p=$(cat "$f") && kill -TERM "$p" 2>/dev/null && pids+=("$p"); fi
  done
  for p in ${pids[@]+"${pids[@]}"}; do
    for _ in $(seq 150); do running "$p" || break; sleep 0.1; done
    if running "$p"; then log "SIGKILL $p"; kill -KILL "$p" 2>/dev/null || true; fi
    # Best effort: let PID 1 reap the zombie (some container inits take ~1.5 s).
    for _ in $(seq 50); do [[ -e /proc/$p ]] || break; sleep 0.1; done
  done
  rm -f "$@"
}

kill_tree() { local c; for c in $(pgrep -P "$1" || true); do kill_tree "$c"; done; kill -KILL "$1" 2>/dev/null || true; }

do_stop() {
  [[ -d $dir ]] || return 0
  dir=$(cd "$dir" && pwd)
  export SLURM_CONF=$dir/slurm.conf
  # Cancel jobs first so slurmstepd/job processes end with the cluster.
  if alive "$dir/slurmctld.pid"; then
    timeout 10 scancel --user="$(id -un)" 2>/dev/null || true
    for _ in $(seq 50); do
      [[ -z $(timeout 5 squeue -h -o %i 2>/dev/null) ]] && break; sleep 0.2
    done
  fi
  stop_pids "$dir/slurmd.pid" "$dir/slurmctld.pid"
  # slurmsteps left behind (e.g. slurmd crashed) still hold our slurmd.log open.
  local p
  for p in $(pgrep -x slurmstepd || true); do
    readlink "/proc/$p"/fd/* 2>/dev/null | grep -qxF "$dir/slurmd.log" && kill_tree "$p"
  done
  stop_pids "$dir/munge/munged.pid"
}

fail() {
  log "start failed: $*"
  local f
  for f in "$dir"/munge/munged.log "$dir"/slurmctld.log "$dir"/slurmd.log; do
    [[ -f $f ]] && { echo "==> $f <==" >&2; tail -n 25 "$f" >&2; }
  done
  do_stop >/dev/null 2>&1 || true   # leave no half-started daemons behind
  exit 1
}

# A TCP port nobody listens on (the caller may run several clusters or a real one).
free_port() {
  local p
  for _ in $(seq 100); do
    p=$((20000 + RANDOM % 20000))
    ss -Htln "sport = :$p" 2>/dev/null | grep -q . || { echo "$p"; return; }
  done
  fail "no free port found"
}

# wait_for WHAT SECONDS CMD...: poll CMD until it succeeds, saying what we wait for.
wait_for() {
  local what=$1 end=$((SECONDS + $2)); shift 2
  log "waiting for $what (up to $((end - SECONDS))s)"
  until "$@" >/dev/null 2>&1; do
    ((SECONDS < end)) || fail "timed out waiting for $what"
    sleep 0.2
  done
}

do_start() {
  mkdir -p "$dir"
  dir=$(cd "$dir" && pwd)   # absolute: slurm.conf paths must be absolute
  for f in munge/munged.pid slurmctld.pid slurmd.pid; do
    alive "$dir/$f" && { log "already running ($dir/$f)"; exit 1; }
  done
  # Fresh state every time; only remove what we create ourselves.
  rm -rf "$dir"/munge "$dir"/ctld "$dir"/spool "$dir"/slurm*.log "$dir"/slurm*.pid "$dir"/slurm.conf
  # munged refuses group/world-writable dirs and wants a+x on the socket dir.
  chmod go-w "$dir"
  mkdir -m 0755 "$dir/munge" && mkdir -p "$dir/ctld" "$dir/spool"
  local m=$dir/munge user node ctldport slurmdport
  mungekey --create --keyfile="$m/munge.key" 2>/dev/null \
    || dd if=/dev/urandom of="$m/munge.key" bs=1 count=1024 status=none
  chmod 0400 "$m/munge.key"
  munged --socket="$m/munge.socket" --key-file="$m/munge.key" --pid-file="$m/munged.pid" \
    --log-file="$m/munged.log" --seed-file="$m/munged.seed" || fail "munged did not start"
  wait_for "munged socket" 10 munge --socket="$m/munge.socket" -n

  user=$(id -un)
  node=$(hostname -s 2>/dev/null || echo localhost)
  ctldport=$(free_port); slurmdport=$(free_port)
  while [[ $slurmdport == "$ctldport" ]]; do slurmdport=$(free_port); done
  : >"$dir/plugstack.conf"   # otherwise /etc/slurm/plugstack.conf is read
  # 127.0.0.1 everywhere: no dependence on the hostname resolving.
  # config_overrides: trust CPUs/RealMemory below instead of hwloc (else node INVAL).
  cat >"$dir/slurm.conf" <<EOF
ClusterName=testcluster
SlurmctldHost=$node(127.0.0.1)
SlurmctldPort=$ctldport
SlurmdPort=$slurmdport
SlurmUser=$user
SlurmdUser=$user
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$m/munge.socket
StateSaveLocation=$dir/ctld
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
PlugStackConfig=$dir/plugstack.conf
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
ReturnToService=2
SlurmdParameters=config_overrides
MailProg=/bin/true
KillWait=5
NodeName=$node NodeAddr=127.0.0.1 NodeHostname=$node CPUs=$(nproc) RealMemory=1000 State=UNKNOWN
PartitionName=debug Nodes=$node Default=YES MaxTime=INFINITE State=UP
EOF
  export SLURM_CONF=$dir/slurm.conf
  slurmctld -f "$SLURM_CONF" || fail "slurmctld did not start"
  wait_for "slurmctld to answer" 30 scontrol ping
  slurmd -f "$SLURM_CONF" -N "$node" || fail "slurmd did not start"
  wait_for "node $node to be idle" 60 bash -c '[[ $(sinfo -h -n "$1" -o %T) == idle ]]' _ "$node"
  echo "export SLURM_CONF=$SLURM_CONF"
}

case $cmd in
  start) do_start ;;
  stop) do_stop ;;
  *) usage ;;
esac
