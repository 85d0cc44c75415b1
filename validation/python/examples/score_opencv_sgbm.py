"""OpenCV's StereoSGBM (Python) on a frame of the bench, scored against the exact disparity.

    PYTHONPATH=build/python /usr/bin/python3 validation/python/examples/score_opencv_sgbm.py

The twin's views are converged and distorted, not rectified: SGBM here matches the raw views,
which is what a naive pipeline would do; `mscs-twin reconstruct` rectifies first.
"""
import json
import sys

import cv2
import numpy as np

import mscs_twin


def main(argv):
    binning = int(argv[1]) if len(argv) > 1 else 2
    bench = mscs_twin.Bench.default(set={"rig.sensor.binning": binning})
    frame = bench.render(0)
    left = cv2.cvtColor(frame.left, cv2.COLOR_RGB2GRAY)
    right = cv2.cvtColor(frame.right, cv2.COLOR_RGB2GRAY)
    # The exact disparity's range, rounded out to SGBM's multiple of 16.
    d = frame.disparity[np.isfinite(frame.disparity)]
    lo, hi = int(np.floor(d.min())), int(np.ceil(d.max()))
    count = max(16, (hi - lo + 15) // 16 * 16)
    sgbm = cv2.StereoSGBM_create(minDisparity=lo, numDisparities=count, blockSize=5,
                                 P1=8 * 25, P2=32 * 25, uniquenessRatio=5,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    raw = sgbm.compute(left, right).astype(np.float32) / 16.0  # fixed point, 4 fractional bits
    raw[raw < lo] = np.nan  # SGBM's invalid (minDisparity - 1)
    figures = mscs_twin.score.disparity(frame, raw)
    print(json.dumps({"disparity_range_px": [lo, hi], "score": figures}, indent=1))
    return figures


if __name__ == "__main__":
    main(sys.argv)
