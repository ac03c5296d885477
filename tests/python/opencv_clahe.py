"""Reference CLAHE: OpenCV's createCLAHE(clip, (tx, ty)).apply on an 8-bit gray PNG.

usage: opencv_clahe.py IN.png OUT.png CLIP TILES_X TILES_Y"""
import sys

import cv2

src, dst, clip, tx, ty = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
img = cv2.imread(src, cv2.IMREAD_UNCHANGED)
assert img is not None and img.ndim == 2, "expected an 8-bit gray PNG"
cv2.imwrite(dst, cv2.createCLAHE(clipLimit=clip, tileGridSize=(tx, ty)).apply(img))
