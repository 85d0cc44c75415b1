#!/usr/bin/env python3
"""Every option of every mscs-twin command at its extremes.

The options are read from the parser itself (`mscs-twin --options-json`), so a new option is
covered without anyone adding it here. Each command runs from a small valid invocation (BASE,
on a 64 x 64 render and other small fixtures made first); each case changes one option:

  numeric  0, -1, a huge value, NaN, +inf and -inf (each of an option's values when it takes
           several); the option must state its range (`in [min, max]` in --help)
  path     a missing file, a folder and an empty file (outputs: a folder, a path in a missing
           folder and an empty file)
  choice   a word that is not one of the choices
  text     a nonsense word and an empty string
  flag     given

Each case must end within the time limit with exit 0, or with one error line on stderr and an
exit code in 1..127 (no signal) that is not an internal error (a command that fails after it
began its work may have logged progress lines before that line: the error is the one line that
starts with "mscs-twin:", and the last); a case that fails leaves its output folder empty (no
partial output). The command that a base needs but that is missing here, an
option with no range, and a case that was not run all fail the test.

An option that several commands share (one binder) gets every value on the first command that
has it; on the others, the first value the parser let through there (each option of each command
does its work at least once). --full tries every value on every command.

Usage: enumerate_cli.py MSCS_TWIN SOURCE_DIR WORK_DIR [--jobs N] [--timeout S]
           [--only CMD_OR_GROUP,...] [--skip CMD_OR_GROUP,...] [--fixtures-exe RELEASE_MSCS_TWIN] [--reuse-fixtures]
           [--full] [--times FILE]
The sanitizer build (ci/sanitize) runs it with the Release build's fixtures. --only defaults to
$TWIN_ENUMERATION_ONLY: .ci/run sets it for the Release run to the commands the sanitizer run
leaves out, so that CI tries each command once (a command alone, ctest, tries them all).
"""
import argparse
import concurrent.futures
import json
import os
import re
import shutil
import subprocess
import sys
import time

HUGE = "99999999999999999999"
NUMBERS = ["0", "-1", HUGE, "nan", "inf", "-inf"]
# Outputs: a path the command creates.
OUTPUTS = {"--out", "--json", "--junit", "--markdown", "--overlay", "--snapshot", "--cache"}
# TEXT options that are not paths (the rest are).
WORDS = {"--set", "--board", "--shard", "--partition", "--time", "--size", "--layers", "--only",
         "--bregma", "--lambda", "--dorsal", "--cell", "--methods", "--object"}
SMALL = ["--set", "rig.sensor.width_px=128", "--set", "rig.sensor.height_px=128"]
# The experiments calibrate on the twin's boards first: a quarter of the rig's resolution.
QUARTER = ["--set", "rig.sensor.binning=8"]
# Bases that end in a clean refusal, with what it says: their inputs are too small to calibrate
# or register (the calibration commands get one frame's images as boards; the registration
# experiment's stage images at a quarter resolution do not register). The options are still
# read, checked and used up to there.
REFUSED_BASES = {
    "calibrate linear": "the step-height sequence needs at least two steps",
    "calibrate pinhole": "the board was found in both images of only 0 pairs",
    "experiment registration": "does not register to image",
}


