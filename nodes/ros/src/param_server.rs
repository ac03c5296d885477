//! ROS 2 parameter services of a node over its typed parameters: `list_parameters`,
//! `get_parameters`, `get_parameter_types`, `describe_parameters`, `set_parameters` and
//! `set_parameters_atomically` (rcl_interfaces), answered from the node's own loop, so that
//! `ros2 param list/get/set/describe`, rqt and rclpy's parameter clients work.
//!
//! The parameters are the node's configuration type, flattened to dotted names (`grid.levels`).
//! A set is checked as a whole: the new value must have the declared type (an integer is taken
//! for a double), the name must be one that can change while the node runs, and the whole
//! configuration with it must pass the node's check. Otherwise it is refused with the reason and
//! nothing changes. Accepted changes are published on `/parameter_events` and handed to the node
//! ([`ParamServer::poll`]), which applies them.

use std::collections::BTreeMap;

use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces as srv;
use ros2_client::{Name, ParameterValue, ServiceMapping, ServiceTypeName};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::RosNode;

/// A closed numeric range a parameter is checked against (ROS ranges include both ends).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Range {
    /// Integers from..=to.
    Integer(i64, i64),
    /// Doubles from..=to.
    Double(f64, f64),
}

/// Which of a node's parameters change while it runs, and their ranges.
#[derive(Debug, Clone, Copy)]
pub struct ParamSpec {
    /// Names that can be set while the node runs; a name ending in `.` stands for its whole
    /// group, `*` for every parameter.
    /// Every other parameter is read-only (it is read at start).
    pub live: &'static [&'static str],
    /// Closed ranges to describe (where the node's check has one); the check decides all the same.
    pub ranges: &'static [(&'static str, Range)],
}

impl ParamSpec {
    fn is_live(&self, name: &str) -> bool {
        self.live.iter().any(|l| *l == "*" || if l.ends_with('.') { name.starts_with(l) } else { name == *l })
    }
}

type Server<Req, Resp> = ros2_client::Server<Req, Resp>;

/// A node's check of a whole configuration: the reason when it refuses one.
type Check<P> = Box<dyn Fn(&P) -> Result<(), String>>;

/// The six services.
struct Servers {
    list: Server<srv::ListParametersRequest, srv::ListParametersResponse>,
    get: Server<srv::GetParametersRequest, srv::GetParametersResponse>,
    types: Server<srv::GetParameterTypesRequest, srv::GetParameterTypesResponse>,
    describe: Server<srv::DescribeParametersRequest, srv::DescribeParametersResponse>,
    set: Server<srv::SetParametersRequest, srv::SetParametersResponse>,
    set_atomically: Server<srv::SetParametersRequest, srv::SetParametersAtomicallyResponse>,
}

/// A node's parameters, served over ROS 2.
pub struct ParamServer<P> {
    servers: Servers,
    events: ros2_client::Publisher<raw::ParameterEvent>,
    node_name: String,
    current: P,
    values: BTreeMap<String, ParameterValue>,
    /// Parameters outside `P` (the runtime ones), shown read-only.
    fixed: BTreeMap<String, ParameterValue>,
    descriptions: BTreeMap<String, String>,
    spec: ParamSpec,
    check: Check<P>,
    changed: bool,
}

