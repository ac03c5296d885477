//! Node parameters from ROS 2 params YAML files and `-p` overrides, into a typed config.
//!
//! A params file holds `NODE: ros__parameters: {...}` sections; `/**` applies to every node,
//! then the node's plain name, then its fully qualified name (`/ns/name`) override it, files
//! in command-line order, then `-p name:=value` (parsed as a YAML scalar: `3`, `2.5`, `true`,
//! `[8, 8]`, `balance`). Unknown names and values of the wrong type are errors naming them.

use serde::de::DeserializeOwned;
use uw_common::params::Mapping;

use crate::RosArgs;

/// A parameter problem.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// A params file could not be read or parsed.
    #[error("params file {path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// The merged parameters do not fit the node's configuration.
    #[error("parameters of {node}: {message}")]
    Invalid {
        /// The node.
        node: String,
        /// What went wrong (names the parameter).
        message: String,
    },
}

/// Merges the parameters for node `name` in namespace `ns` from the files and overrides.
pub fn collect(args: &RosArgs, name: &str, ns: &str) -> Result<Mapping, ParamsError> {
    let mut merged = Mapping::new();
    let full = format!("{}/{name}", ns.trim_end_matches('/'));
    for path in &args.params_files {
        let file_error = |message| ParamsError::File { path: path.clone(), message };
        let text = std::fs::read_to_string(path).map_err(|e| file_error(e.to_string()))?;
        uw_common::params::merge_file(&text, &["/**", name, full.as_str()], &mut merged).map_err(file_error)?;
    }
    for (k, v) in &args.params {
        uw_common::params::set(&mut merged, k, v)
            .map_err(|message| ParamsError::Invalid { node: name.into(), message })?;
    }
    Ok(merged)
}

/// Deserializes merged parameters into the node's configuration type `T`.
pub fn typed<T: DeserializeOwned>(params: &Mapping, node: &str) -> Result<T, ParamsError> {
    uw_common::params::typed(params).map_err(|message| ParamsError::Invalid { node: node.into(), message })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    #[test]
    fn layering() {
        let dir = std::env::temp_dir().join(format!("uw_ros_params_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("p.yaml");
        std::fs::write(&f, "/**:\n  ros__parameters:\n    a: 1\n    b: 1\nnode:\n  ros__parameters:\n    b: 2\n    c: 2\n/rov/node:\n  ros__parameters:\n    c: 3\nother:\n  ros__parameters:\n    a: 9\n").unwrap();
        let args = RosArgs {
            params_files: vec![f.display().to_string()],
            params: vec![("d".into(), "[8, 8]".into()), ("g.h".into(), "0.5".into())],
            ..Default::default()
        };
        let m = collect(&args, "node", "/rov").unwrap();
        let get = |k: &str| m.get(k).cloned().unwrap();
        assert_eq!(get("a"), Value::from(1));
        assert_eq!(get("b"), Value::from(2));
        assert_eq!(get("c"), Value::from(3));
        assert_eq!(get("d"), serde_json::json!([8, 8]));
        assert_eq!(get("g").get("h").cloned(), Some(Value::from(0.5)));
        let missing = RosArgs { params_files: vec!["/nonexistent.yaml".into()], ..Default::default() };
        assert!(collect(&missing, "node", "/").unwrap_err().to_string().contains("/nonexistent.yaml"));
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Demo {
        rate: f64,
        inner: Inner,
    }
    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        name: String,
    }

    #[test]
    fn errors_name_the_parameter() {
        let args = |p: &[(&str, &str)]| RosArgs {
            params: p.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
            ..Default::default()
        };
        let bad = collect(&args(&[("rate", "fast"), ("inner.name", "x")]), "n", "/").unwrap();
        let e = typed::<Demo>(&bad, "n").unwrap_err().to_string();
        assert!(e.contains("rate") && e.contains("n"), "{e}");
        let bad = collect(&args(&[("rate", "1.0"), ("inner.nam", "x")]), "n", "/").unwrap();
        let e = typed::<Demo>(&bad, "n").unwrap_err().to_string();
        assert!(e.contains("inner") && e.contains("nam"), "{e}");
        let empty = collect(&args(&[("rate", "2"), ("inner.name", "")]), "n", "/").unwrap();
        assert_eq!(typed::<Demo>(&empty, "n").unwrap().inner.name, "");
    }

    /// Every shipped params file loads as each node reads it, and the defaults files say exactly
    /// the defaults of the types (so the file and the code cannot drift apart).
    #[test]
    fn every_shipped_params_file_loads_and_the_defaults_files_are_the_defaults() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch_scripts/params");
        let mut files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
        files.sort();
        assert_eq!(files.len(), 4, "{files:?}");
        for file in &files {
            let args = RosArgs { params_files: vec![file.display().to_string()], ..Default::default() };
            let defaults = file.file_name().and_then(|n| n.to_str()) != Some("overrides.yaml");
            let of = |node: &str| collect(&args, node, "/").unwrap();
            let enhance: uw_enhance::EnhanceConfig = typed(&of("enhance_node"), "enhance_node").unwrap();
            let keyframe: uw_keyframe::params::KeyframeParams = typed(&of("keyframe_node"), "keyframe_node").unwrap();
            let nerf: uw_session::params::NerfNodeParams = typed(&of("nerf_node"), "nerf_node").unwrap();
            if defaults {
                assert_eq!(enhance, uw_enhance::EnhanceConfig::default(), "{}", file.display());
                assert_eq!(keyframe, uw_keyframe::params::KeyframeParams::default(), "{}", file.display());
                assert_eq!(nerf, uw_session::params::NerfNodeParams::default(), "{}", file.display());
            }
        }
        let text = std::fs::read_to_string(dir.join("nerf.yaml")).unwrap();
        assert!(text.contains("render_rate_hz: 0.5"), "the defaults file is the one tested");
    }
}
