//! What every uwrecon crate shares and no single stage owns: atomic file replacement (nothing is
//! lost when a process is killed mid-write) and a deterministic random number generator (the
//! same numbers on every platform and crate version, so seeded runs reproduce), ROS 2 params
//! files merged into typed configs, order statistics.

pub mod fs;
pub mod params;
pub mod proc;
pub mod rng;
pub mod stats;
pub mod yaml;

pub use fs::{replace_dir, write_atomic, write_atomic_with};
pub use rng::Rng;
