//! The bodies of the fuzz targets (run by libFuzzer from `fuzz/libfuzzer`, see
//! `scripts/fuzz.sh`) and their seed corpus. Each body feeds arbitrary bytes to one decoder of
//! untrusted input, exactly as the nodes and the CLI call it, and returns whether the input was
//! accepted; a panic, an abort or an allocation beyond libFuzzer's memory limit is a bug.
//!
//! The unit test here runs every body on the seed corpus and on every input that once
//! crashed a target (`fuzz/regressions/TARGET/`), so each crash found stays fixed.

use std::path::Path;

use uw_msgs::{MessageTypeVisitor, RosMessage};

pub mod seeds;

/// The targets, by name.
pub const TARGETS: &[&str] =
    &["cdr", "mcap", "image_raw", "image_compressed", "params_yaml", "checkpoint", "transforms_json"];

/// Runs target `name` on `data`; `None` for an unknown target, else whether the input was accepted.
pub fn run(name: &str, data: &[u8]) -> Option<bool> {
    Some(match name {
        "cdr" => cdr(data),
        "mcap" => mcap(data),
        "image_raw" => image_raw(data),
        "image_compressed" => image_compressed(data),
        "params_yaml" => params_yaml(data),
        "checkpoint" => checkpoint(data),
        "transforms_json" => transforms_json(data),
        _ => return None,
    })
}

/// Decodes and re-encodes a CDR payload as one of the message types we know.
struct RoundTrip<'a>(&'a [u8]);

impl MessageTypeVisitor for RoundTrip<'_> {
    type Output = bool;
    fn visit<M: RosMessage + Clone + std::fmt::Debug + Send + Sync + 'static>(self) -> bool {
        let Ok(msg) = uw_msgs::decode::<M>(self.0) else { return false };
        // whatever decodes encodes again, and that encoding is stable
        let Ok(bytes) = uw_msgs::encode(&msg) else { panic!("{} decoded but does not encode", M::ROS_NAME) };
        match uw_msgs::decode::<M>(&bytes) {
            Ok(again) => assert_eq!(uw_msgs::encode(&again).ok(), Some(bytes), "{} re-encoding differs", M::ROS_NAME),
            Err(e) => panic!("{}: own encoding does not decode: {e}", M::ROS_NAME),
        }
        true
    }
}

/// First byte: the message type (index into [`uw_msgs::KNOWN_TYPES`]); the rest: a CDR payload
/// with its encapsulation header, as a DDS sample or a bag message carries it. Images also go
/// through the pixel conversion the nodes apply.
pub fn cdr(data: &[u8]) -> bool {
    let Some((&which, payload)) = data.split_first() else { return false };
    let type_name = uw_msgs::KNOWN_TYPES[which as usize % uw_msgs::KNOWN_TYPES.len()];
    let accepted = uw_msgs::visit_known_type(type_name, RoundTrip(payload)).unwrap_or(false);
    if accepted && uw_msgs::image_conv::is_image_type(type_name) {
        let _ = uw_msgs::image_conv::decode_image_message(type_name, payload);
    }
    accepted
}

/// A whole MCAP file: summary, info, and every message read and decoded as its channel's type.
pub fn mcap(data: &[u8]) -> bool {
    let Ok(bag) = uw_bag::BagReader::from_bytes(data.to_vec(), "fuzz.mcap") else { return false };
    let _ = bag.info();
    let Ok(messages) = bag.messages(&uw_bag::ReadOptions::default()) else { return false };
    for m in messages {
        let Ok(m) = m else { return false };
        if m.channel.is_ros2_cdr() {
            let type_name = uw_msgs::normalize_type_name(&m.channel.type_name);
            let _ = uw_msgs::visit_known_type(&type_name, RoundTrip(&m.data));
        }
    }
    true
}

