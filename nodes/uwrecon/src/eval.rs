//! `uwrecon eval`: image quality of folders of frames, against ground truth where given.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

/// Scores of one folder (means over its frames).
#[derive(Debug, Clone, Serialize)]
pub struct FolderScores {
    /// The folder.
    pub folder: String,
    /// Frames scored.
    pub frames: usize,
    /// Mean SSIM against the truth (when a truth folder is given).
    pub ssim: Option<f64>,
    /// Mean PSNR against the truth in dB.
    pub psnr: Option<f64>,
    /// Mean contrast SNR against the truth in dB (10·log10(Var(truth)/MSE); 0 dB for the
    /// truth's mean color).
    pub csnr: Option<f64>,
    /// Mean UCIQE (see `uw_metrics::uciqe`).
    pub uciqe: f64,
    /// Mean UIQM.
    pub uiqm: f64,
    /// Flicker over the sequence (gray levels).
    pub flicker: f64,
}

fn load(p: &Path) -> anyhow::Result<(Vec<u8>, usize, usize)> {
    let img = image::open(p).with_context(|| p.display().to_string())?.into_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    Ok((img.into_raw(), w, h))
}

/// Scores every `frame*.png` of `folder` (matched by name in `truth`).
pub fn score_folder(folder: &Path, truth: Option<&Path>) -> anyhow::Result<FolderScores> {
    let files: Vec<PathBuf> = crate::enhance::list_frames(folder)?;
    let (mut ssim, mut psnr, mut csnr, mut uciqe, mut uiqm) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut frames = Vec::with_capacity(files.len());
    for f in &files {
        let (rgb, w, h) = load(f)?;
        if let Some(t) = truth {
            let name = f.file_name().context("file name")?;
            let (truth_rgb, tw, th) = load(&t.join(name))?;
            anyhow::ensure!((tw, th) == (w, h), "{}: {w}x{h}, truth is {tw}x{th}", f.display());
            ssim += uw_metrics::ssim(&rgb, &truth_rgb, w, h)?;
            psnr += uw_metrics::psnr(&rgb, &truth_rgb, w, h)?.min(100.0);
            csnr += uw_metrics::contrast_snr(&rgb, &truth_rgb, w, h)?.min(100.0);
        }
        uciqe += uw_metrics::uciqe(&rgb, w, h)?;
        uiqm += uw_metrics::uiqm(&rgb, w, h)?.uiqm;
        frames.push(rgb);
    }
    let n = files.len() as f64;
    Ok(FolderScores {
        folder: folder.display().to_string(),
        frames: files.len(),
        ssim: truth.map(|_| ssim / n),
        psnr: truth.map(|_| psnr / n),
        csnr: truth.map(|_| csnr / n),
        uciqe: uciqe / n,
        uiqm: uiqm / n,
        flicker: uw_metrics::flicker(frames.iter().map(|f| f.as_slice())),
    })
}

/// A table of scores for stdout.
pub fn render_table(rows: &[FolderScores]) -> String {
    let width = rows.iter().map(|r| r.folder.len()).max().unwrap_or(6).max(6);
    let mut s = format!("{:width$}  frames    SSIM    PSNR    cSNR   UCIQE    UIQM  flicker\n", "folder");
    for r in rows {
        let opt = |v: Option<f64>, p: usize| v.map(|v| format!("{v:7.p$}")).unwrap_or_else(|| "      -".into());
        s += &format!(
            "{:width$}  {:6}  {}  {}  {}  {:6.4}  {:6.3}  {:7.3}\n",
            r.folder,
            r.frames,
            opt(r.ssim, 4),
            opt(r.psnr, 2),
            opt(r.csnr, 2),
            r.uciqe,
            r.uiqm,
            r.flicker
        );
    }
    s
}
