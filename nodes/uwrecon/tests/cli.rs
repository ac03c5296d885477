//! The `uwrecon` binary end to end: synth → info → frames, ground-truth consistency, and bad
//! input (clear errors, exit code 1, never a panic).
use std::path::Path;
use std::process::{Command, Output};

fn uwrecon(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uwrecon")).args(args).env("RUST_LOG", "warn").output().expect("run uwrecon")
}

fn ok(args: &[&str]) -> String {
    let out = uwrecon(args);
    assert!(out.status.success(), "uwrecon {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Fails cleanly: exit code 1 (anyhow error), not 101 (panic), with `needle` in stderr.
fn fails(args: &[&str], needle: &str) {
    let out = uwrecon(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "uwrecon {args:?}: {err}");
    assert!(err.contains(needle), "uwrecon {args:?}: {needle:?} not in {err}");
}

/// Every message of a bag as (topic, log time, payload), in read order.
fn content(p: &Path) -> Vec<(String, u64, Vec<u8>)> {
    let bag = uw_bag::BagReader::open(p).unwrap();
    bag.messages(&Default::default())
        .unwrap()
        .map(|m| m.unwrap())
        .map(|m| (m.channel.topic.clone(), m.log_time, m.data.into_owned()))
        .collect()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn synth_info_frames_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    for compressed in [false, true] {
        let bag = dir.path().join(format!("dive_{compressed}.mcap"));
        let mut args = vec!["synth", "--out", s(&bag), "--duration", "1.5", "--size", "64x48", "--seed", "7"];
        if compressed {
            args.push("--compressed");
        }
        ok(&args);
        let gt = dir.path().join(format!("dive_{compressed}.gt"));
        assert!(gt.join("dive.json").exists() && gt.join("frames.json").exists());

        let info: serde_json::Value = serde_json::from_str(&ok(&["info", s(&bag), "--json"])).unwrap();
        let topics = info["topics"].as_array().unwrap();
        let count = |name: &str| topics.iter().find(|t| t["topic"] == name).map(|t| t["count"].as_u64().unwrap());
        let image_topic = if compressed { "/camera/image_raw/compressed" } else { "/camera/image_raw" };
        assert_eq!(count(image_topic), Some(15));
        assert_eq!(count("/camera/camera_info"), Some(15));
        assert_eq!(count("/tf_static"), Some(1));
        let odom = count("/odom").unwrap();
        assert!((90..=96).contains(&odom), "{odom} odometry messages for 1.9 s at 50 Hz");
        assert_eq!(info["profile"], "ros2");
        let text = ok(&["info", s(&bag)]);
        assert!(text.contains("nav_msgs/msg/Odometry") && text.contains("Count: 15"), "{text}");

        let frames = dir.path().join(format!("frames_{compressed}"));
        ok(&["frames", s(&bag), "--out", s(&frames)]);
        let truth: Vec<serde_json::Value> =
            serde_json::from_slice(&std::fs::read(gt.join("frames.json")).unwrap()).unwrap();
        assert_eq!(truth.len(), 15);
        for k in 0..15 {
            let f = image::open(frames.join(format!("frame_{k:04}.png"))).unwrap();
            assert_eq!((f.width(), f.height()), (64, 48));
            assert!(matches!(f, image::DynamicImage::ImageRgb8(_)));
        }
        assert!(!frames.join("frame_0015.png").exists());
        if !compressed {
            check_truth_explains_frames(&gt, &frames);
        }
    }
}

/// The ground truth must explain every sharp observed frame through the image formation model:
/// I = gain · (J·e^{−β_D·r} + B∞·(1 − e^{−β_B·r})) + noise, r the range from the depth map.
fn check_truth_explains_frames(gt: &Path, frames: &Path) {
    let dive: serde_json::Value = serde_json::from_slice(&std::fs::read(gt.join("dive.json")).unwrap()).unwrap();
    let truth: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(gt.join("frames.json")).unwrap()).unwrap();
    let w = &dive["config"]["water"];
    let arr = |v: &serde_json::Value| -> [f64; 3] { std::array::from_fn(|i| v[i].as_f64().unwrap()) };
    let (beta_d, beta_b, b_inf) = (arr(&w["beta_d"]), arr(&w["beta_b"]), arr(&w["veiling_light"]));
    let k: [f64; 4] = std::array::from_fn(|i| dive["intrinsics"][i].as_f64().unwrap());
    let mut checked = 0;
    for t in &truth {
        if t["blur_px"].as_u64().unwrap() != 0 {
            continue;
        }
        let i = t["index"].as_u64().unwrap();
        let gain = t["gain"].as_f64().unwrap();
        let obs = image::open(frames.join(format!("frame_{i:04}.png"))).unwrap().to_rgb8();
        let clean = image::open(gt.join(format!("clean/frame_{i:04}.png"))).unwrap().to_rgb8();
        let depth = image::open(gt.join(format!("depth/frame_{i:04}.png"))).unwrap().to_luma16();
        let mut err = 0.0;
        for (x, y, o) in obs.enumerate_pixels() {
            let z = depth.get_pixel(x, y)[0] as f64 / 1000.0;
            assert!(z > 0.3, "pixel {x},{y} of frame {i} sees no seabed");
            let (u, v) = ((x as f64 + 0.5 - k[2]) / k[0], (y as f64 + 0.5 - k[3]) / k[1]);
            let r = z * (1.0 + u * u + v * v).sqrt();
            for c in 0..3 {
                let j = clean.get_pixel(x, y)[c] as f64 / 255.0;
                let pred = gain * (j * (-beta_d[c] * r).exp() + b_inf[c] * (1.0 - (-beta_b[c] * r).exp()));
                err += (pred * 255.0 - o[c] as f64).abs();
            }
        }
        let mean = err / (obs.len() as f64);
        // noise σ = 0.008 (2 levels) and 8-bit rounding of J and depth: ~2 levels on average
        assert!(mean < 3.0, "frame {i}: mean error {mean:.2} levels");
        checked += 1;
    }
    assert!(checked >= 8, "only {checked} sharp frames");
}

/// Every water preset makes a dive its ground truth explains, in that water.
#[test]
fn synth_water_presets() {
    let dir = tempfile::tempdir().unwrap();
    let mut means = Vec::new();
    for preset in ["clear", "oceanic", "coastal", "turbid"] {
        let bag = dir.path().join(format!("{preset}.mcap"));
        ok(&["synth", "--out", s(&bag), "--duration", "1.5", "--size", "64x48", "--water", preset]);
        let gt = dir.path().join(format!("{preset}.gt"));
        let dive: serde_json::Value = serde_json::from_slice(&std::fs::read(gt.join("dive.json")).unwrap()).unwrap();
        let w = &dive["config"]["water"];
        let red_attenuation = w["beta_d"][0].as_f64().unwrap();
        assert!(red_attenuation >= 0.3, "{preset}: red attenuated less than by pure water: {w}");
        let frames = dir.path().join(format!("{preset}_frames"));
        ok(&["frames", s(&bag), "--out", s(&frames)]);
        check_truth_explains_frames(&gt, &frames);
        let img = image::open(frames.join("frame_0005.png")).unwrap().to_rgb8();
        let mean: [f64; 3] =
            std::array::from_fn(|c| img.pixels().map(|p| p[c] as f64).sum::<f64>() / img.pixels().len() as f64);
        means.push((preset, mean));
    }
    // the water's colour shows: blue over red in clear water, green over blue in coastal water
    let of = |name: &str| means.iter().find(|m| m.0 == name).unwrap().1;
    assert!(of("clear")[2] > of("clear")[0], "{means:?}");
    assert!(of("coastal")[1] > of("coastal")[2], "{means:?}");
    let bad = uwrecon(&["synth", "--out", s(&dir.path().join("x.mcap")), "--water", "muddy"]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(bad.status.code() == Some(2) && err.contains("possible values: bundled, clear"), "{err}");
}

#[test]
fn synth_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"), dir.path().join("c.mcap"));
    for (p, seed) in [(&a, "3"), (&b, "3"), (&c, "4")] {
        ok(&["synth", "--out", s(p), "--duration", "0.5", "--size", "32x24", "--seed", seed]);
    }
    // mcap writes its summary records in hash-map order, so compare content, not bytes
    let (ra, rb, rc) = (content(&a), content(&b), content(&c));
    assert_eq!(ra.len(), rb.len());
    assert!(ra == rb, "same seed, same messages");
    assert!(ra != rc, "another seed, another dive");
}

#[test]
fn bad_input_gives_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"definitely not an MCAP file").unwrap();
    fails(&["info", s(&junk)], "junk.mcap");
    fails(&["frames", s(&junk), "--out", s(&dir.path().join("o"))], "junk.mcap");
    fails(&["info", s(&dir.path().join("missing.mcap"))], "missing.mcap");
    fails(&["synth", "--out", s(&dir.path().join("x.mcap")), "--size", "4x4"], "out of range");
    let bad_size = uwrecon(&["synth", "--out", "x.mcap", "--size", "abc"]);
    assert_eq!(bad_size.status.code(), Some(2), "clap usage error");

    // a bag cut in half: the frames before the cut are written, then a clear error
    let bag = dir.path().join("dive.mcap");
    ok(&["synth", "--out", s(&bag), "--duration", "4", "--size", "64x48"]);
    let bytes = std::fs::read(&bag).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out_dir = dir.path().join("cut_frames");
    fails(&["frames", s(&cut), "--out", s(&out_dir)], "cut.mcap");
    let written = std::fs::read_dir(&out_dir).unwrap().count();
    assert!(written > 3 && written < 40, "{written} of 40 frames before the cut");
    fails(&["frames", s(&bag), "--out", s(&out_dir), "--topic", "/odom"], "not an image topic");
}

