//! The rig against the virtual lab on pseudo-terminals: accuracy of the
//! office captured through the drivers, and every fault of docs/reliability.md
//! alone and all at once, each checked against a fault-free capture of the same
//! seed (the lab's values come from per-point, per-sensor random streams,
//! so a value the rig accepted under faults must equal the fault-free one).

use fixtures::faults::{Device, Faults, PlanFilter, PortDrop, RebootNode, SilentNode, TxFault};
use hil_tests::*;
use lab::capture::CaptureError;
use localize::capture::{Capture, CaptureKind};
use std::sync::OnceLock;

const POINTS: u32 = 8;

/// A fault-free calibration capture of `POINTS` points of the office.
fn baseline() -> &'static Capture {
    static B: OnceLock<Capture> = OnceLock::new();
    B.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let lab = lab(&office(), dir.path(), Faults::none());
        let out = dir.path().join("calibration.jsonl");
        capture(
            &lab.config,
            &request(CaptureKind::Calibration, out.clone(), Some(POINTS)),
        )
        .unwrap();
        lab.server.stop().unwrap();
        read(&out)
    })
}

/// Captures `POINTS` calibration points under `faults`; the capture, the
/// summary (or the error) and the config.
fn faulty(
    faults: Faults,
    tweak: impl FnOnce(&mut lab::config::RigConfig),
) -> (
    Result<lab::capture::CaptureSummary, CaptureError>,
    Option<Capture>,
    lab::config::RigConfig,
) {
    let dir = tempfile::tempdir().unwrap();
    let lab = lab(&office(), dir.path(), faults);
    let mut config = lab.config.clone();
    tweak(&mut config);
    let out = dir.path().join("calibration.jsonl");
    let r = capture(
        &config,
        &request(CaptureKind::Calibration, out.clone(), Some(POINTS)),
    );
    lab.server.stop().unwrap();
    let c = out.exists().then(|| read(&out));
    (r, c, config)
}

fn whole_and_true(faults: Faults) -> lab::capture::CaptureSummary {
    let (r, c, config) = faulty(faults, |_| {});
    let s = r.expect("the capture recovers");
    let c = c.unwrap();
    assert_eq!(ks(&c), (0..POINTS).collect::<Vec<_>>());
    assert_whole(&c, &config);
    assert_same_readings(&c, baseline());
    s
}

#[test]
fn office_through_the_ptys_calibrates_and_localizes_as_offline() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = office();
    let started = std::time::Instant::now();
    let result = rig::experiment::run_demo_instruments(&scenario, dir.path(), None).unwrap();
    let row = |name: &str| {
        result
            .rows
            .iter()
            .find(|r| r.case == name)
            .unwrap_or_else(|| panic!("no row {name}: {:?}", result.rows))
            .clone()
    };
    let paper = row("paper's calibration, recursive");
    eprintln!(
        "through the ptys: paper's calibration {:.3} cm {:.3}°, took {:.1} s",
        paper.rmse_position_m * 100.0,
        paper.rmse_angle_deg,
        started.elapsed().as_secs_f64()
    );
    assert!(paper.rmse_position_m <= 0.02, "{paper:?}");
    assert!(paper.rmse_angle_deg <= 1.2, "{paper:?}");
    let c = read(&result.files.calibration);
    assert_eq!(c.records.len(), 40);
    let t = read(&result.files.trajectory);
    assert_eq!(t.records.len(), 100);
}

#[test]
fn frame_loss_and_corruption_lose_no_point_and_add_no_value() {
    let s = whole_and_true(Faults {
        frame_loss: 0.1,
        byte_corruption: 0.01,
        ..Faults::none()
    });
    eprintln!("frame loss 0.1, corruption 0.01: {s:?}");
}

#[test]
fn duplicates_and_delays() {
    whole_and_true(Faults {
        duplicate_replies: 0.2,
        reply_delay_ms: 20,
        ..Faults::none()
    });
}

