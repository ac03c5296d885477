//! `--ros-args` parsing (ros2-client does not do it): `-p name:=value`, `--param`,
//! `--params-file FILE`, `-r from:=to`, `--remap`, `-r __ns:=/ns`, `-r __node:=name`.
//! `--log-level LEVEL` is accepted; `--enclave` and unknown flags are errors.

/// The parsed command line of a node.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// Arguments before `--ros-args` (and after a closing `--`).
    pub rest: Vec<String>,
    /// `-p name:=value`, in order.
    pub params: Vec<(String, String)>,
    /// `--params-file` paths, in order.
    pub params_files: Vec<String>,
    /// Topic remappings `from:=to`.
    pub remaps: Vec<(String, String)>,
    /// `__ns` remapping.
    pub namespace: Option<String>,
    /// `__node` remapping.
    pub node_name: Option<String>,
    /// `--log-level`.
    pub log_level: Option<String>,
}

/// A malformed `--ros-args` section.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--ros-args: {0}")]
pub struct ArgsError(pub String);

fn split_assign(s: &str, flag: &str) -> Result<(String, String), ArgsError> {
    s.split_once(":=")
        .map(|(a, b)| (a.trim().to_string(), b.trim().to_string()))
        .filter(|(a, _)| !a.is_empty())
        .ok_or_else(|| ArgsError(format!("{flag} expects NAME:=VALUE, got {s:?}")))
}

impl RosArgs {
    /// Parses arguments (without the program name).
    pub fn parse<I: IntoIterator<Item = String>>(args: I) -> Result<Self, ArgsError> {
        let mut out = RosArgs::default();
        let mut it = args.into_iter();
        let mut in_ros = false;
        while let Some(a) = it.next() {
            if !in_ros {
                if a == "--ros-args" {
                    in_ros = true;
                } else {
                    out.rest.push(a);
                }
                continue;
            }
            let mut value = |flag: &str| it.next().ok_or_else(|| ArgsError(format!("{flag} needs a value")));
            match a.as_str() {
                "--" => in_ros = false,
                "--ros-args" => {}
                "-p" | "--param" => {
                    let v = value(&a)?;
                    out.params.push(split_assign(&v, &a)?);
                }
                "--params-file" => out.params_files.push(value(&a)?),
                "-r" | "--remap" => {
                    let v = value(&a)?;
                    let (from, to) = split_assign(&v, &a)?;
                    match from.as_str() {
                        "__ns" => out.namespace = Some(to),
                        "__node" | "__name" => out.node_name = Some(to),
                        _ => out.remaps.push((from, to)),
                    }
                }
                "--log-level" => out.log_level = Some(value(&a)?),
                other => return Err(ArgsError(format!("unsupported argument {other:?}"))),
            }
        }
        Ok(out)
    }

    /// Parses this process's arguments.
    pub fn from_env() -> Result<Self, ArgsError> {
        Self::parse(std::env::args().skip(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<RosArgs, ArgsError> {
        RosArgs::parse(s.split_whitespace().map(String::from))
    }

    #[test]
    fn full_example() {
        let a = parse("bag.mcap --ros-args -p mu:=3.0 --param clahe:=false -r __ns:=/rov1 -r __node:=enh -r camera/image_raw:=/cam/raw --params-file p.yaml --log-level debug -- tail").unwrap();
        assert_eq!(a.rest, ["bag.mcap", "tail"]);
        assert_eq!(a.params, [("mu".to_string(), "3.0".to_string()), ("clahe".into(), "false".into())]);
        assert_eq!(a.namespace.as_deref(), Some("/rov1"));
        assert_eq!(a.node_name.as_deref(), Some("enh"));
        assert_eq!(a.remaps, [("camera/image_raw".to_string(), "/cam/raw".to_string())]);
        assert_eq!(a.params_files, ["p.yaml"]);
        assert_eq!(a.log_level.as_deref(), Some("debug"));
    }

    #[test]
    fn errors() {
        assert!(parse("--ros-args -p mu").is_err());
        assert!(parse("--ros-args -p").is_err());
        assert!(parse("--ros-args --enclave x").is_err());
        assert!(parse("--ros-args -r :=x").is_err());
    }
}
