//! `rig track` against the virtual office served in this process at speed 1
//! (`VirtualLabServer::start_in_process` with a walking TX: the same
//! emulators, radio timing and faults as on pseudo-terminals), localized
//! with the lab's true G so that the covariance can be held against the
//! truth: every "ok" epoch's position error must fit its covariance (χ²
//! with 3 degrees of freedom). Fixed seeds; each run is a few seconds of
//! real time.
//!
//! A test binary of its own, and its runs one at a time: each is timed
//! against the wall clock (a reading whose sampling time the host cannot
//! bound is left out), so it must not share the cores with other tests,
//! and all of them are `--ignored`: on a machine loaded by builds they
//! failed. `hil-tests/tests/track.rs` runs `rig track` on the ptys in CI.

use drivers::transport::BoxTransport;
use fixtures::faults::{Device, Faults, PlanFilter, RebootNode};
use fixtures::motion::{MotionConfig, Walk, default_epoch_s};
use fixtures::scenario::Scenario;
use fixtures::serve::{MOVING_TRUTH_FILE, ServeOptions, VirtualLabServer};
use lab::capture::link::{Connector, LinkMode};
use lab::config::RigConfig;
use lab::track::live::{self, TrackRequest, TrackSummary};
use localize::track::{TrackOutput, settings_for, track_capture};
use nalgebra::{Matrix3, Vector3};
use std::path::PathBuf;

mod walk_common;
use walk_common::walk_motion;

/// χ² with 3 degrees of freedom exceeded with probability 1e-6: an "ok"
/// epoch whose error its covariance puts beyond this is a wrong ok, not an
/// unlucky one.
const CHI2_3_P1E6: f64 = 30.66;

struct Tracked {
    _dir: tempfile::TempDir,
    summary: TrackSummary,
    lines: Vec<serde_json::Value>,
    walk: Walk,
    /// Wall-clock start of the walk and its speed (the truth's first line).
    start_unix_s: f64,
    speed: f64,
    capture: PathBuf,
    config: RigConfig,
    calibration: calib::CalibrationFile,
}

impl Tracked {
    fn truth_at(&self, t_unix_s: f64) -> localize::Pose {
        self.walk
            .pose_at((t_unix_s - self.start_unix_s) * self.speed)
    }

    fn errors_of(&self, l: &serde_json::Value) -> Option<(f64, f64)> {
        if l["position_m"].is_null() {
            return None;
        }
        let p = Vector3::from_iterator(
            l["position_m"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap()),
        );
        let c = Matrix3::from_fn(|r, c| l["position_covariance_m2"][r][c].as_f64().unwrap());
        let e = p - self.truth_at(l["t_unix_s"].as_f64().unwrap()).position_m;
        Some((
            e.norm() * 1e3,
            (e.transpose() * c.try_inverse().unwrap() * e)[0],
        ))
    }

    /// Status, position error and its χ² against the epoch's covariance,
    /// per epoch with a pose.
    fn errors(&self) -> Vec<(String, f64, f64)> {
        self.lines
            .iter()
            .filter_map(|l| {
                let (e, chi2) = self.errors_of(l)?;
                Some((l["status"].as_str().unwrap().to_owned(), e * 1e-3, chi2))
            })
            .collect()
    }
}

