//! bag_play and bag_record as processes: bad command lines and missing bags get a clear error
//! before either joins DDS. (Replay and recording over DDS: the node suite in
//! `nodes/ros/tests`.)

use std::time::Duration;

use uw_netns::Process;

#[test]
fn bad_command_lines_and_missing_bags_are_refused_with_a_reason() {
    if !uw_netns::run_inside("bad_command_lines_and_missing_bags_are_refused_with_a_reason") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.mcap");
    let missing = missing.to_str().unwrap();
    let cases: [(&str, Vec<&str>, &str); 4] = [
        (env!("CARGO_BIN_EXE_bag_play"), vec![missing], "missing.mcap"),
        (env!("CARGO_BIN_EXE_bag_play"), vec![missing, "--rate", "0"], "--rate"),
        (env!("CARGO_BIN_EXE_bag_record"), vec![], "-o"),
        (env!("CARGO_BIN_EXE_bag_record"), vec!["-o", missing, "--chunk-size", "lots", "/odom"], "chunk-size"),
    ];
    for (exe, args, named) in cases {
        let mut p = Process::start(exe, &args, &[], 92, dir.path());
        let status = p.wait(Duration::from_secs(20));
        let log = p.log();
        assert!(!status.success(), "{exe} {args:?} succeeded:\n{log}");
        assert!(log.contains(named) && !log.contains("panicked"), "{exe} {args:?}: {log}");
    }
}
