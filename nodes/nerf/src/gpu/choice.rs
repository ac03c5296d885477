//! Which backend trains and renders, and making it.

use super::{AdapterFilter, GpuBackend, GpuContext};
use crate::backend::{BackendError, NerfBackend};
use crate::cpu::CpuBackend;
use crate::error::NerfError;
use crate::model::Model;

/// Which backend trains and renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    /// A hardware GPU when one is usable, else the CPU (a software adapter such as lavapipe is
    /// slower than the CPU backend and is never chosen).
    #[default]
    Auto,
    /// The CPU backend.
    Cpu,
    /// The GPU backend on the best adapter, software ones included; an error without one.
    Gpu,
}

impl std::str::FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(BackendChoice::Auto),
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            _ => Err(format!("backend {s:?}: expected auto, cpu or gpu")),
        }
    }
}

impl std::fmt::Display for BackendChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BackendChoice::Auto => "auto",
            BackendChoice::Cpu => "cpu",
            BackendChoice::Gpu => "gpu",
        })
    }
}

/// Set once `Auto` found no usable hardware GPU: later `Auto` backends (a survey's tiles, say)
/// go to the CPU without probing the adapters again.
static NO_HARDWARE_GPU: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// The backend `choice` names for `model`, initialized from `seed`. Under `Auto` a GPU that
/// cannot be used is logged and the CPU backend is returned (and so on for the rest of the
/// process); under `Gpu` it is an error.
pub fn make_backend(model: Model, seed: u64, choice: BackendChoice) -> Result<Box<dyn NerfBackend>, NerfError> {
    use std::sync::atomic::Ordering;
    let gpu = |filter| GpuContext::new(filter).and_then(|ctx| GpuBackend::new(ctx, model.clone(), seed));
    match choice {
        BackendChoice::Cpu => Ok(Box::new(CpuBackend::new(model, seed))),
        BackendChoice::Gpu => Ok(Box::new(gpu(AdapterFilter::Any).map_err(BackendError::from)?)),
        BackendChoice::Auto if NO_HARDWARE_GPU.load(Ordering::Relaxed) => Ok(Box::new(CpuBackend::new(model, seed))),
        BackendChoice::Auto => match gpu(AdapterFilter::Hardware) {
            Ok(b) => Ok(Box::new(b)),
            Err(e) => {
                log::info!("backend auto: {e}; training on the CPU");
                NO_HARDWARE_GPU.store(true, Ordering::Relaxed);
                Ok(Box::new(CpuBackend::new(model, seed)))
            }
        },
    }
}
