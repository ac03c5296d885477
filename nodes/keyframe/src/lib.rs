//! Keyframe selection (paper §3.2 with the errata of docs/conventions.md): camera poses from an odometry
//! buffer and the static TF chain, Laplacian sharpness, and (next) scoring and selection.

pub mod params;
pub mod poses;
pub mod select;
pub mod sharpness;