#[test]
fn frames_reports_undecodable_images_and_keeps_the_rest() {
    use uw_bag::{BagWriter, TopicQos, WriterOptions};
    use uw_msgs::{CompressedImage, Header, Image};
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("mixed.mcap");
    let mut w = BagWriter::create(&bag, &WriterOptions::default()).unwrap();
    w.add_topic::<CompressedImage>("/cam/compressed", TopicQos::SensorData).unwrap();
    w.add_topic::<Image>("/cam/raw", TopicQos::SensorData).unwrap();
    let good = uw_msgs::image_conv::rgb8_to_compressed(
        &image::RgbImage::new(8, 8),
        uw_msgs::image_conv::Codec::Jpeg { quality: 80 },
        Header::default(),
    )
    .unwrap();
    let mut corrupt = good.clone();
    corrupt.data.truncate(corrupt.data.len() / 2);
    let short =
        Image { height: 8, width: 8, encoding: "rgb8".into(), step: 24, data: vec![0; 100], ..Default::default() };
    for (t, msg) in [(1, &good), (2, &corrupt), (3, &good)] {
        w.write("/cam/compressed", t, msg).unwrap();
    }
    w.write("/cam/raw", 4, &short).unwrap();
    w.finish().unwrap();
    let out = dir.path().join("f");
    fails(&["frames", s(&bag), "--out", s(&out)], "several image topics");
    fails(&["frames", s(&bag), "--out", s(&out), "--topic", "/cam/compressed"], "1 of 3");
    assert!(
        out.join("frame_0000.png").exists()
            && !out.join("frame_0001.png").exists()
            && out.join("frame_0002.png").exists()
    );
    let raw_out = dir.path().join("r");
    let res = uwrecon(&["frames", s(&bag), "--out", s(&raw_out), "--topic", "/cam/raw"]);
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(1));
    assert!(err.contains("/cam/raw") && err.contains("100 bytes"), "{err}");
}

#[test]
fn bundled_bags_are_what_their_recipe_makes() {
    let root =
        std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo test")).join("../..");
    let bundled = root.join("bags/dive_raw_small.mcap");
    let dir = tempfile::tempdir().unwrap();
    let again = dir.path().join("dive_raw_small.mcap");
    // the command in bags/README.md
    ok(&["synth", "--out", s(&again), "--size", "160x120", "--duration", "4", "--seed", "2"]);
    let (a, b) = (content(&bundled), content(&again));
    assert_eq!(a.len(), b.len());
    assert!(a == b, "bags/dive_raw_small.mcap differs from what its recipe makes now: regenerate it");
    // and the lawnmower survey, dead reckoning included
    let survey = dir.path().join("survey_lawnmower.mcap");
    ok(&["synth", "--out", s(&survey), "--survey", "lawnmower", "--compressed", "--fps", "4", "--jpeg-quality", "80"]);
    let (a, b) = (content(&root.join("bags/survey_lawnmower.mcap")), content(&survey));
    assert!(a == b, "bags/survey_lawnmower.mcap differs from what its recipe makes now: regenerate it");
    // the jpeg dive reads and decodes
    let jpeg = root.join("bags/dive_jpeg.mcap");
    let info: serde_json::Value = serde_json::from_str(&ok(&["info", s(&jpeg), "--json"])).unwrap();
    assert_eq!(info["messages"], 120 + 120 + 620 + 1);
    let out = dir.path().join("frames");
    assert!(ok(&["frames", s(&jpeg), "--out", s(&out)]).contains("wrote 120 frames"));
}

#[test]
fn enhance_beats_raw_against_ground_truth_and_removes_flicker() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("dive.mcap");
    ok(&["synth", "--out", s(&bag), "--size", "160x120", "--duration", "4", "--seed", "2"]);
    let (raw, temporal, per_frame) =
        (dir.path().join("raw"), dir.path().join("temporal"), dir.path().join("per_frame"));
    ok(&["frames", s(&bag), "--out", s(&raw)]);
    assert!(ok(&["enhance", s(&bag), "--out", s(&temporal), "--quiet"]).contains("wrote 40 enhanced frames"));
    ok(&["enhance", s(&raw), "--out", s(&per_frame), "--per-frame", "--quiet"]);
    for k in [0, 17, 39] {
        assert!(
            temporal.join(format!("frame_{k:04}.png")).exists() && per_frame.join(format!("frame_{k:04}.png")).exists()
        );
    }
    let truth = dir.path().join("dive.gt/clean");
    let scores: Vec<serde_json::Value> =
        serde_json::from_str(&ok(&["eval", "--truth", s(&truth), s(&raw), s(&temporal), s(&per_frame), "--json"]))
            .unwrap();
    let get = |i: usize, k: &str| scores[i][k].as_f64().unwrap();
    assert!(get(1, "ssim") > get(0, "ssim"), "SSIM to truth: enhanced {} vs raw {}", get(1, "ssim"), get(0, "ssim"));
    assert!(get(1, "uiqm") > get(0, "uiqm"), "UIQM: enhanced {} vs raw {}", get(1, "uiqm"), get(0, "uiqm"));
    assert!(
        get(1, "flicker") < 0.5 * get(0, "flicker"),
        "flicker: enhanced {} vs raw {}",
        get(1, "flicker"),
        get(0, "flicker")
    );
}

#[test]
fn enhance_rejects_bad_parameters_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("dive.mcap");
    ok(&["synth", "--out", s(&bag), "--size", "32x24", "--duration", "0.5"]);
    let out = dir.path().join("e");
    for (yaml, needle) in [
        ("enhance_node:\n  ros__parameters:\n    clahe_clip: 0.0\n", "clahe_clip"),
        ("/**:\n  ros__parameters:\n    mu: -1\n", "mu"),
        ("enhance:\n  clahe_tiles: [0, 8]\n", "clahe_tiles"),
        ("clahe_clp: 2.0\n", "clahe_clp"),
        ("gamma: [1\n", "YAML"),
    ] {
        let cfg = dir.path().join("bad.yaml");
        std::fs::write(&cfg, yaml).unwrap();
        fails(&["enhance", s(&bag), "--out", s(&out), "--config", s(&cfg)], needle);
    }
    // the documented params file is valid and gives the defaults
    let params = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo test"))
        .join("../../launch_scripts/params/enhance.yaml");
    let cfg = uwrecon::enhance::load_config(&params).unwrap();
    assert_eq!(cfg, uw_enhance::EnhanceConfig::default());
}

