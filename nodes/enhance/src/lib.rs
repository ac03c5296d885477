//! Underwater image enhancement (paper §3.1): statistical color correction, CLAHE on
//! lightness, Bayesian Retinex illumination with gamma, temporally consistent across frames.
//!
//! Everything works on caller buffers: [`Enhancer::enhance`] reads an rgb8 frame and writes
//! one, allocating only when the image size changes.

pub mod clahe;
pub mod color;
pub mod correction;
pub mod denoise;
mod pipeline;
mod pixels;
pub mod retinex;
mod simd;

pub use correction::ColorMode;
pub use pipeline::{EnhanceConfig, EnhanceError, Enhancer, FrameReport};
