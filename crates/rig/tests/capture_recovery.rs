//! The capture's recovery paths against the virtual lab in this process
//! (`fixtures::serve` over in-memory pipes: the same emulators and faults
//! as on pseudo-terminals, no ports): retry, reboot, TX trip, prism search,
//! resume. Each capture is compared value by value with a fault-free
//! capture of the same seed: the lab draws every value from per-point,
//! per-sensor streams, so a value that differs was never measured. The
//! pseudo-terminal tier (crates/hil-tests) runs the same path end to end.

use drivers::transport::BoxTransport;
use fixtures::faults::{Device, Faults, PlanFilter, RebootNode, SilentNode, TxFault};
use fixtures::scenario::Scenario;
use fixtures::serve::{ServeOptions, VirtualLabServer};
use lab::capture::commands::run_capture;
use lab::capture::link::{Connector, LinkMode};
use lab::capture::nodes::NodeEvent;
use lab::capture::progress::{CaptureEvent, Progress};
use lab::capture::{CaptureError, CaptureRequest, CaptureSummary};
use lab::config::{CaptureConfig, RigConfig};
use localize::capture::{Capture, CaptureKind};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const POINTS: u32 = 4;

fn office() -> &'static Scenario {
    static OFFICE: OnceLock<Scenario> = OnceLock::new();
    OFFICE.get_or_init(|| Scenario::office().expect("the shipped office loads"))
}

/// Every event and the counters a capture ended with.
#[derive(Debug, Default)]
struct Recorded {
    events: Vec<CaptureEvent>,
    ended: Option<CaptureSummary>,
}

impl Progress for Recorded {
    fn start(&mut self, _: &str, _: u32, _: u32) {}
    fn point(&mut self, _: u32) {}
    fn event(&mut self, event: &CaptureEvent) {
        self.events.push(event.clone());
    }
    fn finish(&mut self) {}
    fn ended(&mut self, summary: &CaptureSummary) {
        self.ended = Some(summary.clone());
    }
}

/// Short radio timings: the emulators answer at once in process, so a
/// 20 ms reply timeout only shortens what a lost frame costs.
fn fast(c: &mut CaptureConfig) {
    c.reply_timeout_ms = 20;
    c.radio_budget_ms = 600;
}

struct Run {
    result: Result<CaptureSummary, CaptureError>,
    progress: Recorded,
}

/// Serves the office with `faults` in process, takes `points` calibration
/// points into `out` (resuming if asked) with rig.toml as `rig sim serve`
/// writes it changed by `tweak`, and stops the lab.
fn capture(
    dir: &Path,
    faults: Faults,
    out: &Path,
    points: u32,
    resume: bool,
    tweak: fn(&mut CaptureConfig),
) -> Run {
    capture_kind(
        CaptureKind::Calibration,
        dir,
        faults,
        out,
        points,
        resume,
        tweak,
    )
}

/// [`capture`] of either kind.
fn capture_kind(
    kind: CaptureKind,
    dir: &Path,
    faults: Faults,
    out: &Path,
    points: u32,
    resume: bool,
    tweak: fn(&mut CaptureConfig),
) -> Run {
    let scenario = office();
    let mut options = ServeOptions::new(scenario.seed());
    options.speed = 0.0;
    options.faults = faults;
    let (server, ports) =
        VirtualLabServer::start_in_process(scenario, dir, options).expect("the lab starts");
    let mut config: RigConfig = rig::serve::rig_config(scenario, server.ports());
    tweak(config.capture.get_or_insert_with(Default::default));
    let mode = LinkMode::InProcess(Connector::new(move |role| {
        let device = Device::ALL.into_iter().find(|d| d.as_str() == role)?;
        ports.connect(device).map(|t| Box::new(t) as BoxTransport)
    }));
    let req = CaptureRequest {
        kind,
        out: out.to_owned(),
        points: Some(points),
        resume,
        calibration: None,
    };
    let mut progress = Recorded::default();
    let result = run_capture(&config, &mode, &req, &mut progress);
    server.stop().expect("the lab stops cleanly");
    Run { result, progress }
}

fn read(path: &Path) -> Capture {
    let (c, warnings) = Capture::read(path).expect("the capture reads");
    assert!(warnings.is_empty(), "{warnings:?}");
    c
}

/// The fault-free capture of `POINTS` points, once per test binary.
fn baseline() -> &'static Capture {
    static BASE: OnceLock<Capture> = OnceLock::new();
    BASE.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("calibration.jsonl");
        let run = capture(dir.path(), Faults::none(), &out, POINTS, false, fast);
        run.result.expect("the fault-free capture completes");
        read(&out)
    })
}