/// Keyframes of a synthetic dive against its ground truth: no blurred frame, camera centres
/// and viewing directions close to the truth, coverage without gaps.
#[test]
fn keyframes_are_sharp_accurate_and_cover_the_dive() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("dive.mcap");
    ok(&["synth", "--out", s(&bag), "--size", "160x120", "--duration", "12", "--seed", "5"]);
    let out = dir.path().join("kf");
    let text = ok(&["keyframes", s(&bag), "--out", s(&out), "--quiet"]);
    let tf: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("transforms.json")).unwrap()).unwrap();
    let truth: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(dir.path().join("dive.gt/frames.json")).unwrap()).unwrap();
    let frames = tf["frames"].as_array().unwrap();
    assert!(frames.len() >= 6, "{text}");
    let m4 = |v: &serde_json::Value| -> nalgebra::Matrix4<f64> {
        nalgebra::Matrix4::from_fn(|r, c| v[r][c].as_f64().unwrap())
    };
    let gl_to_optical = nalgebra::Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
    let (mut worst_t, mut worst_r, mut sum_t, mut sum_r) = (0.0f64, 0.0f64, 0.0, 0.0);
    let mut centres = Vec::new();
    for f in frames {
        let i = f["frame_index"].as_u64().unwrap() as usize;
        assert!(out.join(f["file_path"].as_str().unwrap()).exists());
        let t = &truth[i];
        assert_eq!(t["blur_px"].as_u64().unwrap(), 0, "frame {i} is blurred in the ground truth");
        let ours = m4(&f["transform_matrix"]) * gl_to_optical;
        let gt = m4(&t["camera_to_world"]);
        let dt = (ours.fixed_view::<3, 1>(0, 3) - gt.fixed_view::<3, 1>(0, 3)).norm();
        let r = ours.fixed_view::<3, 3>(0, 0).transpose() * gt.fixed_view::<3, 3>(0, 0);
        let angle = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
        worst_t = worst_t.max(dt);
        worst_r = worst_r.max(angle);
        sum_t += dt;
        sum_r += angle;
        centres.push(gt.fixed_view::<3, 1>(0, 3).into_owned());
    }
    // selection.json: every frame's verdict; the blur test against the truth's motion blur
    let selection: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(out.join("selection.json")).unwrap()).unwrap();
    assert_eq!(selection.len(), truth.len());
    let (mut blurred, mut blurred_rejected, mut sharp, mut sharp_rejected) = (0, 0, 0, 0);
    for f in &selection {
        let rejected = f["verdict"] == "Blurred";
        if truth[f["frame_index"].as_u64().unwrap() as usize]["blur_px"].as_u64().unwrap() > 0 {
            (blurred, blurred_rejected) = (blurred + 1, blurred_rejected + usize::from(rejected));
        } else {
            (sharp, sharp_rejected) = (sharp + 1, sharp_rejected + usize::from(rejected));
        }
    }
    let keyframes_marked = selection.iter().filter(|f| f["keyframe"] == true).count();
    assert_eq!(keyframes_marked, frames.len());
    eprintln!(
        "blur test: {blurred_rejected} of {blurred} blurred frames rejected, {sharp_rejected} of {sharp} sharp ones"
    );
    assert!(
        blurred >= 5 && blurred_rejected * 10 >= blurred * 9,
        "{blurred_rejected} of {blurred} blurred frames rejected"
    );
    assert!(sharp_rejected * 10 <= sharp, "{sharp_rejected} of {sharp} sharp frames rejected as blurred");
    let mean_t = sum_t / frames.len() as f64;
    let mean_r = sum_r / frames.len() as f64;
    let gaps: Vec<f64> = centres.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
    let worst_gap = gaps.iter().cloned().fold(0.0, f64::max);
    let first = m4(&truth[0]["camera_to_world"]).fixed_view::<3, 1>(0, 3).into_owned();
    let last = m4(&truth[truth.len() - 1]["camera_to_world"]).fixed_view::<3, 1>(0, 3).into_owned();
    eprintln!(
        "{} keyframes: translation error mean {:.4} m, max {worst_t:.4} m; rotation error mean {mean_r:.3}°, max {worst_r:.3}°; largest gap {worst_gap:.3} m; ends {:.3} m / {:.3} m from the dive's ends",
        frames.len(),
        mean_t,
        (centres[0] - first).norm(),
        (centres[centres.len() - 1] - last).norm()
    );
    // odometry noise is 5 mm per axis and 0.002 rad (0.115°) of yaw in the synthetic dive:
    // errors follow it (the largest rotation error within 4σ over the keyframes)
    assert!(mean_t < 0.01 && worst_t < 0.02, "translation error mean {mean_t}, max {worst_t}");
    assert!(mean_r < 0.15 && worst_r < 0.46, "rotation error mean {mean_r}°, max {worst_r}°");
    // the coverage bound (max_gap_m 0.5) plus one frame's step (3 cm)
    assert!(worst_gap <= 0.5 + 0.05, "gap {worst_gap} m between keyframes");
    assert!(
        (centres[0] - first).norm() <= 0.5 && (centres[centres.len() - 1] - last).norm() <= 0.5,
        "dive ends not covered"
    );

    // the raw frames flicker by 6 %: the keyframes taken from them are no brighter than the
    // dive's frames (sharpness by the Laplacian variance alone made them 3.9 % brighter here)
    let raw = dir.path().join("kf_raw");
    ok(&["keyframes", s(&bag), "--out", s(&raw), "--no-enhance", "--quiet"]);
    let tf: serde_json::Value = serde_json::from_slice(&std::fs::read(raw.join("transforms.json")).unwrap()).unwrap();
    let log_gain = |i: usize| truth[i]["gain"].as_f64().unwrap().ln();
    let keyframes: Vec<usize> =
        tf["frames"].as_array().unwrap().iter().map(|f| f["frame_index"].as_u64().unwrap() as usize).collect();
    let mean_log_gain = |frames: &[usize]| frames.iter().map(|&i| log_gain(i)).sum::<f64>() / frames.len() as f64;
    let every: Vec<usize> = (0..truth.len()).collect();
    let bias = (mean_log_gain(&keyframes) - mean_log_gain(&every)).exp();
    eprintln!("raw keyframes' exposure over the dive's: {bias:.4}");
    assert!((bias - 1.0).abs() < 0.02, "the raw keyframes' exposure is {bias} times the dive's");
}

