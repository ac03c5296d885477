//! Test support: run a test inside a private network namespace with only loopback (multicast
//! on), so that no DDS traffic can leave the machine. The test re-executes its own binary under
//! `unshare -nm` (root) or `unshare -rnm` (user namespace) and fails loudly if that is not
//! possible; it never runs DDS outside. The namespace has its own mounts too, so a test can
//! mount a small tmpfs (a disk that fills up) without touching the machine's.

use std::process::Command;

const INSIDE: &str = "UW_NETNS_INSIDE";

/// The path of the node binary `name` built beside the running test or benchmark
/// (`target/<profile>/<name>`). `cargo test --workspace` builds every node package's binaries,
/// since each package has integration tests of its own.
///
/// # Panics
/// When the binary is not there, saying how to build it.
pub fn node_exe(name: &str) -> String {
    let exe = std::env::current_exe().expect("own executable path");
    let dir = exe.parent().and_then(|deps| deps.parent()).expect("the test runs from target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is not built: run `cargo build --workspace --bins` (with the test's profile) first",
        path.display()
    );
    path.display().to_string()
}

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
    let out = unshared_self()
        .args([test_name, "--exact", "--nocapture", "--test-threads=1"])
        .output()
        .expect("unshare (util-linux) is needed to isolate DDS tests in a network namespace");
    let text = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "test {test_name} inside the network namespace failed ({}):\n{text}", out.status);
    assert!(text.contains("1 passed"), "test {test_name} did not run inside the namespace:\n{text}");
    false
}

/// This executable under `unshare` in new network and mount namespaces with loopback up
/// (multicast on).
fn unshared_self() -> Command {
    let exe = std::env::current_exe().expect("own executable path");
    let flags = if is_root() { "-nm" } else { "-rnm" };
    let script = r#"ip link set lo up && ip link set lo multicast on && (ip route add 224.0.0.0/4 dev lo 2>/dev/null || true) && exec "$@""#;
    let mut c = Command::new("unshare");
    c.args([flags, "--", "sh", "-c", script, "sh"]).arg(exe).env(INSIDE, "1");
    c
}

/// For benchmarks and other programs that start DDS participants: outside the namespace, runs
/// this program again inside one with the same arguments (output passed through) and returns
/// its exit code; inside, returns `None` and the caller goes on.
pub fn reexec_inside() -> Option<i32> {
    if inside() {
        return None;
    }
    let status = unshared_self()
        .args(std::env::args_os().skip(1))
        .status()
        .expect("unshare (util-linux) is needed to isolate DDS in a network namespace");
    Some(status.code().unwrap_or(1))
}

/// Mounts a tmpfs of `size_kib` at `dir` (created if missing): a small disk for tests of what
/// happens when it is full. Only inside the namespace (its mounts are private to it).
pub fn mount_small_disk(dir: &std::path::Path, size_kib: u64) -> std::io::Result<()> {
    if !inside() {
        return Err(std::io::Error::other("mount_small_disk outside the test namespace"));
    }
    std::fs::create_dir_all(dir)?;
    let out =
        Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={size_kib}k"), "tmpfs"]).arg(dir).output()?;
    if out.status.success() {
        Ok(())
    } else {
        Err(std::io::Error::other(format!(
            "mount tmpfs on {}: {}",
            dir.display(),
            String::from_utf8_lossy(&out.stderr)
        )))
    }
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
    command(exe, &[], ros_args, ros_domain)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {exe}: {e}"))
}

fn command(exe: &str, args: &[&str], ros_args: &[&str], ros_domain: u16) -> Command {
    assert!(inside(), "nodes are only started inside the private network namespace");
    let mut c = Command::new(exe);
    c.args(args)
        .arg("--ros-args")
        .args(ros_args)
        .env("ROS_DOMAIN_ID", ros_domain.to_string())
        .env("RUST_LOG", "info,rustdds=warn,ros2_client=warn")
        .env_remove("RUST_BACKTRACE");
    c
}

/// A program started for a test, its stdout and stderr collected by a thread (so that a
/// chatty program never blocks on a full pipe).
pub struct Process {
    /// The child.
    pub child: std::process::Child,
    log: std::sync::Arc<std::sync::Mutex<String>>,
    name: String,
}

