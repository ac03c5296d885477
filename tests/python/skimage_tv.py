"""Reference total-variation denoising and noise estimate: scikit-image's denoise_tv_chambolle
(Chambolle's projection algorithm, default eps 2e-4 and 200 iterations) of a raw plane.

usage: skimage_tv.py IN.f32 OUT.f32 WIDTH HEIGHT WEIGHT
IN.f32 and OUT.f32 hold WIDTH*HEIGHT little-endian float32 values, row-major."""
import sys

import numpy as np
from skimage.restoration import denoise_tv_chambolle

src, dst, w, h, weight = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
plane = np.fromfile(src, dtype="<f4").reshape(h, w).astype(np.float64)
out = denoise_tv_chambolle(plane, weight=weight)
out.astype("<f4").tofile(dst)