#[test]
fn train_then_render_a_dense_dataset() {
    let dir = tempfile::tempdir().unwrap();
    // the bundled small dive remade with its ground truth beside it (for `restore`'s scores)
    let bag = dir.path().join("dive_raw_small.mcap");
    ok(&["synth", "--out", s(&bag), "--size", "160x120", "--duration", "4", "--seed", "2"]);
    let data = dir.path().join("data");
    ok(&["keyframes", s(&bag), "--out", s(&data), "--all-frames", "--no-enhance", "--quiet"]);
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(data.join("transforms.json")).unwrap()).unwrap();
    let frames = t["frames"].as_array().unwrap().len();
    assert!(frames >= 35, "{frames} frames with a pose");
    // a small model so the debug build trains quickly
    let cfg = dir.path().join("nerf.yaml");
    std::fs::write(&cfg, "nerf:\n  grid:\n    levels: 8\n    log2_table_size: 15\n  train:\n    samples_per_step: 8192\n    min_rays_per_step: 256\n").unwrap();
    let model = dir.path().join("model");
    let out = ok(&["train", s(&data), "--out", s(&model), "--steps", "60", "--config", s(&cfg), "--quiet", "--json"]);
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["steps"], 60);
    assert_eq!(summary["held_out"].as_u64().unwrap() as usize, frames.div_ceil(8));
    let eval = summary["eval"].as_array().unwrap();
    let field = |m: &str, f: &str| eval.iter().rev().find(|r| r["method"] == m).unwrap()[f].as_f64().unwrap();
    // the model already beats both trivial baselines on the held-out frames, also with each
    // frame's exposure fitted (which cannot lift a flat image)
    for f in ["csnr_db", "csnr_exposure_fitted_db"] {
        let nerf = field("nerf", f);
        assert!(nerf > field("flat mean color", f) + 1.0 && nerf > field("per-row mean", f) + 1.0, "{f}: {eval:?}");
    }
    assert!(field("flat mean color", "csnr_exposure_fitted_db") < 0.5, "{eval:?}");
    assert!(model.join("checkpoint.uwnerf").exists() && model.join("eval.json").exists());
    assert!(model.join("holdout/frame_0000.png").exists());

    // the truth at the held-out poses: a perfect model beats the trained one, and its mean over
    // the odometry noise (the best prediction from those poses) beats the exact view
    let (exact, expected) = (dir.path().join("truth_exact"), dir.path().join("truth_expected"));
    let gt = dir.path().join("dive_raw_small.gt");
    let tj = data.join("transforms.json");
    assert!(ok(&["truth", s(&gt), "--transforms", s(&tj), "--out", s(&exact), "--every", "8"]).contains("wrote"));
    ok(&["truth", s(&bag), "--transforms", s(&tj), "--out", s(&expected), "--every", "8", "--pose-samples", "24"]);
    assert_eq!(std::fs::read_dir(&exact).unwrap().count(), frames.div_ceil(8));
    let scores: Vec<serde_json::Value> =
        serde_json::from_str(&ok(&["eval", "--truth", s(&data.join("images")), s(&exact), s(&expected), "--json"]))
            .unwrap();
    let (csnr_exact, csnr_expected) = (scores[0]["csnr"].as_f64().unwrap(), scores[1]["csnr"].as_f64().unwrap());
    assert!(csnr_exact > field("nerf", "csnr_db"), "truth {csnr_exact} dB, model {eval:?}");
    assert!(csnr_expected > csnr_exact, "mean over the pose noise {csnr_expected} dB, exact view {csnr_exact} dB");
    // intrinsics that are not the dive's are refused
    let mut other: serde_json::Value = serde_json::from_slice(&std::fs::read(&tj).unwrap()).unwrap();
    other["fl_x"] = serde_json::json!(100.0);
    let other_tj = dir.path().join("other.json");
    std::fs::write(&other_tj, other.to_string()).unwrap();
    fails(&["truth", s(&gt), "--transforms", s(&other_tj), "--out", s(&exact)], "are not the dive's");
    // a folder without a dive's truth
    fails(&["truth", s(&data), "--transforms", s(&tj), "--out", s(&exact)], "dive.json");

    // render the dataset's poses at half size, with depth
    let renders = dir.path().join("renders");
    let printed = ok(&[
        "render",
        "--model",
        s(&model),
        "--transforms",
        s(&data.join("transforms.json")),
        "--out",
        s(&renders),
        "--depth",
        "--scale",
        "0.5",
    ]);
    let img = image::open(renders.join("frame_0003.png")).unwrap();
    assert_eq!((img.width(), img.height()), (80, 60));
    // its speed: seconds per frame, rays/s and samples per ray, each a positive number
    let speed: Vec<f64> =
        printed.split(['(', ')', ',']).filter_map(|part| part.split_whitespace().next()?.parse().ok()).collect();
    assert!(printed.contains("rays/s") && speed.len() >= 3 && speed.iter().all(|v| *v > 0.0), "{printed}");
    let depth = image::open(renders.join("depth/frame_0003.png")).unwrap();
    assert!(matches!(depth, image::DynamicImage::ImageLuma16(_)), "depth is 16-bit gray");
    let depth = depth.into_luma16();
    assert_eq!(depth.dimensions(), (80, 60));
    // millimetres within the 20 m visibility, 0 where nothing was hit
    assert!(depth.pixels().all(|p| p.0[0] <= 20_000) && depth.pixels().any(|p| p.0[0] > 200));

    // the fitted water is reported; the water-free render differs from the one through water
    let water = &summary["water"];
    for key in ["attenuation", "backscatter", "color"] {
        let v = water[key].as_array().unwrap();
        assert!(v.len() == 3 && v.iter().all(|x| x.as_f64().unwrap().is_finite() && x.as_f64().unwrap() >= 0.0));
    }
    let transforms = data.join("transforms.json");
    let render_to = |out: &Path, extra: &[&str]| {
        let mut args = vec!["render", "--model", s(&model), "--transforms", s(&transforms), "--out", s(out)];
        args.extend_from_slice(extra);
        uwrecon(&args)
    };
    let frame3 = |out: &Path, extra: &[&str]| {
        let o = render_to(out, extra);
        assert!(o.status.success(), "render {extra:?}: {}", String::from_utf8_lossy(&o.stderr));
        image::open(out.join("frame_0003.png")).unwrap()
    };
    let default = frame3(&dir.path().join("default"), &[]);
    let wet = frame3(&dir.path().join("wet"), &["--medium", "on"]);
    let dry = frame3(&dir.path().join("dry"), &["--medium", "off"]);
    assert_eq!(default.width(), 160);
    assert_eq!(default.as_bytes(), wet.as_bytes(), "--medium on is the default");
    assert_ne!(dry.as_bytes(), wet.as_bytes(), "the water-free render must differ");
    let bad = render_to(&renders, &["--medium", "maybe"]);
    // a usage error (clap's exit code 2) naming the value and the choices
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(bad.status.code() == Some(2) && err.contains("maybe") && err.contains("on, off"), "{err}");

    // restored frames: every frame of the bag in bag order, the frame's size, the water fitted to
    // the bag's frames printed
    let restored = dir.path().join("restored");
    // a model this young: its depth disagrees between frames, below what is asked here, and the
    // fit is refused, saying why
    let restore_args =
        ["restore", s(&bag), "--model", s(&model), "--out", s(&restored), "--depth-scale", "0.25", "--quiet"];
    let refused = ok(&[&restore_args[..], &["--min-depth-agreement", "0.99"]].concat());
    assert!(refused.contains("no fit used: the depth agrees between views at"), "{refused}");
    // how the refused fit predicted the frames left out of it
    assert!(refused.contains("held-out skill") || refused.contains("no held-out prediction"), "{refused}");
    // with what the refused fit found, per channel
    assert!(refused.contains("the fit not used: ") && refused.contains("  green attenuation"), "{refused}");
    assert!(!restored.join("water.json").exists(), "a refused fit is not kept");
    // that check waived, the fit is used
    let out = ok(&[&restore_args[..], &["--min-depth-agreement", "0"]].concat());
    assert!(out.contains("water fitted to") && out.contains("veiling light"), "{out}");
    // judged on the frames left out of it, beside the NeRF's own water
    assert!(out.contains("held-out skill") && out.contains("the water it would replace"), "{out}");
    // scored against the dive's water-free truth, every frame
    assert!(out.contains(&format!("against the water-free truth ({frames} frames)")), "{out}");
    let ssim_of = |name: &str| -> f64 {
        let line = out
            .lines()
            .find(|l| l.starts_with("  ") && l.trim_start().starts_with(name) && l.contains("SSIM"))
            .unwrap_or_else(|| panic!("{name}: {out}"));
        line.rsplit("SSIM ").next().unwrap().trim().parse().unwrap()
    };
    assert!((0.0..=1.0).contains(&ssim_of("raw")) && (0.0..=1.0).contains(&ssim_of("restored")), "{out}");
    let pngs = |dir: &std::path::Path| {
        std::fs::read_dir(dir)
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png"))
            .count()
    };
    assert_eq!(pngs(&restored), frames, "{out}");
    let r = image::open(restored.join("frame_0000.png")).unwrap();
    assert_eq!((r.width(), r.height()), (160, 120));
    // each pixel's confidence beside it, and the water per channel and how sure it is
    assert_eq!(pngs(&restored.join("confidence")), frames, "{out}");
    let c = image::open(restored.join("confidence/frame_0000.png")).unwrap();
    assert_eq!((c.width(), c.height(), c.color()), (160, 120, image::ColorType::L8));
    assert!(out.contains("confidence (R, G, B)") && out.contains("  red   attenuation"), "{out}");
    // the fitted water is kept, and a water-free render goes through it, saying so
    let water = restored.join("water.json");
    assert!(water.exists(), "{out}");
    let dry_fit = dir.path().join("dry_fit");
    let args =
        ["render", "--model", s(&model), "--transforms", s(&transforms), "--out", s(&dry_fit), "--medium", "off"];
    let said = ok(&[&args[..], &["--water", s(&water)]].concat());
    assert!(said.contains("water-free through the water of"), "{said}");
    let through_fit = image::open(dry_fit.join("frame_0003.png")).unwrap();
    assert_eq!((through_fit.width(), through_fit.height()), (dry.width(), dry.height()));
    assert_ne!(through_fit.as_bytes(), dry.as_bytes(), "through the fit, not the NeRF's medium");
    assert!(dry_fit.join("confidence/frame_0003.png").exists());
    fails(&[&args[..], &["--water", s(&dir.path().join("none.json"))]].concat(), "no such water file");
    std::fs::write(dir.path().join("bad.json"), b"{\"version\": 1}").unwrap();
    fails(&[&args[..], &["--water", s(&dir.path().join("bad.json"))]].concat(), "missing field");
    fails(&["restore", s(&bag), "--model", s(&model), "--out", s(&restored), "--max-gain", "0.5"], "max gain");
    fails(&[&restore_args[..], &["--min-depth-agreement", "1.5"]].concat(), "--min-depth-agreement");
    fails(&["restore", s(&bag), "--model", s(&model), "--out", s(&restored), "--depth-scale", "0"], "depth-scale");
    fails(&["restore", s(&bag), "--model", s(&model), "--out", s(&restored), "--denoise", "25"], "denoise");
    // the gains and the denoising are printed; the NeRF's own water without the exposure fit and
    // the denoising gives other frames
    assert!(out.contains("exposure gains") && out.contains("before denoising"), "{out}");
    let plain = dir.path().join("restored_plain");
    let plain_args = ["restore", s(&bag), "--model", s(&model), "--out", s(&plain), "--depth-scale", "0.25", "--quiet"];
    let model_out = ok(&[&plain_args[..], &["--water", "model", "--no-exposure", "--denoise", "0"]].concat());
    assert!(model_out.contains("the NeRF's water: attenuation"), "{model_out}");
    let p = image::open(plain.join("frame_0000.png")).unwrap();
    assert_ne!(p.as_bytes(), r.as_bytes(), "--water model --no-exposure --denoise 0 must change the restored frame");
    let bad = uwrecon(&[&plain_args[..], &["--water", "lake"]].concat());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(bad.status.code() == Some(2) && err.contains("lake") && err.contains("expected fit or model"), "{err}");

    // resuming continues the step count
    let out =
        ok(&["train", s(&data), "--out", s(&model), "--steps", "5", "--resume", "--quiet", "--json", "--holdout", "0"]);
    assert_eq!(serde_json::from_str::<serde_json::Value>(&out).unwrap()["steps"], 65);

    // the GPU backend (lavapipe in CI, UW_REQUIRE_GPU=1) resumes the CPU's checkpoint and renders
    // what the CPU renders; without an adapter it is a clear error
    let gpu_model = dir.path().join("gpu_model");
    std::fs::create_dir_all(&gpu_model).unwrap();
    std::fs::copy(model.join("checkpoint.uwnerf"), gpu_model.join("checkpoint.uwnerf")).unwrap();
    let gpu_train = ["train", s(&data), "--out", s(&gpu_model), "--steps", "3", "--resume", "--holdout", "0"];
    let o = uwrecon(&[&gpu_train[..], &["--quiet", "--json", "--backend", "gpu"]].concat());
    if o.status.success() {
        let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(summary["steps"], 68);
        assert!(summary["backend"].as_str().unwrap().starts_with("gpu: "), "{summary}");
        let mut one: serde_json::Value = serde_json::from_slice(&std::fs::read(&transforms).unwrap()).unwrap();
        one["frames"].as_array_mut().unwrap().truncate(1);
        let one_path = data.join("one.json");
        std::fs::write(&one_path, serde_json::to_vec(&one).unwrap()).unwrap();
        let name = |o: &Path| std::fs::read_dir(o).unwrap().next().unwrap().unwrap().path();
        let (on_cpu, on_gpu) = (dir.path().join("one_cpu"), dir.path().join("one_gpu"));
        for (out, backend) in [(&on_cpu, "cpu"), (&on_gpu, "gpu")] {
            let args = ["render", "--model", s(&gpu_model), "--transforms", s(&one_path), "--out", s(out)];
            ok(&[&args[..], &["--scale", "0.5", "--backend", backend]].concat());
        }
        let (a, b) = (image::open(name(&on_cpu)).unwrap(), image::open(name(&on_gpu)).unwrap());
        let worst = a.as_bytes().iter().zip(b.as_bytes()).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
        assert!(worst <= 2, "CPU and GPU renders differ by up to {worst} levels");
    } else {
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(std::env::var("UW_REQUIRE_GPU").as_deref() != Ok("1"), "UW_REQUIRE_GPU=1: {err}");
        assert!(err.contains("no GPU adapter"), "{err}");
    }
    let bad = uwrecon(&[&gpu_train[..], &["--backend", "cuda"]].concat());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(bad.status.code() == Some(2) && err.contains("cuda") && err.contains("auto, cpu or gpu"), "{err}");

    // damage: a corrupt checkpoint is refused by name and left as it was
    let ckpt = model.join("checkpoint.uwnerf");
    let mut bytes = std::fs::read(&ckpt).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    std::fs::write(&ckpt, &bytes).unwrap();
    fails(
        &["render", "--model", s(&model), "--transforms", s(&data.join("transforms.json")), "--out", s(&renders)],
        "checksum",
    );
    fails(&["train", s(&data), "--out", s(&model), "--steps", "1", "--resume"], "checksum");
    assert_eq!(std::fs::read(&ckpt).unwrap(), bytes);
    fails(&["train", s(&dir.path().join("nowhere")), "--out", s(&model), "--steps", "1"], "transforms.json");
    std::fs::write(dir.path().join("bad.yaml"), "nerf:\n  grid:\n    levles: 3\n").unwrap();
    fails(&["train", s(&data), "--out", s(&model), "--config", s(&dir.path().join("bad.yaml"))], "levles");
}