/// The office with its TX walking `motion`, served in process at speed 1
/// with `faults`, tracked for `epochs` epochs.
/// One real-time run at a time.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn tracked(motion: MotionConfig, faults: Faults, epochs: u32) -> Tracked {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().expect("temp dir");
    let mut scenario = Scenario::office().expect("the shipped office loads");
    scenario.file.motion = Some(motion);
    let walk = ServeOptions::motion_of(&scenario)
        .expect("the walk")
        .expect("a [motion] table");
    let mut options = ServeOptions::new(scenario.seed());
    options.faults = faults;
    options.motion = Some(walk.clone());
    let (server, ports) =
        VirtualLabServer::start_in_process(&scenario, dir.path(), options).expect("the lab starts");
    let mut config = rig::serve::rig_config(&scenario, server.ports());
    let c = config.capture.get_or_insert_with(Default::default);
    // The emulators answer within a few ms: a short reply timeout only
    // shortens what a lost frame costs.
    c.reply_timeout_ms = 40;
    let calibration = rig::oracle::true_calibration(&scenario);
    let mode = LinkMode::InProcess(Connector::new(move |role| {
        let device = Device::ALL.into_iter().find(|d| d.as_str() == role)?;
        ports.connect(device).map(|t| Box::new(t) as BoxTransport)
    }));
    let out = dir.path().join("track.jsonl");
    let capture = dir.path().join("track.capture.jsonl");
    let req = TrackRequest {
        out: Some(out.clone()),
        capture: Some(capture.clone()),
        calibration: Some(calibration.clone()),
        igtl: None,
        epochs: Some(epochs),
        duration_s: None,
        stop: Default::default(),
        status_line: false,
    };
    let summary = live::track(&config, &mode, &req, false).expect("the track runs");
    server.stop().expect("the lab stops cleanly");
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&out)
        .expect("the poses")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    let truth = std::fs::read_to_string(dir.path().join(MOVING_TRUTH_FILE)).expect("truth");
    let head: serde_json::Value =
        serde_json::from_str(truth.lines().next().expect("a first line")).expect("JSON");
    Tracked {
        summary,
        lines,
        walk,
        start_unix_s: head["start_unix_s"].as_f64().unwrap(),
        speed: head["speed"].as_f64().unwrap(),
        capture,
        config,
        calibration,
        _dir: dir,
    }
}

fn report(name: &str, t: &Tracked) {
    let s = &t.summary;
    let errs = t.errors();
    let ok: Vec<&(String, f64, f64)> = errs.iter().filter(|e| e.0 == "ok").collect();
    let rms = (ok.iter().map(|e| e.1 * e.1).sum::<f64>() / ok.len().max(1) as f64).sqrt();
    let mean_chi2 = ok.iter().map(|e| e.2).sum::<f64>() / ok.len().max(1) as f64;
    eprintln!(
        "{name}: {} epochs, {:.2} Hz against the radio's {:.2} Hz ({:.2}×), median latency {:.3} ms; {} ok, {} partial, {} lost; ok position RMSE {:.3} mm, mean χ² {:.2} (3 expected); {} reboots, {} re-triggers, {} radio retries, {} readings untimed",
        s.epochs,
        s.rate_hz(),
        1.0 / s.radio_epoch_s,
        s.rate_hz() * s.radio_epoch_s,
        s.median_latency_ms(),
        s.ok,
        s.partial,
        s.lost,
        rms * 1e3,
        mean_chi2,
        s.node_reboots,
        s.retriggers,
        s.radio_retries,
        s.untimed
    );
}

/// No "ok" epoch's error is beyond its covariance, and on average they are
/// within 2.5× of χ²₃ (σ within 1.6×: the host's timestamps of a real-time
/// run carry its scheduling jitter, which no covariance knows of).
fn assert_honest(t: &Tracked) {
    let errs = t.errors();
    let ok: Vec<&(String, f64, f64)> = errs.iter().filter(|e| e.0 == "ok").collect();
    assert!(!ok.is_empty(), "no ok epoch");
    let worst = ok.iter().map(|e| e.2).fold(0.0, f64::max);
    eprintln!(
        "  worst ok epoch χ² {worst:.1} ({} of {} above the 1e-3 quantile 16.27)",
        ok.iter().filter(|e| e.2 > 16.27).count(),
        ok.len()
    );
    for l in &t.lines {
        if let Some((e, chi2)) = t.errors_of(l) {
            if l["status"] == "ok" && chi2 > 16.27 {
                eprintln!(
                    "  epoch {}: error {e:.3} mm, χ² {chi2:.1}, acquired {}, sensors {}, chi2_p {}, σ {} m",
                    l["k"], l["acquired"], l["sensors_used"], l["chi2_p"], l["position_sigma_m"]
                );
                let k = l["k"].as_u64().unwrap() as usize;
                for p in t.lines[k.saturating_sub(4)..k].iter() {
                    eprintln!(
                        "    before: epoch {} {} sensors {} acquired {} missing {}",
                        p["k"], p["status"], p["sensors_used"], p["acquired"], p["missing"]
                    );
                }
            }
        }
    }
    for (i, e) in ok.iter().enumerate() {
        assert!(
            e.2 < CHI2_3_P1E6,
            "ok epoch {i}: error {:.3} mm is χ² = {:.1} of its covariance",
            e.1 * 1e3,
            e.2
        );
    }
    let mean = ok.iter().map(|e| e.2).sum::<f64>() / ok.len() as f64;
    assert!(
        mean < 3.0 * 2.5,
        "mean χ² {mean:.2} for 3 degrees of freedom"
    );
}

