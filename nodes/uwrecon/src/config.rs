//! One stage's parameters from a YAML file: a ROS 2 params file of the stage's node
//! (`NODE: ros__parameters: {...}` or `/**: ros__parameters: {...}`), a file with a section for
//! the stage (the `uwrecon --config` layout), or the parameters at top level.

use std::path::Path;

use anyhow::Context;
use serde::de::DeserializeOwned;

/// The YAML document of `path`.
pub(crate) fn read_yaml(path: &Path) -> anyhow::Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    uw_common::yaml::parse(&text).with_context(|| format!("{} is not YAML", path.display()))
}

/// The `ros__parameters` of the first of `nodes` present in `doc`, else its `section`.
pub(crate) fn stage_section<'a>(
    doc: &'a serde_json::Value,
    nodes: &[&str],
    section: &str,
) -> Option<&'a serde_json::Value> {
    nodes.iter().find_map(|k| doc.get(k).and_then(|n| n.get("ros__parameters"))).or_else(|| doc.get(section))
}

/// Parses a stage's parameters; unknown names are errors that name them (the configs deny
/// unknown fields).
pub(crate) fn parse_stage<T: DeserializeOwned>(v: serde_json::Value, path: &Path, section: &str) -> anyhow::Result<T> {
    serde_path_to_error::deserialize(v).map_err(|e| {
        let at = e.path().to_string();
        let name = if at == "." { String::new() } else { format!(" {at}") };
        anyhow::anyhow!("{}: {section} parameter{name}: {}", path.display(), e.inner())
    })
}

/// Reads the parameters of `node` / `section` from `path`.
pub fn load_section<T: DeserializeOwned>(path: &Path, node: &str, section: &str) -> anyhow::Result<T> {
    let doc = read_yaml(path)?;
    let picked = stage_section(&doc, &[node, "/**"], section).cloned().unwrap_or(doc);
    parse_stage(picked, path, section)
}