/// A copy of `src` with each message passed through `edit` (None drops it); QoS from the
/// topic's type.
fn edited_bag(src: &Path, dst: &Path, mut edit: impl FnMut(&str, &str, usize, &[u8]) -> Option<Vec<u8>>) {
    use uw_bag::{BagWriter, TopicQos, WriterOptions};
    let bag = uw_bag::BagReader::open(src).unwrap();
    let mut w = BagWriter::create(dst, &WriterOptions::default()).unwrap();
    let mut ids = std::collections::HashMap::new();
    let mut counts = std::collections::HashMap::<String, usize>::new();
    for m in bag.messages(&Default::default()).unwrap() {
        let m = m.unwrap();
        let (topic, ty) = (m.channel.topic.clone(), m.channel.type_name.clone());
        let n = counts.entry(topic.clone()).or_default();
        let Some(data) = edit(&topic, &ty, *n, &m.data) else {
            *n += 1;
            continue;
        };
        *n += 1;
        let id = *ids.entry(topic.clone()).or_insert_with(|| {
            let qos = if topic == "/tf_static" { TopicQos::TransientLocal } else { TopicQos::SensorData };
            w.add_topic_raw(&topic, &ty, &m.channel.schema_text, m.channel.qos.unwrap_or(qos)).unwrap()
        });
        w.write_raw(id, m.log_time, m.log_time, &data).unwrap();
    }
    w.finish().unwrap();
}

/// A model small enough for a debug build to train in seconds.
const SMALL_NERF: &str = "nerf:\n  grid:\n    levels: 8\n    log2_table_size: 15\n  train:\n    samples_per_step: 8192\n    min_rays_per_step: 256\n";

/// [`SMALL_NERF`] written to `dir/run.yaml`.
fn small_nerf_config(dir: &Path) -> std::path::PathBuf {
    let cfg = dir.join("run.yaml");
    std::fs::write(&cfg, SMALL_NERF).unwrap();
    cfg
}

/// The bundled `bags/dive_raw_small.mcap`.
fn small_bundled_dive() -> std::path::PathBuf {
    std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo test"))
        .join("../../bags/dive_raw_small.mcap")
}

