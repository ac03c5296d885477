"""Scores folders of frames against a synthetic dive's water-free truth the way issue 10 asks:
SSIM (scikit-image, Gaussian 11x11, sigma 1.5), PSNR and contrast SNR
(10*log10(Var(truth)/MSE), variance per channel about its mean), and beside them the oracle
that bounds any global correction: the best per-channel affine map of the raw frames to the
truth, fitted by least squares on the same frames.

usage: restoration_scores.py TRUTH_DIR RAW_DIR [NAME=DIR ...]"""
import glob
import os
import sys

import numpy as np
from skimage.io import imread
from skimage.metrics import structural_similarity


def load(d, names):
    return [imread(os.path.join(d, n))[..., :3].astype(np.float64) / 255.0 for n in names]


def scores(frames, truth):
    ssim, psnr, csnr = [], [], []
    for f, t in zip(frames, truth):
        f = np.clip(f, 0.0, 1.0)
        mse = np.mean((f - t) ** 2)
        var = np.mean([np.var(t[..., c]) for c in range(3)])
        ssim.append(structural_similarity(f, t, channel_axis=2, gaussian_weights=True, sigma=1.5,
                                          use_sample_covariance=False, data_range=1.0))
        psnr.append(10 * np.log10(1.0 / max(mse, 1e-12)))
        csnr.append(10 * np.log10(var / max(mse, 1e-12)))
    return np.mean(ssim), np.mean(psnr), np.mean(csnr)


def main():
    truth_dir, raw_dir, *others = sys.argv[1:]
    names = sorted(os.path.basename(p) for p in glob.glob(os.path.join(truth_dir, "*.png")))
    truth = load(truth_dir, names)
    raw = load(raw_dir, names)
    rows = [("raw", raw)]
    # oracle: per-channel affine fit of raw to truth over all frames
    fitted = []
    coef = []
    for c in range(3):
        x = np.concatenate([r[..., c].ravel() for r in raw])
        y = np.concatenate([t[..., c].ravel() for t in truth])
        a, b = np.polyfit(x, y, 1)
        coef.append((a, b))
    for r in raw:
        fitted.append(np.stack([coef[c][0] * r[..., c] + coef[c][1] for c in range(3)], axis=2))
    rows.append(("oracle affine", fitted))
    for spec in others:
        name, d = spec.split("=", 1)
        rows.append((name, load(d, names)))
    print(f"{len(names)} frames; oracle per channel (gain, offset): "
          + ", ".join(f"({a:.3f}, {b:.3f})" for a, b in coef))
    print(f"{'frames':<16} {'SSIM':>7} {'PSNR dB':>8} {'cSNR dB':>8}")
    for name, frames in rows:
        s, p, c = scores(frames, truth)
        print(f"{name:<16} {s:>7.4f} {p:>8.2f} {c:>8.2f}")


if __name__ == "__main__":
    main()
