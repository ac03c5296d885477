"""Times OpenCV's RGB→LAB→CLAHE(L)→RGB on a 1280×720 frame (median of N runs), for comparison
with `cargo bench -p uw_enhance` on the same machine.

usage: time_opencv_clahe.py [RUNS]"""
import sys
import time

import cv2
import numpy as np

runs = int(sys.argv[1]) if len(sys.argv) > 1 else 100
h, w = 720, 1280
y, x = np.mgrid[0:h, 0:w].astype(np.float32)
tex = (np.sin(x * 0.05) * np.cos(y * 0.07) * 0.5 + 0.5) * 0.6 + ((x * 7 + y * 13) % 17) / 17 * 0.4
depth = 0.4 + 0.6 * y / h
rgb = np.stack([20 + 40 * tex * depth, 70 + 70 * tex * depth, 90 + 60 * tex * depth], axis=2).astype(np.uint8)
clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
print(f"opencv {cv2.__version__}, threads {cv2.getNumThreads()}")
times = []
for _ in range(runs):
    t = time.perf_counter()
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB)
    lab[:, :, 0] = clahe.apply(lab[:, :, 0])
    out = cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)
    times.append(time.perf_counter() - t)
times.sort()
print(f"LAB->CLAHE->RGB 1280x720: median {times[len(times)//2]*1e3:.2f} ms, fastest {times[0]*1e3:.2f} ms")
