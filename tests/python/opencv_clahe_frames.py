"""Baseline for the enhancement reports: OpenCV CLAHE on L of LAB (clip 2.0, 8×8 tiles) applied
to every frame of a folder, each frame on its own.

usage: opencv_clahe_frames.py IN_DIR OUT_DIR"""
import os
import sys

import cv2

src, dst = sys.argv[1], sys.argv[2]
os.makedirs(dst, exist_ok=True)
clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
for name in sorted(os.listdir(src)):
    if not name.endswith(".png"):
        continue
    bgr = cv2.imread(os.path.join(src, name))
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB)
    lab[:, :, 0] = clahe.apply(lab[:, :, 0])
    cv2.imwrite(os.path.join(dst, name), cv2.cvtColor(lab, cv2.COLOR_LAB2BGR))