impl<P: Serialize + DeserializeOwned + Clone> ParamServer<P> {
    /// Serves `params` of `node`. `doc` is the node's documented params file (the comment above
    /// each name becomes its description); `fixed` are further read-only parameters (the runtime
    /// ones); `check` accepts or refuses a whole new configuration with the reason.
    pub fn new(
        node: &mut RosNode,
        params: P,
        doc: &str,
        spec: ParamSpec,
        fixed: Vec<(String, ParameterValue)>,
        check: impl Fn(&P) -> Result<(), String> + 'static,
    ) -> anyhow::Result<Self> {
        let values = flatten_params(&params)?;
        let ns = node.namespace().trim_end_matches('/').to_string();
        let node_name = format!("{ns}/{}", node.name());
        let qos = crate::Qos::Reliable.profile();
        let server = |service: &str, ty: &str| -> anyhow::Result<(Name, ServiceTypeName)> {
            let name = Name::new(&node_name, service).map_err(|e| anyhow::anyhow!("service {service}: {e:?}"))?;
            Ok((name, ServiceTypeName::new("rcl_interfaces", ty)))
        };
        macro_rules! create {
            ($service:literal, $ty:literal) => {{
                let (name, ty) = server($service, $ty)?;
                node.node
                    .create_server(ServiceMapping::Enhanced, &name, &ty, qos.clone(), qos.clone())
                    .map_err(|e| anyhow::anyhow!("creating the {} service: {e:?}", $service))?
            }};
        }
        let servers = Servers {
            list: create!("list_parameters", "ListParameters"),
            get: create!("get_parameters", "GetParameters"),
            types: create!("get_parameter_types", "GetParameterTypes"),
            describe: create!("describe_parameters", "DescribeParameters"),
            set: create!("set_parameters", "SetParameters"),
            set_atomically: create!("set_parameters_atomically", "SetParametersAtomically"),
        };
        let events_topic = node
            .node
            .create_topic(
                &Name::new("/", "parameter_events").map_err(|e| anyhow::anyhow!("{e:?}"))?,
                ros2_client::MessageTypeName::new("rcl_interfaces", "ParameterEvent"),
                &crate::Qos::Reliable.profile(),
            )
            .map_err(|e| anyhow::anyhow!("topic /parameter_events: {e:?}"))?;
        let events = node
            .node
            .create_publisher(&events_topic, None)
            .map_err(|e| anyhow::anyhow!("publishing on /parameter_events: {e:?}"))?;
        Ok(ParamServer {
            servers,
            events,
            node_name,
            current: params,
            values,
            fixed: fixed.into_iter().collect(),
            descriptions: descriptions_from_doc(doc),
            spec,
            check: Box::new(check),
            changed: false,
        })
    }

    /// Answers every waiting request; returns the parameters when a set changed them (the node
    /// applies them), `None` otherwise.
    pub fn poll(&mut self) -> Option<P> {
        macro_rules! serve {
            ($server:ident, |$req:ident| $answer:expr) => {
                for _ in 0..100 {
                    let (id, $req) = match self.servers.$server.receive_request() {
                        Ok(Some(r)) => r,
                        Ok(None) => break,
                        Err(e) => {
                            log::warn!("{}: bad {} request: {e:?}", self.node_name, stringify!($server));
                            continue;
                        }
                    };
                    let response = $answer;
                    if let Err(e) = self.servers.$server.send_response(id, response) {
                        log::warn!("{}: {} response failed: {e:?}", self.node_name, stringify!($server));
                    }
                }
            };
        }
        serve!(list, |req| srv::ListParametersResponse { result: self.list(&req.prefixes, req.depth) });
        serve!(get, |req| srv::GetParametersResponse {
            values: req.names.iter().map(|n| self.value(n).into()).collect()
        });
        serve!(types, |req| srv::GetParameterTypesResponse {
            values: req.names.iter().map(|n| ParameterValue::to_parameter_type_raw(&self.value(n))).collect()
        });
        serve!(describe, |req| srv::DescribeParametersResponse {
            values: req.names.iter().map(|n| self.descriptor(n)).collect()
        });
        serve!(set, |req| srv::SetParametersResponse {
            results: req
                .parameter
                .into_iter()
                .map(|p| self.set(vec![(p.name, p.value.into())]))
                .map(|r| raw::SetParametersResult { successful: r.is_ok(), reason: r.err().unwrap_or_default() })
                .collect()
        });
        serve!(set_atomically, |req| {
            let r = self.set(req.parameter.into_iter().map(|p| (p.name, p.value.into())).collect());
            srv::SetParametersAtomicallyResponse {
                result: raw::SetParametersResult { successful: r.is_ok(), reason: r.err().unwrap_or_default() },
            }
        });
        std::mem::take(&mut self.changed).then(|| self.current.clone())
    }

    fn value(&self, name: &str) -> ParameterValue {
        self.values.get(name).or_else(|| self.fixed.get(name)).cloned().unwrap_or(ParameterValue::NotSet)
    }