def base_commands(fx, src):
    """The small valid invocation of every command; {O} is the case's output folder."""
    r64, f64 = fx["r64"], fx["r64"] + "/frame_0000"
    frame = fx["r"] + "/frame_0000"
    exp = fx["exp"]
    pair64 = ["--left", f64 + "/left.png", "--right", f64 + "/right.png"]
    pair = ["--left", frame + "/left.png", "--right", frame + "/right.png"]
    model = src + "/assets/locate/model.pt"
    photo = src + "/assets/real_skull_photos/IMG_3024.png"  # one that locate finds
    truth = src + "/assets/real_skull_photos/truth.csv"
    sgbm64 = ["--num-disparities", "16", "--min-disparity", "-8"]
    return {
        "render": ["--out", "{O}/r", "--frames", "1"] + SMALL,
        "disparity": pair64 + ["--out", "{O}/d.tiff"] + sgbm64,
        "reconstruct": pair + ["--calib", exp + "/calib_linear.yaml", "--out", "{O}/rec"],
        "calibrate linear": ["--board-left", f64 + "/left.png", "--board", "9x6", "--square-mm",
                             "1", "--step-left", f64 + "/left.png", "--step-right",
                             f64 + "/right.png", "--heights-mm", "0", "--out", "{O}/c.yaml"],
        "calibrate pinhole": pair64 + ["--board", "9x6", "--square-mm", "1", "--out",
                                       "{O}/c.yaml"],
        "register": ["--cloud", exp + "/cloud_b_frame0.ply", "--model",
                     exp + "/cloud_a_same_skull.ply", "--json", "{O}/r.json",
                     "--ransac-iterations", "2000"],
        "skull": ["--seed", "3", "--grid", "24", "--texture-rows", "64", "--out", "{O}/s"],
        "experiment step-height": ["--out", "{O}/e", "--json", "{O}/e.json", "--captures", "2"]
        + QUARTER,
        "experiment resolution": ["--out", "{O}/e", "--json", "{O}/e.json", "--captures", "2"]
        + QUARTER,
        "experiment depth-map": ["--out", "{O}/e", "--json", "{O}/e.json"] + QUARTER,
        "experiment specular": ["--out", "{O}/e", "--json", "{O}/e.json", "--specular", "0.3",
                                "--shininess", "40"] + QUARTER,
        "experiment registration": ["--out", "{O}/e", "--json", "{O}/e.json", "--frames", "1",
                                    "--methods", "R"] + QUARTER,
        "experiment fidelity": ["--skulls", fx["ct"] + "/A_J_", "--out", "{O}/e", "--json",
                                "{O}/e.json"],
        "experiment segmentation": ["--model", model, "--data", fx["ds"], "--split", "train",
                                    "--json", "{O}/e.json", "--limit", "1"],
        "experiment landmarks": ["--truth", truth, "--limit", "1", "--out", "{O}/e", "--json",
                                 "{O}/e.json"],
        "experiment colour": ["--truth", truth, "--limit", "1", "--out", "{O}/e", "--json",
                              "{O}/e.json"],
        "bench render": ["--json", "{O}/b.json", "--repeats", "1"] + SMALL,
        "bench reconstruct": ["--json", "{O}/b.json", "--repeats", "1"] + QUARTER,
        "bench register": ["--json", "{O}/b.json", "--repeats", "1"] + QUARTER,
        "bench bag": ["--json", "{O}/b.json", "--frames", "1"] + QUARTER,
        "bench stereo-pair": ["--json", "{O}/b.json", "--repeats", "1"],
        "bench segment": ["--json", "{O}/b.json", "--repeats", "1"] + QUARTER,
        "bench locate": ["--json", "{O}/b.json", "--repeats", "1", "--size", "256"],
        "bench startup": ["--json", "{O}/b.json", "--repeats", "1"],
        "bench register-table": ["--json", "{O}/b.json", "--cases", "1", "--points", "500",
                                 "--shapes", "plane"],
        "dataset": ["--config", fx["ds_config"], "--count", "1", "--out", "{O}/ds"],
        "train-seg": ["--data", fx["ds"], "--out", "{O}/m.pt", "--epochs", "1", "--iterations",
                      "1", "--batch", "1", "--crop", "32", "--eval-images", "0",
                      "--base-channels", "2", "--levels", "2"],
        "segment": ["--image", f64 + "/left.png", "--model", model, "--out", "{O}/l.png"],
        "locate": ["--image", photo, "--pixel-um", "22.21", "--json", "{O}/l.json"],
        "tune-seg": ["--model", fx["tune_model"], "--data", fx["ds"], "--images", "1"],
        "score disparity": ["--frame", f64, "--estimate", f64 + "/disparity_left.tiff"],
        "score depth": ["--frame", f64, "--estimate", f64 + "/depth_left.tiff"],
        "score segmentation": ["--frame", f64, "--estimate", f64 + "/labels_left.png"],
        "score registration": ["--sequence", fx["seq"], "--estimates",
                               exp + "/estimates/same_skull_R.json", "--model-dir", fx["skull"]],
        "ci": ["--suite", fx["suite"], "--only", "dome_disparity", "--out", "{O}/ci", "--cache",
               fx["ci_cache"]],
        "sweep": ["--config", fx["sweep"], "--out", "{O}/sw"],
        "sweep merge": [fx["sweep_out"], "--out", "{O}/m"],
        "bag": [fx["r"], "--out", "{O}/b.mcap"],
        "sweep cell": ["--config", fx["sweep"], "--out", "{O}/c", "--cell", fx["cell"]],
        "report": [exp, "--out", "{O}/rep.md"],
        "view": [f64, "--snapshot", "{O}/v.png", "--size", "64x64"],
    }


