//! UIQM and UCIQE against reference values of the published implementation (FUnIE-GAN's
//! `Evaluation/uqim_utils.py`, run with Python 3, numpy float32 as it does, with `int()` on
//! its block counts k1, k2 as Python 2 computed them) on two frames of `bags/dive_raw_small.mcap`
//! (frame 20 as observed, and its water-free ground truth) kept in `tests/data/`.

fn load(name: &str) -> (Vec<u8>, usize, usize) {
    let p = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo test"))
        .join("../tests/data")
        .join(name);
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

/// UCIQE against the widely copied `getUCIQE` of underwater-enhancement evaluation scripts
/// (OpenCV 8-bit Lab divided by 255), run with opencv-python-headless 4.12 on the same frames.
#[test]
fn uciqe_matches_the_common_evaluation_script() {
    for (name, reference) in [("underwater_160x120.png", 0.500117), ("clean_160x120.png", 0.628599)] {
        let (rgb, w, h) = load(name);
        let got = uw_metrics::uciqe(&rgb, w, h).unwrap();
        assert!((got - reference).abs() < 2e-3, "{name}: UCIQE {got} vs {reference}");
    }
}
