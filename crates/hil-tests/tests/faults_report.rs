//! A reduced `rig sim faults-report` (few points): under every fault of
//! docs/reliability.md alone and all at once, no point that was measured is lost, no
//! value is accepted that was not measured, every point is whole and
//! written once, and every capture is complete, directly or after
//! `--resume` once the fault that stopped it cleared.

use hil_tests::office;
use rig::faults_report::{CaptureTweak, Ending, MIN_POINTS, run};

#[test]
fn reduced_faults_report_loses_nothing_and_accepts_nothing_unmeasured() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = office();
    // 50 ms reply timeouts instead of 200 and a radio budget of 0.5 s
    // instead of 4: a lossy radio and a silent node cost a fraction of the
    // wall time, and the recovery is the same.
    let tweak = CaptureTweak {
        reply_timeout_ms: Some(50),
        radio_budget_ms: Some(500),
        ..CaptureTweak::default()
    };
    let report = run(
        &scenario,
        scenario.seed(),
        MIN_POINTS,
        dir.path(),
        tweak,
        |_| {},
    )
    .unwrap();
    eprintln!("{}", report.table());
    assert!(report.rows.len() >= 14, "{} rows", report.rows.len());
    let mut resumed = 0;
    for r in &report.rows {
        let what = format!("{} ({})", r.fault, r.setting);
        assert_eq!(r.lost, 0, "{what}: points lost");
        assert_eq!(
            r.comparison.wrong_values, 0,
            "{what}: {:?}",
            r.comparison.differences
        );
        assert_eq!(r.comparison.duplicates, 0, "{what}: points written twice");
        assert_eq!(r.comparison.not_whole, 0, "{what}: points not whole");
        assert_eq!(r.captured, r.asked, "{what}: capture not complete");
        if let Ending::Resumed {
            error,
            resume_error,
            ..
        } = &r.ending
        {
            assert!(resume_error.is_none(), "{what}: {resume_error:?}");
            // The error names the device and the point it stopped at.
            assert!(error.contains("point k="), "{what}: {error}");
            resumed += 1;
        }
        assert!(r.holds(), "{what}");
        // Each fault the lab fired shows in the rig's recoveries.
        let (i, rec) = (&r.injected, &r.recoveries);
        if i.frames_lost + i.frames_corrupted > 0 {
            assert!(rec.radio_retries > 0, "{what}: {rec:?}");
            // The link quality the rig reports saw them too.
            let link = r.link.total();
            assert!(link.retries >= rec.radio_retries, "{what}: {link:?}");
            assert!(link.success_rate() < 1.0, "{what}: {link:?}");
        }
        if i.reboots > 0 {
            assert!(rec.settings_reapplied > 0, "{what}: {rec:?}");
        }
        if i.tx_faults > 0 {
            assert!(rec.tx_restarts > 0, "{what}: {rec:?}");
        }
        if i.port_drops > 0 && r.ending == Ending::Complete {
            assert!(rec.port_reopens > 0, "{what}: {rec:?}");
        }
    }
    // The silent node, the port gone beyond the grace time, and all at
    // once (which includes the silent node) stop and resume.
    assert_eq!(resumed, 3, "{}", report.table());
    assert_eq!(report.failures(), 0);
}
