"""Depth error against the stereo baseline: three rigs converged on the same skull stand-in,
each reconstructed with its exact pinhole cameras and scored against the exact depth.

    PYTHONPATH=build/python /usr/bin/python3 validation/python/examples/sweep_baseline.py out.png

The default scene's rig with rig.baseline_mm in place of its convergence distance, the half
angle chosen so that the optical axes still cross at the skull (499.82 mm): what a longer
baseline buys in depth before any optics are bought. Figures per baseline on stdout (JSON).
"""
import json
import math
import os
import pathlib
import sys
import tempfile

import matplotlib
matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt
import numpy as np

import mscs_twin

SCENE = pathlib.Path(__file__).resolve().parents[3] / "scenes" / "default.yaml"
CONVERGENCE_MM = 499.82
BASELINES_MM = (80.0, 122.74, 170.0)


def scene_with_baseline(text, baseline_mm):
    half_angle = math.degrees(math.atan(baseline_mm / 2 / CONVERGENCE_MM))
    lines = []
    for line in text.splitlines():
        if line.strip().startswith("convergence_distance_mm:"):
            line = "  baseline_mm: %.4f" % baseline_mm
        elif line.strip().startswith("convergence_half_angle_deg:"):
            line = "  convergence_half_angle_deg: %.6f" % half_angle
        lines.append(line)
    return "\n".join(lines) + "\n"


def main(argv):
    plot = argv[1] if len(argv) > 1 else "sweep_baseline.png"
    text = SCENE.read_text()
    figures = []
    with tempfile.TemporaryDirectory() as tmp:
        for b in BASELINES_MM:
            frame = mscs_twin.Bench.from_yaml(scene_with_baseline(text, b)).render(0)
            calib = os.path.join(tmp, "pinhole_%g.yaml" % b)
            mscs_twin.exact_pinhole_calibration(frame, calib)
            rec = mscs_twin.pipeline.reconstruct(frame.left, frame.right, calib, block_size=5)
            # The cloud is in the rectified left camera's frame: back to cam_left for the score.
            r = np.asarray(rec["rectified_from_left"])[:3, :3]
            cloud = dict(rec["cloud"], points=(rec["cloud"]["points"] @ r).astype(np.float32))
            s = mscs_twin.score.depth_cloud(frame, cloud)
            figures.append(dict(s, baseline_mm=b))
            print(json.dumps({"baseline_mm": b, "rmse_mm": s["rmse"],
                              "median_abs_mm": s["median_abs"],
                              "valid_fraction": s["valid_fraction"]}))
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    x = [f["baseline_mm"] for f in figures]
    ax.plot(x, [1000 * f["rmse"] for f in figures], "o-", label="RMSE")
    ax.plot(x, [1000 * f["median_abs"] for f in figures], "s-", label="median |error|")
    ax.set_xlabel("baseline (mm), axes converged at %.0f mm" % CONVERGENCE_MM)
    ax.set_ylabel("depth error (µm)")
    ax.set_title("Exact pinhole cameras, SGBM: depth error against baseline")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(plot)
    return figures


if __name__ == "__main__":
    main(sys.argv)