# Exit 3: a complete result that is not an answer (`locate`: a point not found; `register`: two
# verified poses). Its files are the result, not partial output.
RESULT_NOT_ANSWER = 3


def run(cmd, timeout, cwd=None, env=None):
    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=timeout,
                           cwd=cwd, text=True, errors="replace", env=env)
        return p.returncode, p.stdout, p.stderr, time.monotonic() - t0
    except subprocess.TimeoutExpired:
        return None, "", "", time.monotonic() - t0


def make_fixtures(exe, src, work, timeout, reuse):
    if not reuse:
        shutil.rmtree(os.path.join(work, "fix"), ignore_errors=True)
    fx = {k: os.path.join(work, "fix", k) for k in
          ["r64", "r", "exp", "ct", "ds", "sweep_out", "skull", "seq"]}
    os.makedirs(os.path.join(work, "fix"), exist_ok=True)
    steps = [
        ["render", "--out", fx["r64"], "--frames", "2"] + SMALL,
        ["render", "--out", fx["r"], "--frames", "1"],
        ["experiment", "registration", "--frames", "1", "--methods", "R", "--out", fx["exp"],
         "--json", fx["exp"] + ".json"],
        ["skull", "--ct", src + "/assets/mouse_ct/strains/A_J_.nii.gz", "--landmarks",
         src + "/assets/mouse_ct/strains/A_J_.mrk.json", "--bregma", "13", "--lambda", "16",
         "--out", fx["ct"] + "/A_J_"],
    ]
    # The built-in sequence's first frame with the specimen's folder (score registration).
    steps.append(["skull", "--seed", "5", "--out", fx["skull"]])
    seq = open(os.path.join(src, "scenes/skull_sequence.yaml")).read()
    seq = seq.replace("    seed: 5\n", "    folder: " + fx["skull"] + "\n")
    open(os.path.join(work, "fix/seq.yaml"), "w").write(seq)
    steps.append(["render", os.path.join(work, "fix/seq.yaml"), "--frames", "1", "--out",
                  fx["seq"]] + SMALL)
    # A dataset of two small samples (the surgical field at 128 x 72).
    scene = open(os.path.join(src, "scenes/surgical_field.yaml")).read()
    scene = scene.replace("width_px: 1920, height_px: 1080", "width_px: 256, height_px: 144")
    open(os.path.join(work, "fix/field.yaml"), "w").write(scene)
    config = open(os.path.join(src, "scenes/dataset.yaml")).read()
    config = re.sub(r"(?m)^base_scene: .*$", "base_scene: field.yaml", config)
    config = config.replace("ct_dir: ../assets", "ct_dir: " + src + "/assets")
    config = re.sub(r"(?m)^  ct_fraction: .*$", "  ct_fraction: 0.0", config)
    config = re.sub(r"(?m)^test_fraction: .*$", "test_fraction: 0.0", config)
    fx["ds_config"] = os.path.join(work, "fix/dataset.yaml")
    open(fx["ds_config"], "w").write(config)
    steps.append(["dataset", "--config", fx["ds_config"], "--count", "2", "--out", fx["ds"]])
    fx["tune_model"] = os.path.join(work, "fix/tune.pt")
    steps.append(["train-seg", "--data", fx["ds"], "--out", fx["tune_model"], "--epochs", "1",
                  "--iterations", "1", "--batch", "1", "--crop", "32", "--eval-images", "0",
                  "--base-channels", "2", "--levels", "2"])
    # The small sweep cut to one cell: options that let the sweep run run it once a case.
    fx["sweep"] = os.path.join(work, "fix/sweep_one_cell.yaml")
    sweep = open(os.path.join(src, "tests/data/sweep_small.yaml")).read()
    sweep = sweep.replace("values: [110, 135]", "values: [110]").replace("values: [6, 8]",
                                                                          "values: [6]")
    assert sweep.count("values: [") == 2 and "110, 135" not in sweep and "6, 8" not in sweep
    open(fx["sweep"], "w").write(sweep)
    steps.append(["sweep", "--config", fx["sweep"], "--out", fx["sweep_out"]])
    # The project's suite, one scenario, its render cached first.
    fx["suite"] = os.path.join(src, "scenes/ci_suite.yaml")
    fx["ci_cache"] = os.path.join(work, "fix/ci_cache")
    steps.append(["ci", "--suite", fx["suite"], "--only", "dome_disparity", "--out",
                  os.path.join(work, "fix/ci"), "--cache", fx["ci_cache"]])
    done = os.path.join(work, "fix/done")
    if not reuse or not os.path.exists(done):
        for s in steps:
            rc, out, err, _ = run([exe] + s, timeout * 4)
            if rc != 0:
                sys.exit("fixture failed: mscs-twin %s\n%s" % (" ".join(s), err))
        open(done, "w").close()
    # A cell of the sweep (its key).
    fx["cell"] = sorted(f[:-5] for f in os.listdir(fx["sweep_out"] + "/cells")
                        if f.endswith(".json"))[0]
    return fx