/// Every point once, whole, and every value the fault-free capture's.
fn assert_measured(got: &Capture) {
    let base = baseline();
    let ks: Vec<u32> = got.records.iter().map(|r| r.k).collect();
    assert_eq!(ks, (0..POINTS).collect::<Vec<_>>());
    let config = rig::sim::host_config(&office().host_view());
    let bad = rig::faults_report::not_whole(got, &config);
    assert!(bad.is_empty(), "points not whole: {bad:?}");
    let d = rig::faults_report::differences(base, got);
    assert!(d.is_empty(), "values never measured: {d:?}");
}

fn out(dir: &tempfile::TempDir) -> PathBuf {
    dir.path().join("calibration.jsonl")
}

/// Captures `POINTS` points with `faults` (rig.toml changed by `tweak`),
/// checks that every value is the fault-free capture's, and gives back the
/// counters and what the capture told.
fn capture_measured(faults: Faults, tweak: fn(&mut CaptureConfig)) -> (CaptureSummary, Recorded) {
    let dir = tempfile::tempdir().unwrap();
    let run = capture(dir.path(), faults, &out(&dir), POINTS, false, tweak);
    let s = run.result.expect("completes");
    assert_measured(&read(&out(&dir)));
    (s, run.progress)
}

/// Resumes the capture in `dir` to `POINTS` points without faults (a lab
/// of its own), checks that every value is the fault-free capture's, and
/// gives back the counters and what the capture told.
fn resume_measured(dir: &tempfile::TempDir) -> (CaptureSummary, Recorded) {
    let again = capture(
        &dir.path().join("lab-after"),
        Faults::none(),
        &out(dir),
        POINTS,
        true,
        fast,
    );
    let s = again.result.expect("resumes");
    assert_measured(&read(&out(dir)));
    (s, again.progress)
}

#[test]
fn lost_and_corrupted_frames_are_retried_and_the_link_is_reported() {
    let faults = Faults {
        frame_loss: 0.1,
        byte_corruption: 0.01,
        ..Faults::none()
    };
    let (s, _) = capture_measured(faults, fast);
    assert!(s.radio_retries > 0, "{s:?}");
    let link = s.link_total();
    assert!(link.retries >= s.radio_retries, "{link:?}");
    assert_eq!(link.frames_sent, link.requests + link.retries, "{link:?}");
    assert!(link.success_rate() < 0.95, "{link:?}");
    // Every node of rig.toml is in the report.
    assert_eq!(s.link.len(), office().sensors.len());
}