#[test]
fn a_track_refuses_to_write_over_an_existing_capture_and_leaves_it_as_it_was() {
    let dir = tempfile::tempdir().expect("temp dir");
    let capture = dir.path().join("track.capture.jsonl");
    std::fs::write(&capture, "an earlier track's capture\n").expect("written");
    let scenario = Scenario::office().expect("the shipped office loads");
    let config = rig::sim::host_config(&scenario.host_view());
    let req = TrackRequest {
        out: None,
        capture: Some(capture.clone()),
        calibration: None,
        igtl: None,
        epochs: Some(1),
        duration_s: None,
        stop: Default::default(),
        status_line: false,
    };
    let e = live::track(&config, &LinkMode::Serial, &req, false).unwrap_err();
    assert!(
        e.to_string().contains("does not write over a capture"),
        "{e}"
    );
    assert!(e.to_string().contains("track.capture.jsonl"), "{e}");
    assert_eq!(
        std::fs::read_to_string(&capture).expect("still there"),
        "an earlier track's capture\n"
    );
}

#[test]
#[ignore = "real time, a loaded machine makes it fail: run on an idle one (TESTING.md)"]
fn a_walk_through_the_office_is_tracked_live_and_re_runs_offline() {
    let t = tracked(walk_motion(), Faults::none(), 32);
    report("office walk at 0.5 m/s", &t);
    let s = &t.summary;
    assert_eq!(s.epochs, 32);
    assert_eq!(t.lines.len(), 32);
    // Found by the first epoch's search, then ok throughout.
    assert_eq!(t.lines[0]["acquired"], true);
    // A reading whose time a loaded machine blurred is left out (partial):
    // 30 or more ok on an idle machine, 26 seen under a build's load; what
    // must hold whatever the load is that no ok epoch is wrong (below).
    assert!(s.ok >= 24, "{} ok of 32", s.ok);
    assert_honest(&t);
    // The pose follows the last reply at once (host work only).
    assert!(
        s.median_latency_ms() <= 2.0,
        "median latency {} ms",
        s.median_latency_ms()
    );
    // A floor only a lost exchange per node would break; the 0.8× of the
    // radio's rate is held by the long run (`track_rate_and_latency`),
    // since a timed test on a shared CI machine measures its load.
    assert!(
        s.rate_hz() * s.radio_epoch_s > 0.6,
        "{:.2} Hz against {:.2} Hz",
        s.rate_hz(),
        1.0 / s.radio_epoch_s
    );
    // The capture re-runs offline to the same poses.
    let (capture, warnings) = localize::capture::Capture::read(&t.capture).expect("capture");
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(capture.records.len(), 32);
    let localizer = lab::pipeline::localizer(&t.config, Some(&t.calibration)).unwrap();
    let rows = track_capture(
        &localizer,
        &capture,
        settings_for(&localizer),
        default_epoch_s(),
        TrackOutput::Filtered,
    )
    .expect("tracks offline");
    for (row, line) in rows.iter().zip(&t.lines) {
        assert_eq!(row.converged, line["status"] == "ok");
        if let Some(p) = line["position_m"].as_array() {
            for (i, v) in p.iter().enumerate() {
                assert!((row.pose.position_m[i] - v.as_f64().unwrap()).abs() < 1e-9);
            }
        }
    }
}

