#!/usr/bin/env python3
"""docs/readme_frame.png: one rendered frame with its ground truth (left and right views, the
left depth and labels), cropped about the skull. Needs python3-opencv (not a project dependency).

  build/validation/mscs-twin render scenes/surgical_sequence.yaml --frames 1 --out out/readme
  python3 docs/figures/readme_figure.py out/readme/frame_0000 docs/readme_frame.png
"""
import json
import pathlib
import sys

import cv2
import numpy as np

frame, out = pathlib.Path(sys.argv[1]), sys.argv[2]
root = pathlib.Path(__file__).resolve().parents[2]
left = cv2.imread(str(frame / "left.png"))
right = cv2.imread(str(frame / "right.png"))
depth = cv2.imread(str(frame / "depth_left.tiff"), cv2.IMREAD_UNCHANGED)
labels = cv2.imread(str(frame / "labels_left.png"), cv2.IMREAD_UNCHANGED)
# The skull's labelled pixels, with a margin: the crop of every panel.
ys, xs = np.nonzero(labels > 0)
m = 60
y0, y1 = max(0, ys.min() - m), min(left.shape[0], ys.max() + m)
x0, x1 = max(0, xs.min() - m), min(left.shape[1], xs.max() + m)
crop = lambda im: im[y0:y1, x0:x1]
# Depth: the crop's range, near bright; no hit black.
d = crop(depth).astype(np.float64)
ok = np.isfinite(d)
lo, hi = np.percentile(d[ok], 1), np.percentile(d[ok], 99)
g = np.zeros(d.shape, np.uint8)
g[ok] = np.clip(255 * (hi - d[ok]) / (hi - lo), 0, 255).astype(np.uint8)
depth_img = cv2.applyColorMap(g, cv2.COLORMAP_VIRIDIS)
depth_img[~ok] = 0
# Labels in the label table's colours (linear RGB shown as is), blended over the image.
table = json.load(open(root / "assets" / "labels.json"))["classes"]
lab = crop(labels)
col = crop(left).copy()
for c in table:
    if c["id"] == 0:
        continue
    r, gg, b = (int(255 * v) for v in c["color"])
    col[lab == c["id"]] = (0.4 * col[lab == c["id"]] + 0.6 * np.array([b, gg, r])).astype(np.uint8)


def caption(im, text):
    im = im.copy()
    cv2.putText(im, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    return im


row = np.hstack([caption(crop(left), "left"), caption(crop(right), "right"),
                 caption(depth_img, "depth (left)"), caption(col, "labels (left)")])
cv2.imwrite(out, cv2.resize(row, None, fx=1.5, fy=1.5, interpolation=cv2.INTER_LINEAR))
