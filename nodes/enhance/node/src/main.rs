//! enhance_node: enhances the camera stream.
//!
//! Subscribes `camera/image_raw` (sensor_msgs/Image: rgb8, bgr8, rgba8, bgra8, mono8, mono16)
//! and `camera/image_raw/compressed` (sensor_msgs/CompressedImage: jpeg, png), publishes
//! `camera/enhanced` (sensor_msgs/Image rgb8, header copied), all with the sensor-data QoS.
//! Parameters: launch_scripts/params/enhance.yaml (`--ros-args --params-file FILE -p name:=value`).
//! Every parameter can be set while the node runs (`ros2 param set`); the enhancer restarts with
//! it. A frame that does not decode is counted and skipped; the node keeps running.

use std::time::{Duration, Instant};

use anyhow::Context;
use uw_enhance::{EnhanceConfig, Enhancer};
use uw_msgs::image_conv::{compressed_to_rgb8, image_to_rgb8, rgb8_to_image};
use uw_msgs::{CompressedImage, Image};
use uw_ros::{
    Diagnostics, DiagnosticsPublisher, Health, NodeClock, ParamServer, ParamSpec, Problems, Qos, Range, RosNode,
    Shutdown,
};

/// The documented defaults (`--help`, and the parameters' descriptions).
const PARAMS_DOC: &str = include_str!("../../../../launch_scripts/params/enhance.yaml");

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> anyhow::Result<()> {
    let Some(start) = uw_ros::start_node::<EnhanceConfig>("enhance_node", PARAMS_DOC)? else {
        return Ok(());
    };
    let (name, config, mut recorder) = (start.name, start.params, start.recorder);
    config.validate().with_context(|| format!("parameters of {name}"))?;
    let shutdown = Shutdown::install()?;
    let mut node = RosNode::new(&start.args, "enhance_node")?;
    let mut clock = NodeClock::new(&mut node, start.use_sim_time)?;
    // every parameter is live: the enhancer is rebuilt with the new ones
    let live = ParamSpec {
        live: &["*"],
        ranges: &[("retinex_iterations", Range::Integer(1, 20)), ("retinex_max_side", Range::Integer(8, 1024))],
    };
    let check = |c: &EnhanceConfig| c.validate().map_err(|e| e.to_string());
    let mut param_server = ParamServer::new(&mut node, config.clone(), PARAMS_DOC, live, start.runtime_params, check)?;
    let raw = node.subscribe::<Image>("camera/image_raw", Qos::SensorData)?;
    let compressed = node.subscribe::<CompressedImage>("camera/image_raw/compressed", Qos::SensorData)?;
    let enhanced = node.publisher::<Image>("camera/enhanced", Qos::SensorData)?;
    let mut enhancer = Enhancer::new(config)?;
    let mut diag = Diagnostics::default();
    let problems = Problems::default();
    let mut status = DiagnosticsPublisher::new(&mut node, start.diagnostics_period, "cpu")?;
    let mut out = Vec::new();
    log::info!(
        "{name}: {} + {} → {}",
        node.resolve("camera/image_raw"),
        node.resolve("camera/image_raw/compressed"),
        node.resolve("camera/enhanced")
    );
    while !shutdown.requested() {
        let mut busy = false;
        if let Some(config) = param_server.poll() {
            // checked by the server: it builds
            enhancer = Enhancer::new(config)?;
        }
        if clock.poll(&name).is_some() {
            // a new stream: nothing carries over from the frames before
            enhancer.reset();
        }
        // one message per topic per round, so neither input starves the other
        let frame = match raw.take() {
            Ok(Some((msg, _))) => Some(image_to_rgb8(&msg).map(|rgb| (msg.header, rgb)).map_err(|e| e.to_string())),
            Ok(None) => None,
            Err(e) => Some(Err(format!("undecodable Image message: {e:?}"))),
        };
        let frame2 = match compressed.take() {
            Ok(Some((msg, _))) => {
                Some(compressed_to_rgb8(&msg).map(|rgb| (msg.header, rgb)).map_err(|e| e.to_string()))
            }
            Ok(None) => None,
            Err(e) => Some(Err(format!("undecodable CompressedImage message: {e:?}"))),
        };
        for f in [frame, frame2].into_iter().flatten() {
            busy = true;
            diag.frames_in += 1;
            let start = Instant::now();
            let (header, rgb) = match f {
                Ok(x) => x,
                Err(e) => {
                    diag.rejected += 1;
                    log::warn!("{name}: frame rejected: {e}");
                    continue;
                }
            };
            let (w, h) = (rgb.width() as usize, rgb.height() as usize);
            out.resize(w * h * 3, 0);
            if let Err(e) = enhancer.enhance(rgb.as_raw(), w, h, &mut out) {
                diag.rejected += 1;
                log::warn!("{name}: frame rejected: {e}");
                continue;
            }
            let Some(img) = image::RgbImage::from_raw(w as u32, h as u32, std::mem::take(&mut out)) else {
                continue;
            };
            recorder.image("camera/enhanced", header.stamp.as_nanos(), &img);
            let msg = rgb8_to_image(&img, header);
            out = img.into_raw();
            match enhanced.publish(msg) {
                Ok(()) => diag.published(start.elapsed()),
                Err(e) => log::warn!("{name}: publish failed: {e:?}"),
            }
        }
        diag.maybe_report(&name, Duration::from_secs(10));
        let now = Instant::now();
        if status.due(now)
            && let Err(e) = status.publish(&mut diag, &problems, Health::default(), clock.now(), now)
        {
            log::warn!("{name}: /diagnostics publish failed: {e}");
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    uw_ros::finish_node(&name, recorder, &diag, &problems);
    Ok(())
}
