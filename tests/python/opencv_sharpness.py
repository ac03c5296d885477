"""Reference sharpness: the variance of cv2.Laplacian(gray, cv2.CV_64F) over the squared mean of
gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), of RGB PNGs, one number per line (0 for a black
image).

usage: opencv_sharpness.py PNG..."""
import sys

import cv2

for path in sys.argv[1:]:
    rgb = cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB)
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    mean = float(gray.mean())
    variance = float(cv2.Laplacian(gray, cv2.CV_64F).var())
    print(repr(variance / (mean * mean) if mean > 0 else 0.0))
