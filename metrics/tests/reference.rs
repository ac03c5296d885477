//! UIQM against reference values of the published implementation (FUnIE-GAN's
//! `Evaluation/uqim_utils.py`, run with Python 3, numpy float32 as it does, with `int()` on
//! its block counts k1, k2 as Python 2 computed them) on two frames of `bags/dive_raw_small.mcap`
//! (frame 20 as observed, and its water-free ground truth) kept in `tests/data/`.
use std::path::Path;

fn load(name: &str) -> (Vec<u8>, usize, usize) {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data").join(name);
    let img = image::open(&p).unwrap().to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    (img.into_raw(), w, h)
}

#[test]
fn uiqm_matches_the_published_implementation() {
    // (file, UICM, UISM, UIConM, UIQM) printed by the reference
    let cases = [
        ("underwater_160x120.png", 1.317660, 6.391870, 0.312656, 3.042516),
        ("clean_160x120.png", 3.619171, 7.938870, 0.286499, 3.470730),
    ];
    for (name, uicm, uism, uiconm, uiqm) in cases {
        let (rgb, w, h) = load(name);
        let got = uw_metrics::uiqm(&rgb, w, h).unwrap();
        let close = |a: f64, b: f64| (a - b).abs() < 2e-4 * b.abs().max(1.0);
        assert!(close(got.uicm, uicm), "{name}: UICM {} vs {uicm}", got.uicm);
        assert!(close(got.uism, uism), "{name}: UISM {} vs {uism}", got.uism);
        assert!(close(got.uiconm, uiconm), "{name}: UIConM {} vs {uiconm}", got.uiconm);
        assert!(close(got.uiqm, uiqm), "{name}: UIQM {} vs {uiqm}", got.uiqm);
    }
}

#[test]
fn uciqe_ranks_the_clean_frame_above_the_hazy_one() {
    let (a, w, h) = load("underwater_160x120.png");
    let (b, _, _) = load("clean_160x120.png");
    let (ua, ub) = (uw_metrics::uciqe(&a, w, h).unwrap(), uw_metrics::uciqe(&b, w, h).unwrap());
    assert!(ub > ua && (0.0..1.0).contains(&ua) && (0.0..1.0).contains(&ub), "{ua} {ub}");
    // a gray image: no chroma, no saturation
    let gray: Vec<u8> = (0..w * h).flat_map(|i| [(i % 256) as u8; 3]).collect();
    let ug = uw_metrics::uciqe(&gray, w, h).unwrap();
    assert!(ug < 0.3, "{ug}");
}
