//! Helpers shared by the end-to-end tests: the Python test oracles, and decoding any of our
//! message types to JSON for field-by-field comparison.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use uw_msgs::*;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo test"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// The Python interpreter of the test venv: `$UW_PYTHON`, else `.venv/bin/python` in the
/// workspace. Panics with the set-up command when neither exists: these tests never skip.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("UW_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = workspace_root().join(".venv/bin/python");
    assert!(
        venv.exists(),
        "the Python test oracles are missing: run ./scripts/test.sh once (it creates .venv with mcap, mcap-ros2-support, rosbags), or set UW_PYTHON"
    );
    venv
}

/// Runs `tests/python/SCRIPT args…` with the venv's Python; panics with its output on failure.
pub fn run_python(script: &str, args: &[&std::ffi::OsStr]) -> Output {
    let dir = workspace_root().join("tests/python");
    let out = Command::new(python()).arg(dir.join(script)).args(args).current_dir(&dir).output().expect("start python");
    assert!(
        out.status.success(),
        "{script} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Decodes a bag message of any type uw_msgs knows into JSON (field names as in the .msg).
pub fn message_to_json(m: &uw_bag::BagMessage<'_>) -> Result<serde_json::Value, String> {
    struct ToJson<'a, 'b>(&'a uw_bag::BagMessage<'b>);
    impl MessageTypeVisitor for ToJson<'_, '_> {
        type Output = Result<serde_json::Value, String>;
        fn visit<M: RosMessage + Clone + std::fmt::Debug + Send + Sync + 'static>(self) -> Self::Output {
            let v: M = self.0.decode().map_err(|e| e.to_string())?;
            serde_json::to_value(&v).map_err(|e| e.to_string())
        }
    }
    let t = m.channel.type_name.as_str();
    visit_known_type(t, ToJson(m)).unwrap_or_else(|| Err(format!("no struct for {t}")))
}

/// First difference between two JSON values (numbers: relative 1e-6), or `None`.
pub fn json_diff(a: &serde_json::Value, b: &serde_json::Value, path: &str) -> Option<String> {
    use serde_json::Value as V;
    match (a, b) {
        (V::Number(x), V::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap_or(f64::NAN), y.as_f64().unwrap_or(f64::NAN));
            let close = x == y || (x - y).abs() <= 1e-6 * x.abs().max(y.abs()) + 1e-9;
            (!close).then(|| format!("{path}: {x} != {y}"))
        }
        (V::Object(x), V::Object(y)) => {
            let (kx, ky): (Vec<_>, Vec<_>) = (x.keys().collect(), y.keys().collect());
            if kx != ky {
                return Some(format!("{path}: fields {kx:?} != {ky:?}"));
            }
            x.iter().find_map(|(k, v)| json_diff(v, &y[k], &format!("{path}.{k}")))
        }
        (V::Array(x), V::Array(y)) => {
            if x.len() != y.len() {
                return Some(format!("{path}: length {} != {}", x.len(), y.len()));
            }
            x.iter().zip(y).enumerate().find_map(|(i, (p, q))| json_diff(p, q, &format!("{path}[{i}]")))
        }
        _ => (a != b).then(|| format!("{path}: {a} != {b}")),
    }
}