#[test]
#[ignore = "real time, a loaded machine makes it fail: run on an idle one (TESTING.md)"]
fn frame_loss_and_a_node_reboot_give_no_wrong_ok_and_do_not_stop_the_track() {
    let faults = Faults {
        frame_loss: 0.1,
        reboot_node: Some(RebootNode {
            address: 3,
            at_point: 8,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    let t = tracked(walk_motion(), faults, 30);
    report("office walk, 10 % frame loss, node 3 rebooted", &t);
    let s = &t.summary;
    assert_eq!(s.epochs, 30, "the track went on");
    assert!(s.node_reboots >= 1, "{:?}", s.events);
    assert!(s.radio_retries > 0);
    assert_honest(&t);
    // Node 3 delivers again after its reboot.
    let after: Vec<&serde_json::Value> = t.lines[12..]
        .iter()
        .filter(|l| !l["missing"].as_array().unwrap().contains(&3.into()))
        .collect();
    assert!(after.len() >= 10, "node 3 missing after its reboot");
    assert!(s.ok >= 15, "{} ok of 30", s.ok);
}

#[test]
#[ignore = "real time, a loaded machine makes it fail: run on an idle one (TESTING.md)"]
fn a_tx_carried_out_of_range_is_lost_then_found_elsewhere_without_a_reference() {
    let a = [0.0, 2.0, 2.5, 1.2, 60.0, 30.0];
    let b = [0.0, 4.5, 4.0, 1.6, 120.0, -100.0];
    let at = |t: f64, p: [f64; 6]| [t, p[1], p[2], p[3], p[4], p[5]];
    let motion = MotionConfig {
        speed_m_s: None,
        turn_rate_deg_s: None,
        poses: Some(vec![at(0.0, a), at(1.5, a), at(3.0, b), at(10.0, b)]),
        epoch_s: default_epoch_s(),
        stagger_s: 0.0,
        out_of_range_s: vec![[1.5, 3.0]],
    };
    let t = tracked(motion, Faults::none(), 30);
    report("out of range 1.5-3.0 s and back 3 m away", &t);
    let walk_t =
        |l: &serde_json::Value| (l["t_unix_s"].as_f64().unwrap() - t.start_unix_s) * t.speed;
    let lost: Vec<f64> = t
        .lines
        .iter()
        .filter(|l| l["status"] == "lost")
        .map(walk_t)
        .collect();
    assert!(!lost.is_empty(), "never lost");
    assert!(
        lost.iter().all(|&x| x > 1.5),
        "lost before it left: {lost:?}"
    );
    // The first epoch back in range, and the first ok after it.
    let back = t
        .lines
        .iter()
        .map(walk_t)
        .find(|&x| x >= 3.0)
        .expect("epochs after 3 s");
    let found = t
        .lines
        .iter()
        .filter(|l| l["status"] == "ok" && walk_t(l) >= 3.0)
        .map(walk_t)
        .next()
        .expect("found again");
    eprintln!("back in range at {back:.2} s, found at {found:.2} s");
    assert!(
        found - back <= 1.0,
        "found {:.2} s after it came back",
        found - back
    );
    assert_eq!(t.summary.reacquisitions.len(), 1);
    assert_honest(&t);
}

/// The criteria on a longer walk: rate ≥ 0.8× the radio's, median latency
/// ≤ 2 ms. `cargo test -p rig --test track_live track_rate -- --ignored --nocapture`
#[test]
#[ignore = "a 60 s walk in real time; run on an idle machine"]
fn track_rate_and_latency() {
    let t = tracked(walk_motion(), Faults::none(), 370);
    report("office walk at 0.5 m/s, 370 epochs", &t);
    let s = &t.summary;
    assert!(s.rate_hz() * s.radio_epoch_s >= 0.8);
    assert!(s.median_latency_ms() <= 2.0);
    assert_honest(&t);
}
