//! uwrecon: the command-line tool's library (the binary in `main.rs` is argument parsing only).
//!
//! - [`synth`]: deterministic synthetic dives with ground truth;
//! - [`info`]: bag statistics like `ros2 bag info`;
//! - [`frames`]: image export.

pub mod frames;
pub mod fsutil;
pub mod info;
pub mod synth;