def cases(options, bases):
    """(command, option, value label, argv) for every case; and the problems found."""
    out, problems = [], []
    by_command = {}
    for o in options:
        by_command.setdefault(o["command"], []).append(o)
    for command, opts in by_command.items():
        if not command:
            continue
        if command not in bases:
            problems.append("%s: no base invocation in tests/enumerate_cli.py" % command)
            continue
        base = bases[command]
        out.append((command, "(base)", "", base))
        for o in opts:
            name, typ = o["name"], o["type"]
            kind = typ.split(":")[0]
            items = max(1, o["items"]) if o["items"] < 1000 else 1
            if o["flag"]:
                out.append((command, name, "given", with_option(base, o, None)))
                continue
            if kind in ("INT", "UINT", "FLOAT"):
                if "in [" not in typ:
                    problems.append("%s %s: a numeric option with no range" % (command, name))
                for v in NUMBERS:
                    out.append((command, name, v, with_option(base, o, [v] * items)))
            elif "{" in typ:
                out.append((command, name, "wrong word", with_option(base, o, ["nonsense"] * items)))
            elif name in WORDS:
                out.append((command, name, "wrong word", with_option(base, o, ["nonsense"] * items)))
                out.append((command, name, "empty", with_option(base, o, [""] * items)))
            elif kind == "TEXT" or typ == "":
                if name in OUTPUTS:
                    values = [("folder", "{D}"), ("in a missing folder", "{O}/no/such/x"),
                              ("empty file", "{E}")]
                else:
                    values = [("missing", "{O}/missing"), ("folder", "{D}"), ("empty file", "{E}")]
                for label, v in values:
                    out.append((command, name, label, with_option(base, o, [v] * items)))
            else:
                problems.append("%s %s: type %r not classified" % (command, name, typ))
    return out, problems


def with_option(base, o, values):
    """`base` with option `o` set to `values` (replacing its value there), or a flag added."""
    argv = list(base)
    name = o["name"]
    if o["positional"]:
        # The first argument that is not an option or an option's value.
        i = 0
        while i < len(argv) and argv[i].startswith("-"):
            i += 2
        argv[i:i + 1] = values
        return argv
    if values is None:
        return argv + [name]
    if name in argv and name != "--set":  # --set repeats: one more is added
        i = argv.index(name)
        j = i + 1
        while j < len(argv) and not argv[j].startswith("--"):
            j += 1
        argv[i + 1:j] = values
        return argv
    return argv + [name] + values