    /// ROS's listing: with no prefixes, the names with fewer than `depth` dots (0: all); else
    /// those equal to a prefix or under it within `depth` more levels. `prefixes` of the result
    /// are the groups of the names listed.
    fn list(&self, prefixes: &[String], depth: u64) -> srv::ListParametersResult {
        let within = |rest: &str| depth == 0 || (rest.matches('.').count() as u64) < depth;
        let mut names = Vec::new();
        for name in self.values.keys().chain(self.fixed.keys()) {
            let listed = if prefixes.is_empty() {
                within(name)
            } else {
                prefixes.iter().any(|p| {
                    name == p || name.strip_prefix(p.as_str()).and_then(|r| r.strip_prefix('.')).is_some_and(within)
                })
            };
            if listed {
                names.push(name.clone());
            }
        }
        let mut groups: Vec<String> =
            names.iter().filter_map(|n| n.rsplit_once('.').map(|(g, _)| g.to_string())).collect();
        groups.sort();
        groups.dedup();
        srv::ListParametersResult { names, prefixes: groups }
    }

    fn descriptor(&self, name: &str) -> raw::ParameterDescriptor {
        let value = self.value(name);
        let known = !matches!(value, ParameterValue::NotSet);
        let live = known && self.values.contains_key(name) && self.spec.is_live(name);
        let range = self.spec.ranges.iter().find(|(n, _)| *n == name).map(|(_, r)| *r);
        let description = match (known, self.descriptions.get(name)) {
            (false, _) => "unknown parameter".to_string(),
            (true, Some(d)) => d.clone(),
            (true, None) => String::new(),
        };
        raw::ParameterDescriptor {
            name: name.to_string(),
            r#type: ParameterValue::to_parameter_type_raw(&value),
            description,
            additional_constraints: match live {
                true => "changes take effect while the node runs; a value the node's check refuses is refused with the reason".into(),
                false => "read at start: set it with --ros-args -p NAME:=VALUE or a params file".into(),
            },
            read_only: !live,
            dynamic_typing: false,
            floating_point_range: match range {
                Some(Range::Double(from_value, to_value)) => {
                    vec![raw::FloatingPointRange { from_value, to_value, step: 0.0 }]
                }
                _ => vec![],
            },
            integer_range: match range {
                Some(Range::Integer(from_value, to_value)) => {
                    vec![raw::IntegerRange { from_value, to_value, step: 1 }]
                }
                _ => vec![],
            },
        }
    }

    /// Sets `changes` all together or none; the error is the reason.
    fn set(&mut self, changes: Vec<(String, ParameterValue)>) -> Result<(), String> {
        let mut tree = match serde_json::to_value(&self.current).map_err(|e| e.to_string())? {
            Value::Object(m) => m,
            _ => return Err("the node's parameters are not a mapping".into()),
        };
        let mut accepted = Vec::new();
        for (name, value) in changes {
            let Some(declared) = self.values.get(&name) else {
                return Err(match self.fixed.contains_key(&name) {
                    true => format!("{name} is read-only: it is read at start"),
                    false => format!("{name}: no such parameter"),
                });
            };
            if !self.spec.is_live(&name) {
                return Err(format!(
                    "{name} is read-only: it is read at start (restart the node with -p {name}:=VALUE)"
                ));
            }
            let value = coerce(declared, value).map_err(|e| format!("{name}: {e}"))?;
            uw_common::params::set_value(&mut tree, &name, to_json(&value)?)?;
            accepted.push(raw::Parameter { name, value: value.into() });
        }
        let params: P = uw_common::params::typed(&tree)?;
        (self.check)(&params)?;
        self.values = flatten_params(&params).map_err(|e| e.to_string())?;
        self.current = params;
        self.changed = true;
        for p in &accepted {
            log::info!("{}: parameter {} set to {:?}", self.node_name, p.name, ParameterValue::from(p.value.clone()));
        }
        let event = raw::ParameterEvent {
            stamp: ros2_client::builtin_interfaces::Time::now(),
            node: self.node_name.clone(),
            new_parameters: vec![],
            changed_parameters: accepted,
            deleted_parameters: vec![],
        };
        if let Err(e) = self.events.publish(event) {
            log::warn!("{}: /parameter_events: {e:?}", self.node_name);
        }
        Ok(())
    }
}

