"""`bench.render(i)` from Python against `mscs-twin bench render` on the same scene: the median
time a stereo pair with all its ground truth takes each way, and their ratio.

    PYTHONPATH=build/python /usr/bin/python3 validation/python/examples/bench_render.py \
        [--cli build/validation/mscs-twin] [--repeats 21] [--rounds 3]

The two alternate in rounds, so that both see the same machine; each round's C++ figure is
`bench render`'s own median over its repeats, the Python one the median of as many renders.
"""
import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time

import mscs_twin


def cli_median_ms(cli, repeats):
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "bench.json")
        subprocess.run([cli, "bench", "render", "--json", out, "--repeats", str(repeats)],
                       check=True, stdout=subprocess.DEVNULL)
        with open(out) as f:
            return json.load(f)["render"]["median_ms"]


def python_median_ms(bench, repeats):
    bench.render(0)  # warm: the first frame allocates
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        frame = bench.render(0)
        times.append((time.perf_counter() - t0) * 1e3)
        del frame
    return statistics.median(times)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cli", default=os.environ.get("MSCS_TWIN_CLI", "build/validation/mscs-twin"))
    p.add_argument("--repeats", type=int, default=21)
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args()
    bench = mscs_twin.Bench.default()
    cpp, py = [], []
    for _ in range(a.rounds):
        cpp.append(cli_median_ms(a.cli, a.repeats))
        py.append(python_median_ms(bench, a.repeats))
    c, q = statistics.median(cpp), statistics.median(py)
    print(json.dumps({"cli_median_ms": c, "python_median_ms": q, "ratio": q / c,
                      "rounds_cli_ms": cpp, "rounds_python_ms": py}, indent=1))


if __name__ == "__main__":
    main()
