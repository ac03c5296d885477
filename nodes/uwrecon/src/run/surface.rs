//! The model's surface against a synthetic dive's true depth (`NAME.gt/depth/`), at the
//! held-out frames' true poses: how far the rendered depth is from the seabed, where the render
//! misses a surface or invents one, and how many samples a ray took.

use serde::Serialize;

/// The surface of the held-out renders at the true poses against the true depth.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SurfaceReport {
    /// Held-out frames with a true depth image, scored.
    pub frames: usize,
    /// Median over the frames of each frame's median `|rendered − true|` z-depth, metres, over
    /// the pixels where both have a surface.
    pub median_error_m: f64,
    /// Median over the frames of each frame's 90th percentile of that error, metres.
    pub p90_error_m: f64,
    /// Median over the frames of each frame's median signed error `rendered − true`, metres
    /// (negative: the rendered surface lies in front of the true one).
    pub median_bias_m: f64,
    /// Share of the pixels with a true surface where the render has none.
    pub missed_fraction: f64,
    /// Share of the pixels without a true surface (open water) where the render has one.
    pub spurious_fraction: f64,
    /// Network evaluations per ray, mean over the frames.
    pub samples_per_ray: f64,
}

/// One frame's comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameSurface {
    /// Median `|rendered − true|` over the pixels where both have a surface (NaN: none).
    pub median_error_m: f64,
    /// 90th percentile of the same.
    pub p90_error_m: f64,
    /// Median of `rendered − true` over the same pixels.
    pub median_bias_m: f64,
    /// Pixels with a true surface, and of them those the render missed.
    pub surface_pixels: usize,
    /// See [`FrameSurface::surface_pixels`].
    pub missed: usize,
    /// Pixels without a true surface, and of them those where the render has one.
    pub open_pixels: usize,
    /// See [`FrameSurface::open_pixels`].
    pub spurious: usize,
    /// Network evaluations per ray.
    pub samples_per_ray: f64,
}

/// Compares a render's z-depth as REP-118 has it (`rendered`, metres, [`uw_nerf::Rendered::depth_rep118`]:
/// +Inf where there is no surface, NaN where invalid) with the true z-depth (`truth_mm`,
/// millimetres, 0 = no surface) of the same pixels; `samples` is what the render evaluated.
/// `None` when the sizes differ or the frame is empty.
pub fn compare_frame(rendered: &[f32], truth_mm: &[u16], samples: usize) -> Option<FrameSurface> {
    if rendered.len() != truth_mm.len() || rendered.is_empty() {
        return None;
    }
    let (mut errors, mut signed) = (Vec::new(), Vec::new());
    let (mut surface_pixels, mut missed, mut open_pixels, mut spurious) = (0, 0, 0, 0);
    for (&d, &t) in rendered.iter().zip(truth_mm) {
        let hit = d.is_finite();
        if t == 0 {
            open_pixels += 1;
            spurious += usize::from(hit);
        } else {
            surface_pixels += 1;
            if hit {
                let e = f64::from(d) - f64::from(t) / 1000.0;
                errors.push(e.abs());
                signed.push(e);
            } else {
                missed += 1;
            }
        }
    }
    errors.sort_by(f64::total_cmp);
    signed.sort_by(f64::total_cmp);
    Some(FrameSurface {
        median_error_m: quantile(&errors, 0.5),
        p90_error_m: quantile(&errors, 0.9),
        median_bias_m: quantile(&signed, 0.5),
        surface_pixels,
        missed,
        open_pixels,
        spurious,
        samples_per_ray: samples as f64 / rendered.len() as f64,
    })
}