/// `value` as the declared parameter's type (an integer is taken for a double), or why not.
fn coerce(declared: &ParameterValue, value: ParameterValue) -> Result<ParameterValue, String> {
    use ParameterValue as V;
    let type_name = |v: &ParameterValue| format!("{:?}", v.to_parameter_type()).to_lowercase();
    match (declared, value) {
        (V::Double(_), V::Integer(i)) => Ok(V::Double(i as f64)),
        (V::DoubleArray(_), V::IntegerArray(a)) => Ok(V::DoubleArray(a.into_iter().map(|i| i as f64).collect())),
        (V::Double(_), V::Double(d)) if !d.is_finite() => Err(format!("{d} is not a finite number")),
        (V::DoubleArray(_), V::DoubleArray(a)) if a.iter().any(|d| !d.is_finite()) => {
            Err("the array holds a value that is not a finite number".into())
        }
        (d, v) if d.to_parameter_type() == v.to_parameter_type() => Ok(v),
        (d, v) => Err(format!("expects a {}, got a {}", type_name(d), type_name(&v))),
    }
}

fn to_json(value: &ParameterValue) -> Result<Value, String> {
    use ParameterValue as V;
    Ok(match value {
        V::Boolean(b) => Value::from(*b),
        V::Integer(i) => Value::from(*i),
        V::Double(d) => Value::from(*d),
        V::String(s) => Value::from(s.clone()),
        V::BooleanArray(a) => Value::from(a.clone()),
        V::IntegerArray(a) => Value::from(a.clone()),
        V::DoubleArray(a) => Value::from(a.clone()),
        V::StringArray(a) => Value::from(a.clone()),
        V::ByteArray(a) => Value::from(a.clone()),
        V::NotSet => return Err("a parameter cannot be unset".into()),
    })
}

/// The parameters under dotted names, as ROS values.
fn flatten_params<P: Serialize>(params: &P) -> anyhow::Result<BTreeMap<String, ParameterValue>> {
    let mut out = BTreeMap::new();
    flatten("", &serde_json::to_value(params)?, &mut out);
    Ok(out)
}

fn flatten(prefix: &str, value: &Value, out: &mut BTreeMap<String, ParameterValue>) {
    use ParameterValue as V;
    let leaf = match value {
        Value::Object(m) => {
            for (k, v) in m {
                let name = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&name, v, out);
            }
            return;
        }
        // nothing to show for an unset optional value
        Value::Null => return,
        Value::Bool(b) => V::Boolean(*b),
        Value::Number(n) => match n.as_i64() {
            Some(i) if !n.is_f64() => V::Integer(i),
            _ => V::Double(shortest(n.as_f64().unwrap_or(f64::NAN))),
        },
        Value::String(s) => V::String(s.clone()),
        Value::Array(a) => {
            if a.iter().all(Value::is_boolean) && !a.is_empty() {
                V::BooleanArray(a.iter().filter_map(Value::as_bool).collect())
            } else if a.iter().all(Value::is_string) && !a.is_empty() {
                V::StringArray(a.iter().filter_map(|v| v.as_str().map(str::to_string)).collect())
            } else if a.iter().all(|v| v.is_i64() || v.is_u64()) && !a.is_empty() {
                V::IntegerArray(a.iter().filter_map(Value::as_i64).collect())
            } else {
                // numbers, or empty: a double array
                V::DoubleArray(a.iter().filter_map(Value::as_f64).collect())
            }
        }
    };
    out.insert(prefix.to_string(), leaf);
}

/// A double that is an f32's value (an f32 field, serialized) as the shortest decimal that
/// reads back as that f32 (0.42, not 0.41999998688697815); any other double as it is.
fn shortest(v: f64) -> f64 {
    let single = v as f32;
    if single as f64 == v { single.to_string().parse().unwrap_or(v) } else { v }
}

