//! Memory figures of a process from Linux's `/proc/PID/status`.

/// The `/proc/{pid}/status` field `field` (a `kB` figure such as `VmRSS` or `VmHWM`) in MiB;
/// `pid` `None` is this process. `None` where the file or field is missing (not Linux, exited).
pub fn status_mib(pid: Option<u32>, field: &str) -> Option<f64> {
    let path = match pid {
        Some(p) => format!("/proc/{p}/status"),
        None => "/proc/self/status".to_string(),
    };
    let text = std::fs::read_to_string(path).ok()?;
    let line = text.lines().find(|l| l.strip_prefix(field).is_some_and(|rest| rest.starts_with(':')))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

#[cfg(test)]
mod tests {
    #[test]
    fn reads_this_process() {
        let rss = super::status_mib(None, "VmRSS").expect("Linux /proc");
        assert!(rss > 0.1 && rss < 1e6, "{rss}");
        assert!(super::status_mib(None, "NoSuchField").is_none());
    }
}
