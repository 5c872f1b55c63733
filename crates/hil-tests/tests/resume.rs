//! A capture killed with SIGKILL at a record resumes (`--resume`) to the
//! same set of points, each whole, as an uninterrupted capture. The child
//! is this test binary run again in child mode (`MLPS_HIL_CHILD`), which
//! runs the capture exactly as `rig capture-calibration` does.

use fixtures::faults::Faults;
use hil_tests::*;
use lab::config::RigConfig;
use localize::capture::CaptureKind;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

const POINTS: u32 = 12;

/// Child mode: capture into MLPS_HIL_OUT with MLPS_HIL_CONFIG.
#[test]
fn child_capture() {
    let (Ok(config), Ok(out)) = (
        std::env::var("MLPS_HIL_CONFIG"),
        std::env::var("MLPS_HIL_OUT"),
    ) else {
        return;
    };
    let config = RigConfig::read(&PathBuf::from(config)).unwrap();
    let mut req = request(CaptureKind::Calibration, PathBuf::from(out), Some(POINTS));
    req.resume = true;
    capture(&config, &req).unwrap();
}

#[test]
fn a_capture_killed_at_a_record_resumes_to_the_same_points() {
    let dir = tempfile::tempdir().unwrap();
    // Real-time radio and telescope (speed 1 would take minutes; 20 leaves
    // the child mid-capture long enough to be killed).
    let mut options = fixtures::serve::ServeOptions::new(office().seed());
    options.speed = 20.0;
    options.faults = Faults::none();
    let lab = rig::serve::start(&office(), dir.path(), options).unwrap();
    let out = dir.path().join("calibration.jsonl");
    for kill_after in [2usize, 5] {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "child_capture",
                "--nocapture",
                "--test-threads=1",
            ])
            .env("MLPS_HIL_CONFIG", &lab.config_path)
            .env("MLPS_HIL_OUT", &out)
            .spawn()
            .unwrap();
        let start = Instant::now();
        loop {
            let lines = std::fs::read_to_string(&out)
                .map(|t| t.lines().count())
                .unwrap_or(0);
            if lines > kill_after || start.elapsed() > Duration::from_secs(60) {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        // SIGKILL: no destructor, no flush, as a power cut.
        child.kill().unwrap();
        child.wait().unwrap();
    }
    // Resume to the end in this process.
    let mut req = request(CaptureKind::Calibration, out.clone(), Some(POINTS));
    req.resume = true;
    let s = capture(&lab.config, &req).unwrap();
    assert!(s.resumed_from >= 2 && s.resumed_from < POINTS, "{s:?}");
    let c = read(&out);
    assert_eq!(ks(&c), (0..POINTS).collect::<Vec<_>>());
    assert_whole(&c, &lab.config);
    lab.server.stop().unwrap();
}