/// Dotted parameter name → the comment lines just above it in a documented params file
/// (`NODE: ros__parameters:` sections; nested groups by indentation).
fn descriptions_from_doc(doc: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut comment: Vec<String> = Vec::new();
    // (indent, key) of the groups open above the line
    let mut open: Vec<(usize, String)> = Vec::new();
    for line in doc.lines() {
        let trimmed = line.trim_start();
        let indent = line.len() - trimmed.len();
        if let Some(text) = trimmed.strip_prefix('#') {
            let text = text.trim();
            if !text.starts_with("---") {
                comment.push(text.to_string());
            }
            continue;
        }
        let Some((key, rest)) = trimmed.split_once(':') else {
            comment.clear();
            continue;
        };
        if key.is_empty() || key.contains(' ') {
            comment.clear();
            continue;
        }
        while open.last().is_some_and(|(i, _)| *i >= indent) {
            open.pop();
        }
        // the first two levels are `NODE:` and `ros__parameters:`
        if open.len() >= 2 {
            let mut name: Vec<&str> = open[2..].iter().map(|(_, k)| k.as_str()).collect();
            name.push(key);
            if !comment.is_empty() {
                out.insert(name.join("."), comment.join(" "));
            }
        }
        if rest.trim().is_empty() || rest.trim().starts_with('#') {
            open.push((indent, key.to_string()));
        }
        comment.clear();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_flatten_to_dotted_names_with_their_types() {
        let v = serde_json::json!({
            "rate": 2.5, "count": 3, "on": true, "name": "odom", "none": null,
            "group": {"inner": 1.0, "tiles": [8, 8], "mount": []}
        });
        let mut out = BTreeMap::new();
        flatten("", &v, &mut out);
        assert_eq!(out["rate"], ParameterValue::Double(2.5));
        assert_eq!(out["count"], ParameterValue::Integer(3));
        assert_eq!(out["on"], ParameterValue::Boolean(true));
        assert_eq!(out["name"], ParameterValue::String("odom".into()));
        assert_eq!(out["group.inner"], ParameterValue::Double(1.0));
        assert_eq!(out["group.tiles"], ParameterValue::IntegerArray(vec![8, 8]));
        assert_eq!(out["group.mount"], ParameterValue::DoubleArray(vec![]));
        assert!(!out.contains_key("none"));
        let mut f32_field = BTreeMap::new();
        flatten("agreement", &serde_json::to_value(0.42f32).unwrap(), &mut f32_field);
        assert_eq!(f32_field["agreement"], ParameterValue::Double(0.42));
        assert_eq!(shortest(0.1), 0.1);
        for (k, v) in &out {
            let back = to_json(v).unwrap();
            let mut again = BTreeMap::new();
            flatten(k, &back, &mut again);
            assert_eq!(again[k], *v, "{k}");
        }
    }

    #[test]
    fn values_are_coerced_to_the_declared_type_or_refused() {
        use ParameterValue as V;
        assert_eq!(coerce(&V::Double(1.0), V::Integer(2)), Ok(V::Double(2.0)));
        assert_eq!(coerce(&V::Integer(1), V::Integer(2)), Ok(V::Integer(2)));
        let e = coerce(&V::Integer(1), V::Double(2.5)).unwrap_err();
        assert!(e.contains("integer") && e.contains("double"), "{e}");
        assert!(coerce(&V::Double(1.0), V::Double(f64::NAN)).is_err());
        assert!(coerce(&V::String("a".into()), V::Boolean(true)).is_err());
        assert!(to_json(&V::NotSet).is_err());
    }

    #[test]
    fn descriptions_come_from_the_comments_above_each_name() {
        let doc = "# file header\nnode:\n  ros__parameters:\n    # --- section ---\n    # Renders per second,\n    # 0..=100.\n    rate: 0.5\n    grid:\n      # Levels.\n      levels: 16 # trailing\n      bare: 1\n    # Top again.\n    top: x\n";
        let d = descriptions_from_doc(doc);
        assert_eq!(d["rate"], "Renders per second, 0..=100.");
        assert_eq!(d["grid.levels"], "Levels.");
        assert_eq!(d["top"], "Top again.");
        assert!(!d.contains_key("grid.bare") && !d.contains_key("grid"), "{d:?}");
    }

    #[test]
    fn live_names_and_groups() {
        let spec = ParamSpec { live: &["rate", "selection."], ranges: &[] };
        assert!(spec.is_live("rate") && spec.is_live("selection.w1"));
        assert!(!spec.is_live("rates") && !spec.is_live("selection") && !spec.is_live("grid.levels"));
    }
}
