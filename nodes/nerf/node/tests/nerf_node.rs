//! nerf_node as a process: its documented parameters, and bad ones refused before it joins
//! DDS. (Training, renders, resumes and kills over DDS: the node suite in `nodes/ros/tests`.)

use std::time::Duration;

use uw_netns::Process;

#[test]
fn prints_its_parameters_and_refuses_bad_ones_naming_them() {
    if !uw_netns::run_inside("prints_its_parameters_and_refuses_bad_ones_naming_them") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let exe = env!("CARGO_BIN_EXE_nerf_node");
    let mut help = Process::start(exe, &["--help"], &[], 91, dir.path());
    assert!(help.wait(Duration::from_secs(20)).success(), "{}", help.log());
    for name in ["render_rate_hz", "checkpoint_path", "publish_restored", "train:"] {
        assert!(help.log().contains(name), "--help does not document {name}:\n{}", help.log());
    }
    for (param, named) in
        [("render_scale:=0", "render_scale"), ("train.seed:=-3", "train.seed"), ("resume:=maybe", "resume")]
    {
        let mut p = Process::start(exe, &[], &["-p", param], 91, dir.path());
        let status = p.wait(Duration::from_secs(20));
        let log = p.log();
        assert!(!status.success(), "nerf_node started with {param}:\n{log}");
        assert!(log.contains(named) && !log.contains("panicked"), "{param}: {log}");
    }
}
