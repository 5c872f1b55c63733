//! `rig track` end to end on the virtual lab's pseudo-terminals at speed 1,
//! the TX walking the office: the command (run as `rig track` runs it, in a
//! child process: this test binary in child mode, `MLPS_HIL_TRACK`) serves
//! its poses over OpenIGTLink to two clients, one of which never reads,
//! and stops cleanly on SIGTERM with every JSON line and capture record
//! whole.

use fixtures::motion::{MotionConfig, default_epoch_s};
use fixtures::serve::ServeOptions;
use hil_tests::*;
use std::io::Read;
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

/// Child mode: `rig track` with the files the parent names.
#[test]
fn child_track() {
    let Ok(dir) = std::env::var("MLPS_HIL_TRACK") else {
        return;
    };
    let dir = PathBuf::from(dir);
    let port: u16 = std::env::var("MLPS_HIL_TRACK_PORT")
        .unwrap()
        .parse()
        .unwrap();
    let args = rig::track::TrackCommandRequest {
        config: dir.join("rig.toml"),
        calibration: dir.join(rig::oracle::TRUE_CALIBRATION),
        out: Some(dir.join("track.jsonl")),
        force: false,
        igtl_port: Some(port),
        capture: Some(dir.join("track.capture.jsonl")),
        epochs: None,
        duration_s: Some(60.0),
    };
    rig::track::command(&args).unwrap();
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// One OpenIGTLink message: its type and body.
fn read_message(s: &mut TcpStream) -> (String, Vec<u8>) {
    let mut head = [0u8; 58];
    s.read_exact(&mut head).unwrap();
    let kind = String::from_utf8_lossy(&head[2..14])
        .trim_end_matches('\0')
        .to_owned();
    let size = u64::from_be_bytes(head[42..50].try_into().unwrap()) as usize;
    let mut body = vec![0u8; size];
    s.read_exact(&mut body).unwrap();
    (kind, body)
}

#[test]
fn a_track_on_the_ptys_serves_openigtlink_and_stops_cleanly_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let mut scenario = office();
    scenario.file.motion = Some(MotionConfig {
        speed_m_s: Some(0.5),
        turn_rate_deg_s: Some(45.0),
        poses: None,
        epoch_s: default_epoch_s(),
        stagger_s: 0.0,
        out_of_range_s: vec![],
    });
    let mut options = ServeOptions::new(scenario.seed());
    options.motion = ServeOptions::motion_of(&scenario).unwrap();
    let lab = rig::serve::start(&scenario, dir.path(), options).unwrap();
    let port = free_port();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_track", "--nocapture", "--test-threads=1"])
        .env("MLPS_HIL_TRACK", dir.path())
        .env("MLPS_HIL_TRACK_PORT", port.to_string())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let connect = || loop {
        match TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => return s,
            Err(_) if start.elapsed() < Duration::from_secs(30) => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => panic!("the track serves no OpenIGTLink: {e}"),
        }
    };
    let mut reader = connect();
    let _stalled = connect();
    reader
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let room = scenario.file.room.size_m;
    for _ in 0..12 {
        let (kind, body) = read_message(&mut reader);
        assert_eq!(kind, "TRANSFORM");
        assert_eq!(body.len(), 48);
        let f = |i: usize| f32::from_be_bytes(body[4 * i..4 * i + 4].try_into().unwrap());
        let n = [f(6), f(7), f(8)];
        assert!((n.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-4);
        for (i, size) in room.iter().enumerate() {
            let mm = f64::from(f(9 + i));
            assert!(mm > 0.0 && mm < size * 1000.0, "{mm} mm");
        }
    }
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let exit = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(exit.success(), "{exit}");
    let text = std::fs::read_to_string(dir.path().join("track.jsonl")).unwrap();
    assert!(text.ends_with('\n'));
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(lines.len() >= 12, "{} epochs", lines.len());
    let ok = lines.iter().filter(|l| l["status"] == "ok").count();
    eprintln!("{} epochs on the ptys, {ok} ok", lines.len());
    // Epochs whose readings a loaded machine blurred are partial, not
    // wrong; most are ok (the accuracy is held in rig's own track tests).
    assert!(2 * ok > lines.len(), "{ok} ok of {}", lines.len());
    let c = read(&dir.path().join("track.capture.jsonl"));
    assert_eq!(c.records.len(), lines.len());
    lab.server.stop().unwrap();
}