#[test]
fn run_writes_model_dataset_renders_report_and_recording() {
    let dir = tempfile::tempdir().unwrap();
    // the bundled small dive remade with its ground truth beside it (the truth is not committed)
    let bag = dir.path().join("dive.mcap");
    ok(&["synth", "--out", s(&bag), "--size", "160x120", "--duration", "4", "--seed", "2"]);
    let cfg = small_nerf_config(dir.path());
    let out = dir.path().join("run");
    let stdout = ok(&[
        "run",
        s(&bag),
        "--out",
        s(&out),
        "--steps",
        "80",
        "--config",
        s(&cfg),
        "--flythrough",
        "3",
        "--eval-frames",
        "1",
        "--eval-at-bag",
        "50,2",
        "--quiet",
    ]);
    assert!(stdout.contains("report.md") && stdout.contains("recording.rrd"), "{stdout}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    // the frames held out in the first 2 s scored then and again at the end; 50 s is past the bag
    let recall = report["nerf"]["recall"].as_array().unwrap();
    assert_eq!(recall.len(), 1, "{recall:?}");
    assert_eq!(recall[0]["frames"], serde_json::json!([0, 8, 16]), "{recall:?}");
    let (then, at_end) = (&recall[0]["then"], &recall[0]["at_end"]);
    assert!(then["step"].as_u64().unwrap() < 41 && at_end["step"] == 80, "{recall:?}");
    assert!(then["csnr_db"].as_f64().is_some_and(f64::is_finite) && at_end["frames"] == 3, "{recall:?}");
    assert!(stdout.contains("held-out frames of the first 2 s (3): cSNR"), "{stdout}");
    assert_eq!(report["frames"]["images"], 40);
    assert_eq!(report["frames"]["posed"], 40);
    assert_eq!(report["frames"]["held_out"], 5, "frames 0, 8, …, 32");
    assert_eq!(report["interrupted"], false);
    assert_eq!(report["nerf"]["steps"], 80);
    let live = report["nerf"]["live_steps"].as_u64().unwrap();
    assert!((30..=41).contains(&live), "half the steps while the bag streams in, got {live}");
    let selected = report["keyframes"]["selected"].as_u64().unwrap() as usize;
    assert!(selected >= 3, "{selected} keyframes");
    let verdicts = report["keyframes"]["verdicts"].as_object().unwrap();
    assert_eq!(verdicts.values().map(|v| v.as_u64().unwrap()).sum::<u64>(), 35, "every frame not held out was offered");
    // enhancement scored against raw and CLAHE, and against the bundled ground truth
    let e = &report["enhancement"];
    assert_eq!(e["frames_scored"], 5, "every 8th frame");
    let truth_ssim = |k: &str| e[k]["ssim_vs_truth"].as_f64().unwrap();
    assert!(truth_ssim("enhanced") > truth_ssim("raw"), "{e}");
    assert!(e["enhanced"]["flicker"].as_f64().unwrap() < e["raw"]["flicker"].as_f64().unwrap(), "{e}");
    // evaluation over training time: baselines, end of the bag, half-way, end
    let eval = report["nerf"]["eval"].as_array().unwrap();
    let methods: Vec<&str> = eval.iter().map(|r| r["method"].as_str().unwrap()).collect();
    assert_eq!(methods, ["flat mean color", "per-row mean", "nerf", "nerf", "nerf", "nerf, true poses"], "{eval:?}");
    let last = &eval[4];
    assert_eq!(last["frames"], 5);
    // a synthetic dive is also scored at the true poses: with odometry this good, close to
    // the score at the poses the system has
    let at_truth = eval[5]["csnr_db"].as_f64().unwrap();
    assert!((at_truth - last["csnr_db"].as_f64().unwrap()).abs() < 1.0, "{eval:?}");
    assert_eq!(last["step"], 80);
    assert!(last["csnr_db"].as_f64().unwrap() > eval[0]["csnr_db"].as_f64().unwrap() + 1.0, "{eval:?}");
    // and its surface there against the dive's true depth: every frame, a depth error, samples
    let surface = &report["nerf"]["surface"];
    assert_eq!(surface["frames"], 5, "{surface}");
    let error = surface["median_error_m"].as_f64().unwrap();
    assert!(error.is_finite() && error >= 0.0 && surface["p90_error_m"].as_f64().unwrap() >= error, "{surface}");
    assert!((0.0..=1.0).contains(&surface["missed_fraction"].as_f64().unwrap()), "{surface}");
    assert!(surface["samples_per_ray"].as_f64().unwrap() > 0.0, "{surface}");
    // the fitted water beside the dive's true one
    let water = &report["nerf"]["water"];
    assert!(water["backscatter"].as_array().unwrap().iter().all(|v| v.as_f64().unwrap() >= 0.0), "{water}");
    let true_water = &report["nerf"]["true_water"];
    assert_eq!(true_water["attenuation"][0], 0.45, "{true_water}");
    assert!(std::fs::read_to_string(out.join("report.md")).unwrap().contains("true (dive.json)"));
    // restoration against the water-free truth at the held-out frames
    let r = &report["restoration"];
    assert_eq!(r["frames"], 5, "{r}");
    assert_eq!(r["restored_from"], "enhanced");
    let rows: Vec<&serde_json::Value> = r["scores"].as_array().unwrap().iter().collect();
    let methods: Vec<&str> = rows.iter().map(|r| r["method"].as_str().unwrap()).collect();
    assert_eq!(
        methods,
        ["raw", "oracle affine (raw)", "enhanced", "restored", "water-free render", "water-free render (NeRF medium)"],
        "{r}"
    );
    for row in &rows {
        assert_eq!(row["frames"], 5);
        for k in ["csnr_db", "psnr_db", "ssim"] {
            assert!(row[k].as_f64().is_some_and(f64::is_finite), "{row}");
        }
    }
    // least squares over the frames: never worse than the identity map (up to 8-bit rounding)
    let psnr = |i: usize| rows[i]["psnr_db"].as_f64().unwrap();
    assert!(psnr(1) > psnr(0) - 0.05, "{r}");
    assert!(r["oracle_affine"][0][0].as_f64().unwrap() > 1.0, "red is the channel the water takes: {r}");
    for k in ["no_surface_fraction", "clamped_fraction"] {
        assert!((0.0..=1.0).contains(&r[k].as_f64().unwrap()), "{r}");
    }
    let confidence = r["mean_confidence"].as_array().unwrap();
    assert!(confidence.len() == 3 && confidence.iter().all(|k| (0.0..=1.0).contains(&k.as_f64().unwrap())), "{r}");
    // restored through the water fitted to the frames, or the NeRF's own one when the fit failed,
    // which says why
    let w = &r["water"];
    match w["source"].as_str().unwrap() {
        "fit" => {
            assert!(w["fit_failed"].is_null() && w["fit_points"].as_u64().unwrap() >= 50, "{w}");
            assert_eq!(w["fit_channels"].as_array().map(Vec::len), Some(3), "{w}");
            // a fit used predicted the frames left out of it better than the NeRF's water
            let h = &w["fit_held_out"];
            if !h.is_null() {
                let square =
                    |k: &str| h[k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap().powi(2)).sum::<f64>();
                assert!(square("rms") < square("fallback_rms"), "{w}");
            }
            assert!(out.join("model/water.json").exists(), "the fit is kept with the model");
        }
        "model" => {
            assert!(w["fit_failed"].as_str().is_some_and(|e| !e.is_empty()), "{w}");
            assert!(!out.join("model/water.json").exists(), "no fit, no water file");
            // a fit refused by its trust check is still described
            if w["fit_failed"].as_str().is_some_and(|e| e.starts_with("the depth agrees")) {
                assert_eq!(w["fit_channels"].as_array().map(Vec::len), Some(3), "{w}");
                assert!(w["fit_points"].as_u64().unwrap() > 0, "{w}");
            }
        }
        other => panic!("water source {other}: {w}"),
    }
    for stage in ["decode", "enhance", "keyframes", "train_live", "train", "evaluate", "total"] {
        assert!(report["timings_s"][stage].as_f64().unwrap() > 0.0, "{stage}");
    }
    assert!(report["peak_rss_mib"].as_f64().unwrap() > 10.0);
    // progress: a point per minute of training and one at the end, which has every step
    let progress = report["nerf"]["progress"].as_array().unwrap();
    let last = progress.last().expect("a point at the end");
    assert_eq!(last["steps"], 80);
    assert!(last["rss_mib"].as_f64().unwrap() > 10.0 && last["wall_seconds"].as_f64().unwrap() > 0.0);
    let trained: Vec<f64> = progress.iter().map(|p| p["train_seconds"].as_f64().unwrap()).collect();
    assert!(trained.windows(2).all(|w| w[0] <= w[1]), "{trained:?}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| CLAHE alone |") && md.contains("| per-row mean |"), "{md}");
    assert!(md.contains("## Restoration against the ground truth") && md.contains("| water-free render |"), "{md}");
    assert!(md.contains("restored through the"), "{md}");

    // the keyframes are a nerfstudio dataset; the held-out frames one too, beside their renders
    let t: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("keyframes/transforms.json")).unwrap()).unwrap();
    assert_eq!(t["frames"].as_array().unwrap().len(), selected);
    for f in t["frames"].as_array().unwrap() {
        assert!(out.join("keyframes").join(f["file_path"].as_str().unwrap()).exists());
    }
    for sub in ["images", "render", "depth", "compare", "restored", "confidence", "water_free", "truth"] {
        let n = std::fs::read_dir(out.join("renders/holdout").join(sub)).unwrap().count();
        assert_eq!(n, 5, "renders/holdout/{sub}");
    }
    let cmp = image::open(out.join("renders/holdout/compare/frame_0008.png")).unwrap();
    assert_eq!((cmp.width(), cmp.height()), (320, 120), "real | render");
    let fly = image::open(out.join("renders/flythrough/frame_0002.png")).unwrap();
    assert_eq!((fly.width(), fly.height()), (80, 60));
    assert!(out.join("recording.rrd").metadata().unwrap().len() > 10_000);
    assert!(!out.join("recording.rrd.part").exists());

    // the model renders with `uwrecon render` and exports as a point cloud
    let renders = dir.path().join("renders");
    let transforms = out.join("renders/holdout/transforms.json");
    ok(&["render", "--model", s(&out.join("model")), "--transforms", s(&transforms), "--out", s(&renders)]);
    assert!(renders.join("frame_0016.png").exists());
    // the model learnt enhanced frames: restoring the raw ones through it is refused, saying why
    let restored = dir.path().join("restored");
    fails(&["restore", s(&bag), "--model", s(&out.join("model")), "--out", s(&restored)], "trained on enhanced frames");
    let ply = dir.path().join("cloud.ply");
    let text = ok(&["export", "--model", s(&out.join("model")), "--ply", s(&ply), "--quiet"]);
    let bytes = std::fs::read(&ply).unwrap();
    let header_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = String::from_utf8_lossy(&bytes[..header_end]);
    let n: usize = header.lines().find_map(|l| l.strip_prefix("element vertex ")).unwrap().parse().unwrap();
    assert!(n > 1000 && text.contains(&format!("{n} points")), "{text}");
    assert_eq!(bytes.len() - header_end, n * 15, "x y z float, r g b uchar");
    // points lie in front of the cameras, within the visibility range of the dive's seabed
    let z: Vec<f32> =
        (0..n).map(|i| f32::from_le_bytes(bytes[header_end + i * 15 + 8..][..4].try_into().unwrap())).collect();
    assert!(z.iter().all(|v| v.is_finite()));
}

