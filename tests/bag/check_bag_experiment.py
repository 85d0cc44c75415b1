#!/usr/bin/python3
"""`experiment registration --bag` against the same experiment rendering its frames.

One frame of the built-in sequence goes to a bag (`render --bag`); the experiment runs on the
scene and on the bag. The pipeline sees the same pixels, so the estimates are byte-equal; the
truth comes back from /tf as a quaternion in metres, so the errors agree to 1e-9 (relative, or
absolute below 1), timings aside.

Usage: check_bag_experiment.py MSCS_TWIN SOURCE_DIR WORK_DIR
"""
import filecmp
import json
import os
import shutil
import subprocess
import sys

REL_TOL = 1e-9  # the truth's round trip through a quaternion and metres


def run(cmd):
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if p.returncode != 0:
        sys.exit("command failed (%d): %s\n%s%s" % (p.returncode, " ".join(cmd), p.stdout, p.stderr))


def differences(x, y, path=""):
    if isinstance(x, dict):
        if set(x) != set(y):
            return ["%s: keys %s vs %s" % (path, sorted(x), sorted(y))]
        return [d for k in x if k != "ms" for d in differences(x[k], y[k], path + "/" + k)]
    if isinstance(x, list):
        if len(x) != len(y):
            return ["%s: %d vs %d entries" % (path, len(x), len(y))]
        return [d for i, (u, v) in enumerate(zip(x, y)) for d in differences(u, v, "%s[%d]" % (path, i))]
    if isinstance(x, float) or isinstance(y, float):
        return [] if abs(x - y) <= REL_TOL * max(abs(x), abs(y), 1) else ["%s: %r vs %r" % (path, x, y)]
    return [] if x == y else ["%s: %r vs %r" % (path, x, y)]


def main():
    exe, src, work = sys.argv[1:4]
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    bag = os.path.join(work, "seq.mcap")
    run([exe, "render", os.path.join(src, "scenes/skull_sequence.yaml"), "--out",
         os.path.join(work, "seq"), "--frames", "1", "--bag", bag])
    base = ["experiment", "registration", "--frames", "1", "--methods", "R+Cs+Co"]
    run([exe] + base + ["--out", os.path.join(work, "rendered"), "--json",
                        os.path.join(work, "rendered.json")])
    run([exe] + base + ["--bag", bag, "--out", os.path.join(work, "bag"), "--json",
                        os.path.join(work, "bag.json")])
    failures = differences(json.load(open(os.path.join(work, "rendered.json"))),
                           json.load(open(os.path.join(work, "bag.json"))))
    for name in sorted(os.listdir(os.path.join(work, "rendered/estimates"))):
        if not filecmp.cmp(os.path.join(work, "rendered/estimates", name),
                           os.path.join(work, "bag/estimates", name), shallow=False):
            failures.append("estimates/%s differ" % name)
    for f in failures:
        print("FAIL " + f)
    if failures:
        sys.exit("%d differences" % len(failures))
    print("experiment registration --bag: the rendered run's estimates byte for byte, its "
          "figures to %g" % REL_TOL)


if __name__ == "__main__":
    main()