#[test]
fn a_rebooted_node_gets_its_settings_back() {
    let s = whole_and_true(Faults {
        reboot_node: Some(RebootNode {
            address: 4,
            at_point: 3,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    });
    assert!(s.node_reboots >= 1, "{s:?}");
}

#[test]
fn prisms_not_found_are_searched_for() {
    let s = whole_and_true(Faults {
        no_target: 0.2,
        ..Faults::none()
    });
    assert!(s.prism_searches > 0, "{s:?}");
}

#[test]
fn a_tx_over_current_is_recovered_and_the_point_sampled_again() {
    let s = whole_and_true(Faults {
        tx_fault: Some(TxFault {
            at_point: 3,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    });
    assert!(s.tx_recoveries >= 1, "{s:?}");
}

#[test]
fn a_dropped_gateway_port_is_reopened() {
    let s = whole_and_true(Faults {
        port_drop: Some(PortDrop {
            device: Device::Gateway,
            at_point: 4,
            seconds: 1.0,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    });
    assert!(s.port_reopens >= 1, "{s:?}");
}

#[test]
fn a_port_that_stays_away_stops_the_capture_naming_it() {
    let (r, c, _) = faulty(
        Faults {
            port_drop: Some(PortDrop {
                device: Device::Tx,
                at_point: 2,
                seconds: 5.0,
                plan: PlanFilter::Any,
            }),
            ..Faults::none()
        },
        |c| c.capture.get_or_insert_with(Default::default).port_grace_s = 0.5,
    );
    let e = vocab::error_chain(&r.unwrap_err());
    assert!(e.contains("tx (") && e.contains("k=2"), "{e}");
    let c = c.unwrap();
    assert_eq!(ks(&c), vec![0, 1]);
    assert_same_readings(
        &c,
        &Capture {
            header: c.header.clone(),
            records: baseline().records[..2].to_vec(),
        },
    );
}

#[test]
fn a_silent_node_stops_the_capture_naming_address_and_point() {
    let silent = Faults {
        silent_node: Some(SilentNode {
            address: 5,
            from_point: 3,
            points: 2,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    let (r, c, _) = faulty(silent.clone(), |c| {
        c.capture
            .get_or_insert_with(Default::default)
            .reply_timeout_ms = 50;
    });
    let e = vocab::error_chain(&r.unwrap_err());
    assert!(e.contains("node 5") && e.contains("k=3"), "{e}");
    assert_eq!(ks(&c.unwrap()), vec![0, 1, 2]);
    // Allowed by rig.toml: written, marked, and the rest whole.
    let (r, c, _) = faulty(silent, |c| {
        let s = c.capture.get_or_insert_with(Default::default);
        s.reply_timeout_ms = 50;
        s.allow_missing_sensors = true;
    });
    let s = r.unwrap();
    assert_eq!(s.marked_missing, 2);
    let c = c.unwrap();
    assert_eq!(ks(&c), (0..POINTS).collect::<Vec<_>>());
    for (r, b) in c.records.iter().zip(&baseline().records) {
        let marked = r.extra.get("missing").cloned();
        if (3..5).contains(&r.k) {
            assert_eq!(marked, Some(serde_json::json!([5])));
            assert!(r.reading(localize::SensorAddress(5)).is_none());
            for s in &r.sensors {
                assert_eq!(Some(s), b.reading(s.address));
            }
        } else {
            assert_eq!(marked, None);
            assert_eq!(r.sensors, b.sensors);
        }
    }
}

#[test]
fn every_fault_at_once_at_modest_rates() {
    let s = whole_and_true(Faults {
        frame_loss: 0.05,
        byte_corruption: 0.005,
        duplicate_replies: 0.05,
        no_target: 0.05,
        reboot_node: Some(RebootNode {
            address: 2,
            at_point: 2,
            plan: PlanFilter::Any,
        }),
        tx_fault: Some(TxFault {
            at_point: 5,
            plan: PlanFilter::Any,
        }),
        port_drop: Some(PortDrop {
            device: Device::Tachymeter,
            at_point: 6,
            seconds: 0.5,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    });
    eprintln!("all faults: {s:?}");
}