impl Process {
    /// Starts `exe ARGS --ros-args ROS_ARGS` on `ros_domain` in `dir`.
    pub fn start(exe: &str, args: &[&str], ros_args: &[&str], ros_domain: u16, dir: &std::path::Path) -> Self {
        let mut child = command(exe, args, ros_args, ros_domain)
            .current_dir(dir)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {exe}: {e}"));
        let log = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
        let streams: Vec<Box<dyn std::io::Read + Send>> = vec![
            Box::new(child.stdout.take().expect("piped stdout")),
            Box::new(child.stderr.take().expect("piped stderr")),
        ];
        for stream in streams {
            let log = log.clone();
            std::thread::spawn(move || {
                use std::io::BufRead;
                for line in std::io::BufReader::new(stream).lines().map_while(Result::ok) {
                    if let Ok(mut l) = log.lock() {
                        l.push_str(&line);
                        l.push('\n');
                    }
                }
            });
        }
        let name = std::path::Path::new(exe).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        Process { child, log, name }
    }

    /// Everything it printed so far.
    pub fn log(&self) -> String {
        self.log.lock().map(|l| l.clone()).unwrap_or_default()
    }

    /// Panics (with its log) when it has exited.
    pub fn assert_running(&mut self) {
        if let Some(status) = self.child.try_wait().expect("try_wait") {
            panic!("{} exited ({status}):\n{}", self.name, self.log());
        }
    }

    /// Sends `signal` (e.g. "TERM", "KILL") and waits up to `timeout` for the exit.
    pub fn stop(&mut self, signal: &str, timeout: std::time::Duration) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args([&format!("-{signal}"), &pid]).status();
        self.wait(timeout)
    }

    /// Waits up to `timeout` for the exit; panics with the log beyond.
    pub fn wait(&mut self, timeout: std::time::Duration) -> std::process::ExitStatus {
        let t = std::time::Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                std::thread::sleep(std::time::Duration::from_millis(100)); // let the readers finish
                return s;
            }
            assert!(t.elapsed() < timeout, "{} did not exit within {timeout:?}:\n{}", self.name, self.log());
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }
}

impl Drop for Process {
    /// Kills the program and everything it started (a launcher's nodes would otherwise
    /// outlive a failed test and slow down the tests after it).
    fn drop(&mut self) {
        let below = descendants(self.child.id());
        let _ = self.child.kill();
        let _ = self.child.wait();
        for pid in below {
            let _ = Command::new("kill").args(["-KILL", &pid.to_string()]).status();
        }
    }
}

/// The processes below `pid` (children, their children, ...), from `/proc`.
fn descendants(pid: u32) -> Vec<u32> {
    let Ok(dir) = std::fs::read_dir("/proc") else { return Vec::new() };
    // (pid, parent pid) of every process: the field after the parenthesised command name
    let parents: Vec<(u32, u32)> = dir
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter_map(|p| {
            let stat = std::fs::read_to_string(format!("/proc/{p}/stat")).ok()?;
            let ppid = stat.get(stat.rfind(')')? + 1..)?.split_whitespace().nth(1)?.parse().ok()?;
            Some((p, ppid))
        })
        .collect();
    let mut out = Vec::new();
    let mut frontier = vec![pid];
    while let Some(p) = frontier.pop() {
        for &(c, _) in parents.iter().filter(|(_, pp)| *pp == p) {
            if !out.contains(&c) {
                out.push(c);
                frontier.push(c);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dropping_a_process_kills_what_it_started() {
        if !run_inside("tests::dropping_a_process_kills_what_it_started") {
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let p = Process::start("sh", &["-c", "sleep 60 & echo $!; wait"], &[], 0, dir.path());
        let t = std::time::Instant::now();
        while p.log().trim().is_empty() {
            assert!(t.elapsed().as_secs() < 10, "sh printed nothing");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let sleeper: u32 = p.log().lines().next().and_then(|l| l.trim().parse().ok()).expect("a pid");
        assert!(descendants(p.child.id()).contains(&sleeper));
        drop(p);
        // killed, then reaped by whoever adopted it
        let t = std::time::Instant::now();
        while std::fs::read_to_string(format!("/proc/{sleeper}/stat")).is_ok_and(|s| !s.contains(") Z")) {
            assert!(t.elapsed().as_secs() < 10, "the child's child survived");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
}
