//! Message-definition texts in rosbag2's format and type-name helpers.

/// One dependency of a message type: its ROS name, its own `.msg` text and its own
/// dependencies (a tree built by [`crate::RosMessage::dependencies`]).
#[derive(Debug, Clone)]
pub struct Dependency {
    /// ROS name, e.g. `std_msgs/msg/Header`.
    pub ros_name: &'static str,
    /// Own `.msg` text.
    pub msg_text: &'static str,
    /// Dependencies of this dependency.
    pub dependencies: Vec<Dependency>,
}

/// `sensor_msgs/msg/Image` → `sensor_msgs::msg::dds_::Image_`.
pub fn dds_name(ros_name: &str) -> String {
    let mut parts: Vec<&str> = ros_name.split('/').collect();
    let last = parts.pop().unwrap_or_default();
    let mut out = parts.join("::");
    if !out.is_empty() {
        out.push_str("::");
    }
    out.push_str("dds_::");
    out.push_str(last);
    out.push('_');
    out
}

/// Normalizes a type name written by any tool to `pkg/msg/Type`: accepts `pkg/Type`,
/// `pkg/msg/Type` and the DDS form `pkg::msg::dds_::Type_`.
pub fn normalize_type_name(name: &str) -> String {
    let name = name.trim();
    if name.contains("::") {
        let parts: Vec<&str> = name.split("::").filter(|p| *p != "dds_").collect();
        if let [pkg, kind, ty] = parts.as_slice() {
            return format!("{pkg}/{kind}/{}", ty.strip_suffix('_').unwrap_or(ty));
        }
        return name.to_string();
    }
    let parts: Vec<&str> = name.split('/').collect();
    match parts.as_slice() {
        [pkg, ty] => format!("{pkg}/msg/{ty}"),
        _ => name.to_string(),
    }
}

/// `pkg/msg/Type` → `pkg/Type`, the form rosbag2 writes after `MSG: `.
fn short_name(ros_name: &str) -> String {
    let parts: Vec<&str> = ros_name.split('/').collect();
    match parts.as_slice() {
        [pkg, _, ty] => format!("{pkg}/{ty}"),
        _ => ros_name.to_string(),
    }
}

pub(crate) fn full_definition(own: &str, deps: &[Dependency]) -> String {
    let mut out = own.trim_end().to_string();
    out.push('\n');
    let mut seen: Vec<&'static str> = Vec::new();
    fn visit(deps: &[Dependency], seen: &mut Vec<&'static str>, out: &mut String) {
        for dep in deps {
            if seen.contains(&dep.ros_name) {
                continue;
            }
            seen.push(dep.ros_name);
            out.push_str(&"=".repeat(80));
            out.push('\n');
            out.push_str("MSG: ");
            out.push_str(&short_name(dep.ros_name));
            out.push('\n');
            out.push_str(dep.msg_text.trim_end());
            out.push('\n');
            visit(&dep.dependencies, seen, out);
        }
    }
    visit(deps, &mut seen, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert_eq!(dds_name("sensor_msgs/msg/Image"), "sensor_msgs::msg::dds_::Image_");
        assert_eq!(normalize_type_name("sensor_msgs/Image"), "sensor_msgs/msg/Image");
        assert_eq!(normalize_type_name("sensor_msgs/msg/Image"), "sensor_msgs/msg/Image");
        assert_eq!(normalize_type_name("sensor_msgs::msg::dds_::Image_"), "sensor_msgs/msg/Image");
    }
}
