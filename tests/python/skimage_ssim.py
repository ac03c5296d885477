"""Reference SSIM and PSNR: scikit-image with Wang et al.'s settings on two RGB PNGs.

usage: skimage_ssim.py A.png B.png  → prints "ssim psnr" """
import sys

import cv2
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

a = cv2.cvtColor(cv2.imread(sys.argv[1]), cv2.COLOR_BGR2RGB)
b = cv2.cvtColor(cv2.imread(sys.argv[2]), cv2.COLOR_BGR2RGB)
s = structural_similarity(a, b, channel_axis=2, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=255)
p = peak_signal_noise_ratio(a, b, data_range=255)
print(f"{s:.12f} {p:.12f}")