def check(exe, case, work, n, timeout, env=None):
    command, name, label, argv = case
    o = os.path.join(work, "cases", str(n))
    # The case's own folder and empty file (a command may write into or beside them).
    aux = o + ".aux"
    for d in (o, aux):
        shutil.rmtree(d, ignore_errors=True)
    os.makedirs(o)
    os.makedirs(os.path.join(aux, "adir"))
    open(os.path.join(aux, "empty"), "w").close()
    full = [exe] + command.split() + [
        a.replace("{O}", o).replace("{D}", os.path.join(aux, "adir")).replace(
            "{E}", os.path.join(aux, "empty")) for a in argv]
    rc, out, err, seconds = run(full, timeout, cwd=o, env=env)
    # Stray files the command left in its working folder count as output too.
    problem = None
    lines = [l for l in err.splitlines() if l.strip()]
    if rc is None:
        problem = "no answer within %d s" % timeout
    elif rc < 0 or rc >= 128:
        problem = "signal or crash (exit %d)" % rc
    elif "internal error" in err:
        problem = "internal error: " + (lines[-1] if lines else "")
    elif rc != 0:
        errors = [l for l in lines if l.startswith("mscs-twin:")]
        if len(errors) != 1 or lines[-1] != errors[0]:
            problem = "%d error lines on stderr for exit %d" % (len(errors), rc)
        elif os.listdir(o) and rc != RESULT_NOT_ANSWER:
            problem = "partial output: " + ", ".join(sorted(os.listdir(o))[:5])
    shutil.rmtree(o, ignore_errors=True)
    shutil.rmtree(aux, ignore_errors=True)
    return case, rc, seconds, problem, (lines[-1] if lines else "")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("exe")
    ap.add_argument("src")
    ap.add_argument("work")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=120)
    ap.add_argument("--only", default=os.environ.get("TWIN_ENUMERATION_ONLY", ""),
                    help="commands or command groups (a first word: experiment), comma-separated "
                         "(default: $TWIN_ENUMERATION_ONLY, else every command)")
    ap.add_argument("--skip", default="",
                    help="commands or command groups (a first word: experiment), comma-separated")
    ap.add_argument("--fixtures-exe", default="", help="the build that makes the fixtures")
    ap.add_argument("--reuse-fixtures", action="store_true", help="keep WORK_DIR/fix when made")
    ap.add_argument("--torch-preload", default="",
                    help="LD_PRELOAD this libtorch for the commands that may segment")
    ap.add_argument("--times", default="",
                    help="write every case's command, option, value, exit code and seconds here")
    ap.add_argument("--full", action="store_true",
                    help="every value on every command, shared options included")
    a = ap.parse_args()
    exe, src, work = os.path.abspath(a.exe), os.path.abspath(a.src), os.path.abspath(a.work)
    os.makedirs(work, exist_ok=True)
    options = json.loads(subprocess.run([exe, "--options-json"], stdout=subprocess.PIPE,
                                        check=True, text=True).stdout)
    t0 = time.monotonic()
    fx = make_fixtures(os.path.abspath(a.fixtures_exe or a.exe), src, work, a.timeout,
                       a.reuse_fixtures)
    print("fixtures: %.0f s" % (time.monotonic() - t0), flush=True)
    all_cases, problems = cases(options, base_commands(fx, src))
    only = set(filter(None, a.only.split(",")))
    if only and "--only" not in sys.argv:
        print("--only from $TWIN_ENUMERATION_ONLY: " + a.only, flush=True)
    skip = set(filter(None, a.skip.split(",")))
    todo = [c for c in all_cases if (not only or c[0] in only or c[0].split()[0] in only) and
            c[0] not in skip and c[0].split()[0] not in skip]
    covered = {(c[0], c[1]) for c in todo if c[1] != "(base)"}
    print("%d options of %d commands; %d cases" %
          (len(covered), len({c[0] for c in todo}), len(todo)), flush=True)
    # An option that several commands share (one binder: the same name and the same range) is
    # checked by the same validator and read into the same options on each: its values are tried
    # in full on the first command that has it, in the parser's order (render and disparity come
    # before the experiments that render and match many times).
    types = {(o["command"], o["name"]): o["type"] for o in options}
    # --torch-preload (the sanitizer build): the commands that may load the segmenter run with
    # libtorch preloaded, as pipeline/CMakeLists.txt explains.
    # Those that always segment, and any case of a model option (the option's own cases: the
    # other cases of e.g. reconstruct never load it, and libtorch's start costs them 2 s).
    model_options = ("--model", "--segment-model", "--init")
    torch_commands = {"segment", "locate", "train-seg", "tune-seg", "bench segment",
                      "bench locate", "bench startup", "experiment segmentation",
                      "experiment landmarks", "ci"}
    torch_env = dict(os.environ, LD_PRELOAD=a.torch_preload) if a.torch_preload else None
    types.update({(c[0], "(base)"): "" for c in todo})
    first, rest = [], []
    seen = set()
    for c in todo:
        key = (c[1], types[(c[0], c[1])], c[2])
        (rest if key in seen and not a.full and c[1] != "(base)" else first).append(c)
        seen.add(key)
    failures, seconds, exits, refused = [], [], {}, set()
    times = []
    per_command = {}  # command -> seconds of its cases

    def run_all(batch):
        with concurrent.futures.ThreadPoolExecutor(a.jobs) as pool:
            futures = [pool.submit(check, exe, c, work, n, a.timeout,
                                   torch_env if c[0] in torch_commands or c[1] in model_options
                                   else None)
                       for n, c in enumerate(batch)]
            for f in concurrent.futures.as_completed(futures):
                case, rc, s, problem, last = f.result()
                seconds.append(s)
                times.append({"command": case[0], "option": case[1], "value": case[2], "exit": rc,
                              "seconds": round(s, 3)})
                per_command.setdefault(case[0], []).append(s)
                exits[rc] = exits.get(rc, 0) + 1
                if rc == 2 and last.startswith("mscs-twin: error: %s: " % case[1]):
                    refused.add((case[1], types[(case[0], case[1])], case[2]))
                if case[1] == "(base)" and rc != 0 and (
                        case[0] not in REFUSED_BASES or REFUSED_BASES[case[0]] not in last):
                    problem = problem or "the base invocation fails: " + last
                if problem:
                    failures.append("%s %s=%s: %s\n    mscs-twin %s %s" % (
                        case[0], case[1], case[2], problem, case[0], " ".join(case[3])))
                    print("FAIL " + failures[-1], flush=True)  # at once: a run can take hours
                if len(seconds) % 200 == 0:
                    print("  %d cases run" % len(seconds), flush=True)

    run_all(first)
    # On the other commands that share such an option: the values the parser refused on the first
    # are not tried again; of the values it let through, the first in order (the one that reaches
    # the most work: 0 before -1 before huge) runs on each command, so that every option of every
    # command does its work at least once (--full: every value on every command).
    again, picked, parse_refused = [], set(), 0
    for c in rest:
        if (c[1], types[(c[0], c[1])], c[2]) in refused:
            parse_refused += 1
            continue
        if not a.full and (c[0], c[1]) in picked:
            continue
        picked.add((c[0], c[1]))
        again.append(c)
    run_all(again)
    seconds.sort()
    print("%d cases run (of the cases of options shared with a command tried first, %d refused "
          "there at parse time and %d more values left to --full); exit codes: %s; median %.2f s, "
          "slowest %.1f s a case; %.0f s in all" % (
              len(seconds), parse_refused, len(rest) - parse_refused - len(again),
              ", ".join("%s: %d" % (k, v) for k, v in sorted(exits.items(), key=str)),
              seconds[len(seconds) // 2], seconds[-1], time.monotonic() - t0))
    # Where the time goes (what to leave out of a slower build's run).
    slowest = sorted(per_command.items(), key=lambda kv: -sum(kv[1]))[:8]
    print("slowest commands: " + "; ".join(
        "%s %.0f s (%d cases, median %.2f s)" % (k, sum(v), len(v), sorted(v)[len(v) // 2])
        for k, v in slowest))
    if a.times:
        with open(a.times, "w") as f:
            json.dump(sorted(times, key=lambda t: -t["seconds"]), f, indent=0)
    for p in problems + failures:
        print("FAIL " + p)
    if problems or failures:
        sys.exit(1)
    print("every option exercised: %d options, %d cases, no crash, hang or internal error" %
          (len(covered), len(todo)))


if __name__ == "__main__":
    main()
