//! A capture localized by the tracker instead of point by point: each
//! record one epoch, each sensor at its own time where the capture says
//! it, the filtered or the smoothed estimates written as pose rows.
//!
//! A record may carry its epoch time as `"t_s"` and each sensor's window
//! centre as `"sensor_t_s": {"<address>": t}` (keys a capture may add,
//! docs/formats.md); without them point k is taken at `k·interval_s`, every
//! sensor at the record's time.

use super::filter::TimedObservation;
use super::tracker::{TrackStatus, Tracker, TrackerSettings};
use crate::capture::{Capture, CaptureRecord};
use crate::localizer::{LocalizeError, Localizer};
use crate::poses_csv::PoseRow;

/// Filtered or smoothed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackOutput {
    Filtered,
    Smoothed,
}

/// The epoch time of a record.
fn epoch_time(record: &CaptureRecord, interval_s: f64) -> f64 {
    record
        .extra
        .get("t_s")
        .and_then(serde_json::Value::as_f64)
        .unwrap_or(f64::from(record.k) * interval_s)
}

fn sensor_time(record: &CaptureRecord, address: &str, epoch_s: f64) -> f64 {
    record
        .extra
        .get("sensor_t_s")
        .and_then(|m| m.get(address))
        .and_then(serde_json::Value::as_f64)
        .unwrap_or(epoch_s)
}

/// The tracker's settings for a localizer's sensors, moment and room.
pub fn settings_for(localizer: &Localizer) -> TrackerSettings {
    TrackerSettings::new(
        localizer.moment_am2,
        localizer.sigma_a_per_m,
        localizer.search_box_m,
        localizer.sensors.len(),
    )
}

/// Track every record of `capture` in order. A row's `converged` is the
/// status "ok", `chi2_p` the innovations' test, and the bound columns hold
/// the estimate's own σ (the filter's or smoother's covariance); a lost
/// epoch repeats no pose: its row is NaN with `sensors_used` 0.
pub fn track_capture(
    localizer: &Localizer,
    capture: &Capture,
    settings: TrackerSettings,
    interval_s: f64,
    output: TrackOutput,
) -> Result<Vec<PoseRow>, LocalizeError> {
    track_capture_with(
        localizer,
        capture,
        settings,
        interval_s,
        output,
        &mut |_, _| {},
    )
}

/// [`track_capture`], telling `progress` the smoother's epochs done and
/// their count as it goes (the smoother's choice with hindsight takes
/// milliseconds an epoch; the filter, a capture's first pass, does not).
pub fn track_capture_with(
    localizer: &Localizer,
    capture: &Capture,
    mut settings: TrackerSettings,
    interval_s: f64,
    output: TrackOutput,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<PoseRow>, LocalizeError> {
    settings.keep_history = output == TrackOutput::Smoothed;
    let mut tracker = Tracker::new(settings);
    let mut epochs = Vec::with_capacity(capture.records.len());
    for record in &capture.records {
        let t = epoch_time(record, interval_s);
        let po = localizer.observations(record)?;
        let used = record.sensors.iter().filter(|r| !r.any_saturated());
        let measurements: Vec<TimedObservation> = used
            .zip(&po.observations)
            .map(|(r, o)| TimedObservation {
                t_s: sensor_time(record, &r.address.to_string(), t),
                observation: *o,
            })
            .collect();
        epochs.push((record.k, po.dropped, tracker.epoch(t, &measurements)));
    }
    let smoothed = match output {
        TrackOutput::Smoothed => {
            let total = epochs.len();
            tracker.smoothed_with(&mut |done| progress(done, total))
        }
        TrackOutput::Filtered => epochs.iter().map(|(_, _, e)| e.state).collect(),
    };
    Ok(epochs
        .iter()
        .zip(smoothed)
        .map(|((k, dropped, e), state)| {
            let nan_pose =
                crate::Pose::new(nalgebra::Vector3::repeat(f64::NAN), nalgebra::Vector3::z());
            PoseRow {
                k: *k,
                pose: state.map_or(nan_pose, |s| s.pose),
                cost: f64::NAN,
                converged: e.status == TrackStatus::Ok,
                iterations: 0,
                sensors_used: e.sensors_used,
                sensors_dropped: *dropped,
                bound_position_m: state.map_or(f64::NAN, |s| s.position_sigma_m()),
                bound_angle_rad: state.map_or(f64::NAN, |s| s.angle_sigma_rad()),
                chi2_p: e.chi2_p,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_come_from_the_record_or_from_k() {
        let mut r = CaptureRecord {
            k: 4,
            reference: None,
            sensors: vec![],
            extra: Default::default(),
        };
        assert_eq!(epoch_time(&r, 0.25), 1.0);
        assert_eq!(sensor_time(&r, "3", 1.0), 1.0);
        r.extra = serde_json::from_str(r#"{"t_s": 7.5, "sensor_t_s": {"3": 7.502}}"#).unwrap();
        assert_eq!(epoch_time(&r, 0.25), 7.5);
        assert_eq!(sensor_time(&r, "3", 7.5), 7.502);
        assert_eq!(sensor_time(&r, "4", 7.5), 7.5);
    }
}