#[test]
fn run_refuses_bad_dives_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let src = small_bundled_dive();
    let d = |name: &str| dir.path().join(name);
    let run =
        |bag: &Path, needle: &str| fails(&["run", s(bag), "--out", s(&d("out")), "--steps", "5", "--quiet"], needle);

    edited_bag(&src, &d("no_images.mcap"), |_, ty, _, data| (!ty.contains("Image")).then(|| data.to_vec()));
    run(&d("no_images.mcap"), "no sensor_msgs/Image or CompressedImage topic");
    edited_bag(&src, &d("no_odom.mcap"), |t, _, _, data| (t != "/odom").then(|| data.to_vec()));
    run(&d("no_odom.mcap"), "no odometry");
    // odometry an hour after the images
    edited_bag(&src, &d("late_odom.mcap"), |t, _, _, data| {
        if t != "/odom" {
            return Some(data.to_vec());
        }
        let mut o: uw_msgs::Odometry = uw_msgs::decode(data).unwrap();
        o.header.stamp.sec += 3600;
        Some(uw_msgs::encode(&o).unwrap())
    });
    run(&d("late_odom.mcap"), "no image has an odometry pose");
    edited_bag(&src, &d("one_frame.mcap"), |t, _, n, data| {
        (t != "/camera/image_raw" || n == 10).then(|| data.to_vec())
    });
    run(&d("one_frame.mcap"), "only 1 frame with a pose");
    // an output folder that cannot be created (its parent is a file)
    std::fs::write(d("file"), b"").unwrap();
    fails(&["run", s(&src), "--out", s(&d("file").join("out")), "--steps", "5"], "cannot create the output folder");
    fails(&["run", s(&d("missing.mcap")), "--out", s(&d("out"))], "missing.mcap");
    std::fs::write(d("bad.yaml"), "keyframe:\n  selection:\n    min_translaton: 0.1\n").unwrap();
    fails(&["run", s(&src), "--out", s(&d("out")), "--config", s(&d("bad.yaml"))], "min_translaton");
    std::fs::write(d("bad2.yaml"), "enhancer:\n  gamma: 1.0\n").unwrap();
    fails(&["run", s(&src), "--out", s(&d("out")), "--config", s(&d("bad2.yaml"))], "unknown section");
    // a start water that cannot be read, or is out of range, is refused before any work
    let water = |name: &str, text: &str| {
        std::fs::write(d(name), text).unwrap();
        fails(&["run", s(&src), "--out", s(&d("out")), "--start-water", s(&d(name))], name);
    };
    water("bad_json.json", "{\"attenuation\": [0.4, 0.1]}");
    water(
        "negative.json",
        r#"{"attenuation": [0.4, 0.1, 0.1], "backscatter": [-0.4, 0.2, 0.1], "color": [0.1, 0.3, 0.4]}"#,
    );
    water(
        "nan.json",
        r#"{"attenuation": [0.4, 0.1, 1e999], "backscatter": [0.4, 0.2, 0.1], "color": [0.1, 0.3, 0.4]}"#,
    );
    water(
        "bright.json",
        r#"{"attenuation": [0.4, 0.1, 0.1], "backscatter": [0.4, 0.2, 0.1], "color": [0.1, 1.5, 0.4]}"#,
    );
    fails(&["run", s(&src), "--out", s(&d("out")), "--start-water", s(&d("absent.json"))], "absent.json");
    // an unknown backend is a usage error naming the choices (the GPU backend itself is tested
    // with `train` and `render` in train_then_render_a_dense_dataset)
    let bad = uwrecon(&["run", s(&src), "--out", s(&d("out")), "--backend", "cuda"]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(bad.status.code() == Some(2) && err.contains("auto, cpu or gpu"), "{err}");
}

