//! YAML documents (params files, `--config` files) read into `serde_json` values, with
//! yaml-rust2's parser. Plain scalars resolve as YAML's core schema does (null, booleans,
//! integers, floats, else strings); quoted scalars are strings. Aliases are refused (a params
//! file needs none, and expanding them is how a small file becomes a huge value), and so are
//! nesting deeper than [`MAX_DEPTH`], several documents, duplicate keys and non-finite numbers.

use serde_json::{Map, Number, Value};
use yaml_rust2::parser::{Event, MarkedEventReceiver, Parser};
use yaml_rust2::scanner::{Marker, TScalarStyle};

/// Deepest nesting of sequences and mappings accepted.
pub const MAX_DEPTH: usize = 64;

/// Why a YAML text was refused; the message names the line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct YamlError(String);

/// Parses one YAML document (an empty text is `null`).
pub fn parse(text: &str) -> Result<Value, YamlError> {
    let mut builder = Builder::default();
    Parser::new_from_str(text).load(&mut builder, true).map_err(|e| YamlError(e.to_string()))?;
    if let Some(e) = builder.error {
        return Err(e);
    }
    Ok(builder.root.unwrap_or(Value::Null))
}

enum Open {
    Sequence(Vec<Value>),
    /// The mapping so far and the key waiting for its value.
    Mapping(Map<String, Value>, Option<String>),
}

#[derive(Default)]
struct Builder {
    open: Vec<Open>,
    root: Option<Value>,
    documents: usize,
    error: Option<YamlError>,
}

impl Builder {
    fn fail(&mut self, mark: Marker, why: impl std::fmt::Display) {
        if self.error.is_none() {
            self.error = Some(YamlError(format!("line {}: {why}", mark.line())));
        }
    }

    fn add(&mut self, value: Value, mark: Marker) {
        match self.open.last_mut() {
            None => self.root = Some(value),
            Some(Open::Sequence(items)) => items.push(value),
            Some(Open::Mapping(map, pending)) => match pending.take() {
                Some(key) => {
                    if map.contains_key(&key) {
                        return self.fail(mark, format!("duplicate key {key:?}"));
                    }
                    map.insert(key, value);
                }
                None => match value {
                    Value::String(s) => *pending = Some(s),
                    Value::Number(_) | Value::Bool(_) | Value::Null => *pending = Some(value.to_string()),
                    Value::Array(_) | Value::Object(_) => self.fail(mark, "a mapping key must be a scalar"),
                },
            },
        }
    }

    fn scalar(&mut self, text: String, style: TScalarStyle, mark: Marker) -> Option<Value> {
        if style != TScalarStyle::Plain {
            return Some(Value::String(text));
        }
        Some(match yaml_rust2::Yaml::from_str(&text) {
            yaml_rust2::Yaml::Null => Value::Null,
            yaml_rust2::Yaml::Boolean(b) => Value::Bool(b),
            yaml_rust2::Yaml::Integer(i) => Value::Number(i.into()),
            real @ yaml_rust2::Yaml::Real(_) => match real.as_f64().and_then(Number::from_f64) {
                Some(n) => Value::Number(n),
                None => {
                    self.fail(mark, format!("{text} is not a finite number"));
                    return None;
                }
            },
            _ => Value::String(text),
        })
    }
}

impl MarkedEventReceiver for Builder {
    fn on_event(&mut self, event: Event, mark: Marker) {
        if self.error.is_some() {
            return;
        }
        match event {
            Event::DocumentStart => {
                self.documents += 1;
                if self.documents > 1 {
                    self.fail(mark, "more than one YAML document");
                }
            }
            Event::Alias(_) => self.fail(mark, "aliases (*name) are not accepted"),
            Event::Scalar(text, style, _, _) => {
                if let Some(value) = self.scalar(text, style, mark) {
                    self.add(value, mark);
                }
            }
            Event::SequenceStart(..) | Event::MappingStart(..) if self.open.len() >= MAX_DEPTH => {
                self.fail(mark, format!("nested deeper than {MAX_DEPTH} levels"));
            }
            Event::SequenceStart(..) => self.open.push(Open::Sequence(Vec::new())),
            Event::MappingStart(..) => self.open.push(Open::Mapping(Map::new(), None)),
            Event::SequenceEnd | Event::MappingEnd => match self.open.pop() {
                Some(Open::Sequence(items)) => self.add(Value::Array(items), mark),
                Some(Open::Mapping(map, _)) => self.add(Value::Object(map), mark),
                None => self.fail(mark, "unbalanced collection"),
            },
            Event::Nothing | Event::StreamStart | Event::StreamEnd | Event::DocumentEnd => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolves_scalars_like_the_core_schema_and_keeps_order() {
        let v = parse("b: 1\na: [0.5, -2, true, ~, x, '3', \"4\"]\nc: {d: 1e3}\n").unwrap();
        assert_eq!(v.as_object().unwrap().keys().collect::<Vec<_>>(), ["b", "a", "c"]);
        assert_eq!(v["b"], Value::from(1));
        assert_eq!(v["a"], serde_json::json!([0.5, -2, true, null, "x", "3", "4"]));
        assert_eq!(v["c"]["d"], Value::from(1000.0));
        assert_eq!(parse("").unwrap(), Value::Null);
        assert_eq!(parse("1: one\ntrue: yes\n").unwrap(), serde_json::json!({"1": "one", "true": "yes"}));
    }

    #[test]
    fn refuses_what_a_params_file_never_needs_with_the_line() {
        for (text, words) in [
            ("a: &x [1, 2]\nb: *x\n", "aliases"),
            ("a: 1\na: 2\n", "duplicate key"),
            ("a: .inf\n", "finite"),
            ("a: 1\n---\nb: 2\n", "more than one"),
            ("? [1, 2]\n: 3\n", "scalar"),
            ("a: [unclosed\n", ""),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(words), "{text:?}: {e}");
        }
        let deep = "[".repeat(200) + &"]".repeat(200);
        assert!(parse(&deep).is_err());
        let block: String = (0..100).map(|i| format!("{}k{i}:\n", "  ".repeat(i))).collect();
        assert!(parse(&block).unwrap_err().to_string().contains("deeper"), "block nesting");
        assert!(parse("a: &x 1\n").is_ok(), "an anchor alone is harmless");
    }
}
