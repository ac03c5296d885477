//! ROS 2 params files without ROS: `NODE: ros__parameters: {...}` sections merged into one
//! mapping, `name:=value` overrides, and typed parameters whose errors name the parameter.

use serde::de::DeserializeOwned;
use serde_json::{Map, Value};

/// The merged parameters of a node: names (groups nested) to values.
pub type Mapping = Map<String, Value>;

/// Merges the `ros__parameters` of each of `sections` (in order, later ones win) of the params
/// file `text` into `into`. Sections that are absent are skipped.
pub fn merge_file(text: &str, sections: &[&str], into: &mut Mapping) -> Result<(), String> {
    let doc = crate::yaml::parse(text).map_err(|e| e.to_string())?;
    let Value::Object(top) = doc else {
        return Err("expected NODE: ros__parameters: {...}".into());
    };
    for key in sections {
        match top.get(*key).map(|n| n.get("ros__parameters")) {
            Some(Some(Value::Object(section))) => {
                for (k, v) in section {
                    into.insert(k.clone(), v.clone());
                }
            }
            Some(Some(other)) if !other.is_null() => {
                return Err(format!("{key}: ros__parameters is not a mapping"));
            }
            _ => {}
        }
    }
    Ok(())
}

/// Sets parameter `name` (dotted for nested groups: `group.name`) to `value` parsed as a YAML
/// scalar or flow value, as `--ros-args -p name:=value` does; an empty value is the empty string.
pub fn set(into: &mut Mapping, name: &str, value: &str) -> Result<(), String> {
    let value: Value = if value.is_empty() {
        Value::String(String::new())
    } else {
        crate::yaml::parse(value).unwrap_or_else(|_| Value::String(value.to_string()))
    };
    set_value(into, name, value)
}

/// Sets parameter `name` (dotted for nested groups) to `value`, creating the groups on the way.
pub fn set_value(into: &mut Mapping, name: &str, value: Value) -> Result<(), String> {
    let mut parts: Vec<&str> = name.split('.').collect();
    let last = parts.pop().unwrap_or_default();
    let mut map = into;
    for p in parts {
        let entry = map.entry(p.to_string()).or_insert_with(|| Value::Object(Mapping::new()));
        if !entry.is_object() {
            *entry = Value::Object(Mapping::new());
        }
        let Value::Object(inner) = entry else {
            return Err(format!("parameter {name}: {p} is not a group"));
        };
        map = inner;
    }
    map.insert(last.to_string(), value);
    Ok(())
}

/// `name: problem` of a deserialization error (the name is dotted for nested parameters).
pub fn describe<E: std::fmt::Display>(e: &serde_path_to_error::Error<E>) -> String {
    let path = e.path().to_string();
    if path == "." || path.is_empty() { e.inner().to_string() } else { format!("{path}: {}", e.inner()) }
}

/// Deserializes `value` into `T`; the error names the parameter.
pub fn typed_value<T: DeserializeOwned>(value: Value) -> Result<T, String> {
    serde_path_to_error::deserialize(value).map_err(|e| describe(&e))
}

/// Deserializes merged parameters into a configuration type `T`; the error names the parameter.
pub fn typed<T: DeserializeOwned>(params: &Mapping) -> Result<T, String> {
    typed_value(Value::Object(params.clone()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_in_order_and_overrides() {
        let mut m = Mapping::new();
        let text = "/**:\n  ros__parameters:\n    a: 1\n    b: 1\nnode:\n  ros__parameters:\n    b: 2\nother:\n  ros__parameters:\n    a: 9\n";
        merge_file(text, &["/**", "node"], &mut m).unwrap();
        set(&mut m, "g.h", "0.5").unwrap();
        set(&mut m, "s", "").unwrap();
        assert_eq!(m.get("a"), Some(&Value::from(1)));
        assert_eq!(m.get("b"), Some(&Value::from(2)));
        assert_eq!(m.get("g").and_then(|g| g.get("h")), Some(&Value::from(0.5)));
        assert_eq!(m.get("s"), Some(&Value::from("")));
        assert!(merge_file("- 1\n- 2\n", &["node"], &mut m).is_err());
        assert!(merge_file("node:\n  ros__parameters: 3\n", &["node"], &mut m).unwrap_err().contains("node"));
        assert!(merge_file("node: [unclosed\n", &["node"], &mut m).is_err());
    }
}