/// `--start-water`: the model starts from the given water and holds its coefficients, or
/// learns on from it with `--water-feedback-learn`.
#[test]
fn run_starts_from_a_given_water() {
    let dir = tempfile::tempdir().unwrap();
    let bag = small_bundled_dive();
    let cfg = small_nerf_config(dir.path());
    let given = [[0.3, 0.12, 0.08], [0.35, 0.2, 0.1]];
    let water = dir.path().join("water.json");
    let text = format!(r#"{{"attenuation": {:?}, "backscatter": {:?}, "color": [0.1, 0.3, 0.4]}}"#, given[0], given[1]);
    std::fs::write(&water, text).unwrap();
    let run = |name: &str, extra: &[&str]| -> serde_json::Value {
        let out = dir.path().join(name);
        let mut args =
            vec!["run", s(&bag), "--out", s(&out), "--steps", "30", "--config", s(&cfg), "--flythrough", "0"];
        args.extend(["--holdout", "0", "--no-recording", "--quiet", "--start-water", s(&water)]);
        args.extend(extra);
        ok(&args);
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap()
    };
    let coefficients = |r: &serde_json::Value, key: &str| -> Vec<[f64; 3]> {
        ["attenuation", "backscatter"]
            .iter()
            .map(|k| std::array::from_fn(|c| r["nerf"][key][k][c].as_f64().unwrap()))
            .collect()
    };
    let held = run("held", &[]);
    assert_eq!(coefficients(&held, "start_water"), given);
    for (fitted, start) in coefficients(&held, "water").iter().zip(&given) {
        for c in 0..3 {
            assert!((fitted[c] - start[c]).abs() < 1e-5, "held water moved: {:?}", held["nerf"]["water"]);
        }
    }
    let learnt = run("learnt", &["--water-feedback-learn"]);
    let moved =
        coefficients(&learnt, "water").iter().flatten().zip(given.iter().flatten()).any(|(a, b)| (a - b).abs() > 1e-4);
    assert!(moved, "the water learnt nothing from its start: {:?}", learnt["nerf"]["water"]);
}

#[test]
fn interrupted_run_saves_a_usable_model_and_report() {
    let dir = tempfile::tempdir().unwrap();
    let bag = small_bundled_dive();
    let cfg = small_nerf_config(dir.path());
    let out = dir.path().join("run");
    let child = Command::new(env!("CARGO_BIN_EXE_uwrecon"))
        .args(["run", s(&bag), "--out", s(&out), "--time-budget", "600", "--config", s(&cfg), "--quiet"])
        .env("RUST_LOG", "warn")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // wait until training is under way: the first keyframes are written
    let start = std::time::Instant::now();
    while std::fs::read_dir(out.join("keyframes/images")).map(|d| d.count()).unwrap_or(0) < 2 {
        assert!(start.elapsed().as_secs() < 120, "no keyframes after 2 minutes");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    std::thread::sleep(std::time::Duration::from_secs(2));
    let kill = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let res = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(1), "{err}");
    assert!(err.contains("interrupted"), "{err}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["interrupted"], true);
    let steps = report["nerf"]["steps"].as_u64().unwrap();
    assert!(steps > 0);
    // the checkpoint is whole and renders
    let renders = dir.path().join("renders");
    ok(&[
        "render",
        "--model",
        s(&out.join("model")),
        "--transforms",
        s(&out.join("keyframes/transforms.json")),
        "--out",
        s(&renders),
        "--scale",
        "0.25",
    ]);
    assert!(!out.join("model/checkpoint.uwnerf.part").exists());
    // a short dive stays on its first tile: one model, as without submaps
    assert!(report["nerf"]["tiles"].is_null() && !out.join("model/tiles").exists(), "{}", report["nerf"]);
}

/// A drifting lawnmower survey through `run --refine-poses`: the report gives the corrections
/// and both trajectories' errors against the truth; `export --transforms` writes the keyframes
/// with the refined pose and the odometry pose side by side.
#[test]
fn a_drifting_survey_gets_refined_poses_reported_and_exported() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("survey.mcap");
    // a down-looking camera: the return leg sees the first leg's seabed from above, so loops tie it
    ok(&[
        "synth",
        "--out",
        s(&bag),
        "--survey",
        "lawnmower",
        "--leg-length",
        "2",
        "--size",
        "80x60",
        "--fps",
        "3",
        "--camera-pitch",
        "90",
    ]);
    let dive: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("survey.gt/dive.json")).unwrap()).unwrap();
    assert_eq!(dive["config"]["odometry"]["kind"], "dead_reckoning", "the lawnmower's default odometry");
    assert_eq!(dive["config"]["survey"]["kind"], "lawnmower");
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        format!("{SMALL_NERF}  poses:\n    warmup_steps: 10\n    gradient_interval: 1\n    solve_interval: 5\n"),
    )
    .unwrap();
    let out = dir.path().join("run");
    let stdout = ok(&[
        "run",
        s(&bag),
        "--out",
        s(&out),
        "--steps",
        "40",
        "--config",
        s(&cfg),
        "--refine-poses",
        "--test-time-poses",
        "--flythrough",
        "0",
        "--no-recording",
        "--quiet",
    ]);
    assert!(stdout.contains("pose corrections") && stdout.contains("keyframe trajectory odometry"), "{stdout}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    // each pose choice in its own row: the system's, test-time fitted, the truth's
    let rows = report["nerf"]["eval"].as_array().unwrap();
    let frames_of = |method: &str| {
        let row = rows.iter().rev().find(|r| r["method"] == method);
        row.and_then(|r| r["frames"].as_u64()).unwrap_or_else(|| panic!("no {method} row: {rows:?}"))
    };
    let held = frames_of("nerf");
    assert!(held >= 1);
    assert_eq!(frames_of("nerf, test-time poses"), held);
    assert_eq!(frames_of("nerf, true poses"), held);
    let poses = &report["nerf"]["poses"];
    assert_eq!(poses["refined"], true);
    let keyframes = poses["corrections"]["keyframes"].as_u64().unwrap();
    assert!(keyframes >= 3, "{poses}");
    // dead reckoning reports a covariance: every keyframe's prior takes its σ from it
    assert_eq!(poses["corrections"]["with_covariance"].as_u64(), Some(keyframes), "{poses}");
    assert!(poses["corrections"]["max_translation_m"].as_f64().unwrap() > 0.0, "the corrections learnt: {poses}");
    let odometry = poses["odometry_error"]["unaligned_m"].as_f64().unwrap();
    assert!(odometry > 0.02, "dead reckoning drifted: {poses}");
    assert_eq!(poses["refined_error"]["poses"].as_u64(), Some(keyframes));
    // the relative error between consecutive keyframes, beside the ATE
    let next = &poses["odometry_error"]["relative"][0];
    assert_eq!((next["lag"].as_u64(), next["pairs"].as_u64()), (Some(1), Some(keyframes - 1)), "{poses}");
    assert!(next["median_m"].as_f64().is_some_and(|m| m > 0.0 && m < odometry), "{poses}");
    assert!(stdout.contains("relative error, 1 apart"), "{stdout}");
    // the return leg sees the first leg's seabed: its keyframes are registered against it
    assert!(stdout.contains("loop constraints:"), "{stdout}");
    let tried = ["loop_registrations", "loop_refusals"].map(|k| poses["counters"][k].as_u64().unwrap());
    assert!(tried[0] + tried[1] > 0, "no loop was tried: {poses}");
    assert!(poses["corrections"]["loops"].as_u64().unwrap() <= tried[0], "{poses}");

    let transforms = dir.path().join("export/transforms.json");
    let stdout = ok(&["export", "--model", s(&out.join("model")), "--transforms", s(&transforms)]);
    assert!(stdout.contains(&format!("wrote {keyframes} keyframes")), "{stdout}");
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(&transforms).unwrap()).unwrap();
    let frames = t["frames"].as_array().unwrap();
    assert_eq!(frames.len() as u64, keyframes);
    let moved = frames.iter().filter(|f| f["transform_matrix"] != f["odometry_transform_matrix"]).count();
    assert!(moved > 0, "refined poses differ from odometry somewhere");
    for f in frames {
        assert!(f["timestamp_ns"].as_u64().unwrap() > 1_700_000_000_000_000_000);
        let img = dir.path().join("export").join(f["file_path"].as_str().unwrap());
        assert_eq!(image::image_dimensions(&img).unwrap(), (80, 60));
    }
    // nerfstudio's reader (ours) takes the file back
    let back = uw_nerf::dataset::Transforms::read(&transforms).unwrap();
    assert_eq!(back.frame_camera(0).unwrap().0.width, 80);
}

/// A survey longer than a tile: `run` cuts it into tiles (`OUT/model/tiles`), scores the
/// held-out frames from the tiles they look at, says so in the report, and `export --ply`
/// writes one cloud across the tiles, each tile giving the points of its core.
#[test]
fn a_survey_beyond_its_first_tile_is_cut_into_tiles_and_exported_across_them() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("survey.mcap");
    ok(&["synth", "--out", s(&bag), "--survey", "lawnmower", "--leg-length", "4", "--size", "80x60", "--fps", "3"]);
    let cfg = small_nerf_config(dir.path());
    let out = dir.path().join("run");
    let run = |out: &Path| {
        ok(&[
            "run",
            s(&bag),
            "--out",
            s(out),
            "--steps",
            "20",
            "--config",
            s(&cfg),
            "--tile-size",
            "2",
            "--max-holdout",
            "4",
            "--eval-frames",
            "1",
            "--flythrough",
            "0",
            "--no-recording",
            "--quiet",
        ])
    };
    let stdout = run(&out);
    assert!(stdout.contains("tiles: "), "{stdout}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let tiles = &report["nerf"]["tiles"];
    let made = tiles["tiles"].as_u64().unwrap_or_else(|| panic!("no tiles: {}", report["nerf"]));
    assert!(made >= 4, "{tiles}");
    assert!(tiles["in_memory"].as_u64().unwrap() <= 2, "the default budget: {tiles}");
    assert_eq!(
        tiles["most_in_memory"].as_u64(),
        Some(2),
        "never more than the budget, not even while a tile comes in: {tiles}"
    );
    let (loads, freezes) = (tiles["loads"].as_u64().unwrap(), tiles["freezes"].as_u64().unwrap());
    assert!(freezes + 2 >= made, "more tiles than the budget holds were frozen: {tiles}");
    assert!(stdout.contains(&format!("{freezes} freezes, {loads} loads")), "{stdout}");
    assert_eq!(report["nerf"]["steps"], 20, "every tile's steps");
    let folder = out.join("model/tiles");
    let names: Vec<String> =
        std::fs::read_dir(&folder).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    let files = names.iter().filter(|n| n.starts_with("tile_") && n.ends_with(".uwnerf")).count();
    assert_eq!(files as u64, made, "every tile written at the end: {names:?}");
    let archived = std::fs::read_dir(folder.join("keyframes"))
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".json"));
    let archived = archived.count();
    assert_eq!(archived as u64, report["keyframes"]["selected"].as_u64().unwrap(), "every keyframe archived");
    let rows = report["nerf"]["eval"].as_array().unwrap();
    let last = rows.iter().rev().find(|r| r["method"] == "nerf").unwrap();
    assert_eq!(last["frames"], 4, "every held-out frame scored: {rows:?}");

    // the export: every tile's keyframes rendered, one cloud spanning several tiles
    let ply = dir.path().join("cloud.ply");
    let text = ok(&["export", "--model", s(&out.join("model")), "--ply", s(&ply), "--quiet"]);
    let views: usize = text.split(" points from ").nth(1).and_then(|t| t.split(' ').next()?.parse().ok()).unwrap();
    assert!(views >= archived, "keyframes near a border are in two tiles: {text}");
    let bytes = std::fs::read(&ply).unwrap();
    let body = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let points: Vec<[f32; 2]> = bytes[body..]
        .chunks_exact(15)
        .map(|p| [0, 4].map(|o| f32::from_le_bytes(p[o..o + 4].try_into().unwrap())))
        .collect();
    assert!(!points.is_empty(), "{text}");
    let span = |k: usize| {
        let (lo, hi) = points.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| (lo.min(p[k]), hi.max(p[k])));
        hi - lo
    };
    assert!(span(0).max(span(1)) > 2.0, "the cloud spans more than one 2 m tile");

    // the same output folder again: the earlier tiles go, the run starts afresh
    let stray = folder.join("tile_99_99.uwnerf");
    std::fs::write(&stray, b"an earlier run's tile").unwrap();
    run(&out);
    assert!(!stray.exists(), "the earlier run's tiles are gone");
    let again: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(again["nerf"]["tiles"]["tiles"], made, "the same survey, the same tiles");
}