/// The report over frames (`None` without any).
pub fn summarize(frames: &[FrameSurface]) -> Option<SurfaceReport> {
    if frames.is_empty() {
        return None;
    }
    let median_of = |f: fn(&FrameSurface) -> f64| {
        let mut v: Vec<f64> = frames.iter().map(f).filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        quantile(&v, 0.5)
    };
    let share = |part: usize, whole: usize| if whole == 0 { 0.0 } else { part as f64 / whole as f64 };
    let sum = |f: fn(&FrameSurface) -> usize| frames.iter().map(f).sum::<usize>();
    Some(SurfaceReport {
        frames: frames.len(),
        median_error_m: median_of(|f| f.median_error_m),
        p90_error_m: median_of(|f| f.p90_error_m),
        median_bias_m: median_of(|f| f.median_bias_m),
        missed_fraction: share(sum(|f| f.missed), sum(|f| f.surface_pixels)),
        spurious_fraction: share(sum(|f| f.spurious), sum(|f| f.open_pixels)),
        samples_per_ray: frames.iter().map(|f| f.samples_per_ray).sum::<f64>() / frames.len() as f64,
    })
}

/// The nearest-rank `q`-quantile of sorted values, NaN when there are none.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    uw_common::stats::nearest_rank(sorted, q).unwrap_or(f64::NAN)
}

/// The summary's line.
pub fn summary_line(s: &SurfaceReport) -> String {
    format!(
        "surface at the true poses ({} frames): depth error median {:.1} cm (90th percentile {:.1} cm, bias {:+.1} cm), \
         missed {:.1} % of the surface, {:.1} % of open water given one, {:.1} samples per ray\n",
        s.frames,
        100.0 * s.median_error_m,
        100.0 * s.p90_error_m,
        100.0 * s.median_bias_m,
        100.0 * s.missed_fraction,
        100.0 * s.spurious_fraction,
        s.samples_per_ray
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_is_scored_where_both_see_a_surface_and_counts_misses_and_inventions() {
        // truth: 2 m, 2 m, 3 m, 3 m, open, open; render: 2.1, 1.8, +Inf (missed), NaN (missed), 5 (invented), +Inf
        let truth = [2000u16, 2000, 3000, 3000, 0, 0];
        let rendered = [2.1f32, 1.8, f32::INFINITY, f32::NAN, 5.0, f32::INFINITY];
        let f = compare_frame(&rendered, &truth, 30).unwrap();
        assert_eq!((f.surface_pixels, f.missed, f.open_pixels, f.spurious), (4, 2, 2, 1));
        // errors 0.1 and 0.2 (nearest rank of two: the upper at 0.5 rounds to index 1)
        assert!((f.median_error_m - 0.2).abs() < 1e-6, "{f:?}");
        assert!((f.median_bias_m - 0.1).abs() < 1e-6, "{f:?}");
        assert!((f.samples_per_ray - 5.0).abs() < 1e-12);
        assert!(compare_frame(&rendered[..5], &truth, 30).is_none());
        assert!(compare_frame(&[], &[], 0).is_none());
    }

    #[test]
    fn the_report_takes_medians_over_frames_and_pools_the_shares() {
        let frame = |e: f64, missed: usize| FrameSurface {
            median_error_m: e,
            p90_error_m: 2.0 * e,
            median_bias_m: -e,
            surface_pixels: 10,
            missed,
            open_pixels: 0,
            spurious: 0,
            samples_per_ray: 4.0,
        };
        let s = summarize(&[frame(0.05, 0), frame(0.01, 10), frame(0.5, 0)]).unwrap();
        assert_eq!(s.frames, 3);
        assert!((s.median_error_m - 0.05).abs() < 1e-12 && (s.p90_error_m - 0.1).abs() < 1e-12);
        assert!((s.median_bias_m + 0.05).abs() < 1e-12);
        assert!((s.missed_fraction - 1.0 / 3.0).abs() < 1e-12 && s.spurious_fraction == 0.0);
        // a frame whose surface was all missed has no error and does not count in the median
        let s = summarize(&[frame(f64::NAN, 10), frame(0.02, 0)]).unwrap();
        assert!((s.median_error_m - 0.02).abs() < 1e-12);
        assert!(summarize(&[]).is_none());
    }
}