#[test]
fn a_node_that_rebooted_gets_its_settings_again() {
    let address = office().sensors[3].address.0;
    let faults = Faults {
        reboot_node: Some(RebootNode {
            address,
            at_point: 2,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    let (s, progress) = capture_measured(faults, fast);
    assert!(s.node_reboots >= 1, "{s:?}");
    let rebooted = progress.events.iter().any(|e| {
        matches!(e, CaptureEvent::Node { event, .. }
            if event.is_reboot() && matches!(event,
                NodeEvent::Rebooted { address: a } | NodeEvent::RebootedDuring { address: a, .. }
                if *a == address))
    });
    assert!(rebooted, "{:?}", progress.events);
}

#[test]
fn a_tx_trip_during_a_point_drops_its_values_and_measures_it_again() {
    let faults = Faults {
        tx_fault: Some(TxFault {
            at_point: 2,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    let (s, progress) = capture_measured(faults, fast);
    assert!(s.tx_recoveries >= 1, "{s:?}");
    assert!(
        progress.events.iter().any(|e| matches!(
            e,
            CaptureEvent::TxSwitchedOn {
                k: 2,
                over_current: true,
                ..
            }
        )),
        "{:?}",
        progress.events
    );
}

#[test]
fn prisms_missed_are_searched_for_and_only_measured_ones_kept() {
    let faults = Faults {
        no_target: 0.3,
        ..Faults::none()
    };
    // References equal the fault-free capture's: every prism measured.
    let (s, _) = capture_measured(faults, fast);
    let free = run_counters_fault_free();
    assert!(s.prism_searches > free.prism_searches, "{s:?} vs {free:?}");
}

/// The fault-free capture's counters (searches happen without faults too).
fn run_counters_fault_free() -> CaptureSummary {
    let dir = tempfile::tempdir().unwrap();
    capture(dir.path(), Faults::none(), &out(&dir), POINTS, false, fast)
        .result
        .expect("completes")
}

#[test]
fn a_capture_stopped_by_a_silent_node_resumes_to_the_same_points() {
    let dir = tempfile::tempdir().unwrap();
    let address = office().sensors[7].address.0;
    let faults = Faults {
        silent_node: Some(SilentNode {
            address,
            from_point: 2,
            points: 1,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    let first = capture(
        &dir.path().join("lab"),
        faults,
        &out(&dir),
        POINTS,
        false,
        fast,
    );
    match first.result {
        Err(CaptureError::MissingSensor {
            k: 2, address: a, ..
        }) if a == address => {}
        other => panic!("expected node {address} missing at k=2, got {other:?}"),
    }
    assert_eq!(
        read(&out(&dir)).records.len(),
        2,
        "the points before it stay"
    );
    let (s, _) = resume_measured(&dir);
    assert_eq!((s.resumed_from, s.written), (2, 2));
}

#[test]
fn a_torn_last_line_is_cut_off_and_that_point_taken_again() {
    let dir = tempfile::tempdir().unwrap();
    let first = capture(
        &dir.path().join("lab"),
        Faults::none(),
        &out(&dir),
        3,
        false,
        fast,
    );
    first.result.expect("completes");
    // A write cut short: the last record loses its second half.
    let bytes = std::fs::read(out(&dir)).unwrap();
    let last_start = bytes[..bytes.len() - 1]
        .iter()
        .rposition(|&b| b == b'\n')
        .unwrap()
        + 1;
    let cut = last_start + (bytes.len() - last_start) / 2;
    std::fs::write(out(&dir), &bytes[..cut]).unwrap();
    let (s, progress) = resume_measured(&dir);
    assert_eq!(s.resumed_from, 2);
    assert!(
        progress
            .events
            .iter()
            .any(|e| matches!(e, CaptureEvent::TornTail { .. })),
        "{:?}",
        progress.events
    );
}

/// Along the trajectory (steps of a few centimetres) the prisms are measured
/// while the nodes acquire, aimed from the last reference: the capture is the
/// one measured in turn, value by value, and no early round is dropped.
#[test]
fn prisms_measured_while_the_nodes_acquire_are_those_measured_after() {
    const STEPS: u32 = 6;
    let dir = tempfile::tempdir().expect("temp dir");
    let early_out = dir.path().join("early.jsonl");
    let early = capture_kind(
        CaptureKind::Trajectory,
        &dir.path().join("early"),
        Faults::none(),
        &early_out,
        STEPS,
        false,
        fast,
    );
    let early = early.result.expect("the capture completes");
    let in_turn_out = dir.path().join("in_turn.jsonl");
    let in_turn = capture_kind(
        CaptureKind::Trajectory,
        &dir.path().join("in_turn"),
        Faults::none(),
        &in_turn_out,
        STEPS,
        false,
        |c| {
            fast(c);
            c.early_prisms = false;
        },
    );
    let in_turn = in_turn.result.expect("the capture completes");
    // The first point has no reference to aim from, the second no step yet.
    assert_eq!(early.prisms_measured_early, STEPS - 2, "{early:?}");
    assert_eq!(early.early_prisms_dropped, 0);
    assert_eq!(in_turn.prisms_measured_early, 0);
    assert_eq!(early.prism_searches, in_turn.prism_searches);
    let (a, b) = (read(&early_out), read(&in_turn_out));
    assert_eq!(a.records.len(), STEPS as usize);
    assert_eq!(a.records, b.records);
}

/// Calibration poses lie metres apart: nothing is aimed early there, so the
/// traffic of a recorded calibration session stays what it was.
#[test]
fn nothing_is_aimed_early_between_distant_poses() {
    let summary = run_counters_fault_free();
    assert_eq!(summary.prisms_measured_early, 0);
    assert_eq!(summary.early_prisms_dropped, 0);
}

/// The gateway's port vanishes for a second while the radio is lossy, with
/// a radio budget no longer than the outage: the port is reopened and the
/// point taken whole.
#[test]
fn the_gateway_port_gone_on_a_lossy_radio_is_reopened() {
    let faults = Faults {
        frame_loss: 0.05,
        byte_corruption: 0.005,
        port_drop: Some(fixtures::faults::PortDrop {
            device: Device::Gateway,
            at_point: 2,
            seconds: 1.0,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    let (s, progress) = capture_measured(faults, |c| {
        c.reply_timeout_ms = 50;
        c.radio_budget_ms = 1000;
    });
    assert!(s.port_reopens >= 1, "{s:?}");
    assert!(
        progress
            .events
            .iter()
            .any(|e| matches!(e, CaptureEvent::PortReopened { .. })),
        "{:?}",
        progress.events
    );
}