/// Encodings a raw image may claim: all we support and some we don't.
const ENCODINGS: &[&str] =
    &["rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "mono16", "16UC1", "yuv422", "bayer_rggb8", "", "32FC1"];

/// A raw `sensor_msgs/Image`: width (u16), height (u16), step (u32), encoding (index into a list),
/// is_bigendian, then the pixel bytes.
pub fn image_raw(data: &[u8]) -> bool {
    if data.len() < 10 {
        return false;
    }
    let msg = uw_msgs::Image {
        header: Default::default(),
        width: u16::from_le_bytes([data[0], data[1]]).into(),
        height: u16::from_le_bytes([data[2], data[3]]).into(),
        step: u32::from_le_bytes([data[4], data[5], data[6], data[7]]),
        encoding: ENCODINGS[data[8] as usize % ENCODINGS.len()].to_string(),
        is_bigendian: data[9] & 1,
        data: data[10..].to_vec(),
    };
    let Ok(rgb) = uw_msgs::image_conv::image_to_rgb8(&msg) else { return false };
    assert_eq!((rgb.width(), rgb.height()), (msg.width, msg.height));
    // what the nodes do next with an accepted frame: enhance it and measure its sharpness
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    if let Ok(mut enhancer) = uw_enhance::Enhancer::new(uw_enhance::EnhanceConfig::default()) {
        let mut out = vec![0u8; rgb.as_raw().len()];
        let _ = enhancer.enhance(rgb.as_raw(), w, h, &mut out);
    }
    let _ = uw_keyframe::sharpness::sharpness(rgb.as_raw(), w, h, &mut Vec::new());
    true
}

/// `format` strings a compressed image may carry.
const FORMATS: &[&str] = &["jpeg", "png", "rgb8; jpeg compressed bgr8", "bgr8; png compressed bgr8", "", "tiff", "jpg"];

/// A `sensor_msgs/CompressedImage`: format (index into a list), then the compressed bytes.
pub fn image_compressed(data: &[u8]) -> bool {
    let Some((&which, bytes)) = data.split_first() else { return false };
    let msg = uw_msgs::CompressedImage {
        header: Default::default(),
        format: FORMATS[which as usize % FORMATS.len()].to_string(),
        data: bytes.to_vec(),
    };
    uw_msgs::image_conv::compressed_to_rgb8(&msg).is_ok()
}

/// A params file as the nodes read it (`NODE: ros__parameters:`), typed as each node's
/// parameters and validated.
pub fn params_yaml(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else { return false };
    let mut any = false;
    for node in ["enhance_node", "keyframe_node", "nerf_node"] {
        let mut merged = uw_common::params::Mapping::new();
        if uw_common::params::merge_file(text, &["/**", node], &mut merged).is_err() {
            return false;
        }
        any |= match node {
            "enhance_node" => {
                uw_common::params::typed::<uw_enhance::EnhanceConfig>(&merged).is_ok_and(|c| c.validate().is_ok())
            }
            "keyframe_node" => uw_common::params::typed::<uw_keyframe::params::KeyframeParams>(&merged)
                .is_ok_and(|c| c.validate().is_ok()),
            _ => uw_common::params::typed::<uw_session::params::NerfNodeParams>(&merged)
                .is_ok_and(|c| c.validate().is_ok()),
        };
    }
    any
}

/// A NeRF checkpoint, as `nerf_node` and `uwrecon render` load it: once as given and once with
/// its CRC made right, so the fuzzer gets past the checksum into the header and sections.
pub fn checkpoint(data: &[u8]) -> bool {
    let path = Path::new("fuzz.uwnerf");
    let as_given = uw_nerf::Trainer::from_checkpoint_bytes(data, path).is_ok();
    let mut fixed = data.to_vec();
    fixed.extend_from_slice(&crc32fast::hash(data).to_le_bytes());
    match uw_nerf::Trainer::from_checkpoint_bytes(&fixed, path) {
        Ok(mut trainer) => {
            // a loaded model must be usable: render a tiny view from its first keyframe's pose
            if let Some(k) = trainer.keyframes().first() {
                let (pose, intrinsics) =
                    (k.pose, k.intrinsics.scaled(8.0 / k.intrinsics.width.max(k.intrinsics.height).max(1) as f64));
                let _ = trainer.render(&pose, &intrinsics);
            }
            true
        }
        Err(_) => as_given,
    }
}

/// A nerfstudio `transforms.json`: parsed, and every frame's camera built.
pub fn transforms_json(data: &[u8]) -> bool {
    let Ok(t) = uw_nerf::dataset::Transforms::parse(data) else { return false };
    (0..t.frames.len()).map(|i| t.frame_camera(i).is_ok()).fold(false, |a, b| a | b) || t.frames.is_empty()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every body on every seed (most must be accepted: a seed corpus the decoders reject
    /// teaches the fuzzer nothing) and on every input that once crashed a target.
    #[test]
    fn seeds_and_regressions() {
        let root = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("run by cargo")).join("..");
        let corpus = seeds::generate(&root).expect("seed corpus");
        for target in TARGETS {
            let mine: Vec<_> = corpus.iter().filter(|s| s.target == *target).collect();
            assert!(!mine.is_empty(), "{target}: no seeds");
            let accepted = mine.iter().filter(|s| run(target, &s.bytes) == Some(true)).count();
            assert!(accepted * 2 > mine.len(), "{target}: only {accepted} of {} seeds accepted", mine.len());
            let dir = root.join("fuzz/regressions").join(target);
            for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
                let bytes = std::fs::read(entry.path()).unwrap();
                // must return (accepted or not), not crash
                let _ = run(target, &bytes);
            }
        }
        assert_eq!(run("nope", b""), None);
    }
}
