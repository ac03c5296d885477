//! One stage's parameters from a YAML file: a ROS 2 params file of the stage's node
//! (`NODE: ros__parameters: {...}` or `/**: ros__parameters: {...}`), a file with a section for
//! the stage (the `uwrecon --config` layout), or the parameters at top level.

use std::path::Path;

use anyhow::Context;
use serde::de::DeserializeOwned;

/// Reads the parameters of `node` / `section` from `path`. Unknown names are errors that name
/// them (the configs deny unknown fields).
pub fn load_section<T: DeserializeOwned>(path: &Path, node: &str, section: &str) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let doc: serde_yaml::Value =
        serde_yaml::from_str(&text).with_context(|| format!("{} is not YAML", path.display()))?;
    let picked = [node, "/**"]
        .iter()
        .find_map(|k| doc.get(k).and_then(|n| n.get("ros__parameters")))
        .or_else(|| doc.get(section))
        .cloned()
        .unwrap_or(doc);
    serde_yaml::from_value(picked).with_context(|| format!("{}: {section} parameters", path.display()))
}
