//! Test support: run a test inside a private network namespace with only loopback (multicast
//! on), so that no DDS traffic can leave the machine. The test re-executes its own binary under
//! `unshare -n` (root) or `unshare -rn` (user namespace) and fails loudly if that is not
//! possible; it never runs DDS outside.

use std::process::Command;

const INSIDE: &str = "UW_NETNS_INSIDE";

/// True when this process already runs inside the private namespace.
pub fn inside() -> bool {
    std::env::var_os(INSIDE).is_some()
}

/// Re-runs the test `test_name` of the current test binary inside a private namespace and
/// panics with its output if it fails. Call it first in the test; when it returns `false`,
/// the caller is outside and must return (the work was done inside).
pub fn run_inside(test_name: &str) -> bool {
    if inside() {
        return true;
    }
    let exe = std::env::current_exe().expect("test binary path");
    let flags = if is_root() { "-n" } else { "-rn" };
    let script = r#"ip link set lo up && ip link set lo multicast on && (ip route add 224.0.0.0/4 dev lo 2>/dev/null || true) && exec "$@""#;
    let out = Command::new("unshare")
        .args([flags, "--", "sh", "-c", script, "sh"])
        .arg(&exe)
        .args([test_name, "--exact", "--nocapture", "--test-threads=1"])
        .env(INSIDE, "1")
        .output()
        .expect("unshare (util-linux) is needed to isolate DDS tests in a network namespace");
    let text = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "test {test_name} inside the network namespace failed ({}):\n{text}", out.status);
    assert!(text.contains("1 passed"), "test {test_name} did not run inside the namespace:\n{text}");
    false
}

fn is_root() -> bool {
    // /proc/self/status "Uid:" line, first field: real uid
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("Uid:")).and_then(|l| l.split_whitespace().nth(1).map(|u| u == "0"))
        })
        .unwrap_or(false)
}

/// Starts a node binary for a test on `ros_domain`, with its logs captured (DDS libraries at
/// warn level, the node at info).
pub fn spawn_node(exe: &str, ros_args: &[&str], ros_domain: u16) -> std::process::Child {
    assert!(inside(), "nodes are only started inside the private network namespace");
    Command::new(exe)
        .arg("--ros-args")
        .args(ros_args)
        .env("ROS_DOMAIN_ID", ros_domain.to_string())
        .env("RUST_LOG", "info,rustdds=warn,ros2_client=warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {exe}: {e}"))
}
