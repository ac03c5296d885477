"""Reference sharpness: cv2.Laplacian(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var()
of RGB PNGs, one number per line.

usage: opencv_sharpness.py PNG..."""
import sys

import cv2

for path in sys.argv[1:]:
    rgb = cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB)
    print(repr(float(cv2.Laplacian(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var())))
