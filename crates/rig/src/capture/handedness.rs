//! Which of the two labellings of unnamed prisms is the TX's.
//!
//! Three identical prisms in an equilateral triangle (the office mount) fit
//! a measurement two ways: the true pose, and the mirror labelling with the
//! normal flipped and the position 2·0.08 m along it. The tachymeter cannot
//! tell them apart, and neither can the field through the nominal G. A
//! capture keeps the other labelling in `prisms_mirror_m`; this module
//! decides per point by the field through a calibrated G, alternating with
//! calibration until no point changes (each G is fitted from the points,
//! and each point judged by every G, so a majority of right labels pulls
//! the wrong ones over).

use super::session::MIRROR_KEY;
use crate::config::RigConfig;
use crate::pipeline::{self, PipelineError};
use localize::capture::{Capture, Reference};
use localize::solver::{FitProblem, cost};
use nalgebra::Vector3;

fn reference_of(config: &RigConfig, prisms: [[f64; 3]; 3]) -> Option<Reference> {
    let t = config.tachymeter.as_ref()?;
    let body = t.prisms_m.map(Vector3::from);
    let fit = localize::prisms::fit_reference(&body, &prisms.map(Vector3::from))?;
    Some(Reference {
        position_m: fit.pose.position_m.into(),
        elevation_rad: fit.pose.elevation_rad(),
        azimuth_rad: fit.pose.azimuth_rad(),
        prisms_m: prisms,
    })
}

/// How many points carry an open labelling.
pub(crate) fn ambiguous_points(capture: &Capture) -> usize {
    capture
        .records
        .iter()
        .filter(|r| r.extra.contains_key(MIRROR_KEY))
        .count()
}

/// Resolves the labelling of every ambiguous point (swapping `reference`
/// and `prisms_mirror_m` where the mirror fits the field better). Returns
/// the number of points swapped.
pub(crate) fn resolve(
    config: &RigConfig,
    capture: &mut Capture,
    max_rounds: u32,
) -> Result<usize, PipelineError> {
    let mut swapped = 0;
    // Costs of the current labelling by the latest G: points far above the
    // median (likely still wrong) are left out of the next G.
    let mut costs: Vec<f64> = Vec::new();
    for _ in 0..max_rounds {
        let trusted = {
            let mut sorted: Vec<f64> = costs.iter().copied().filter(|c| c.is_finite()).collect();
            sorted.sort_by(f64::total_cmp);
            let median = sorted
                .get(sorted.len() / 2)
                .copied()
                .unwrap_or(f64::INFINITY);
            let mut subset = capture.clone();
            if costs.len() == capture.records.len() {
                // Points without a cost (no reference) stay: calibration
                // decides what to do with them.
                let keep: Vec<bool> = costs
                    .iter()
                    .map(|&c| !c.is_finite() || c <= 4.0 * median)
                    .collect();
                let mut i = 0;
                subset.records.retain(|_| {
                    i += 1;
                    keep[i - 1]
                });
            }
            subset
        };
        let calibration = pipeline::calibrate(config, &trusted)?;
        let localizer = pipeline::localizer(config, Some(&calibration))?;
        let mut changed = 0;
        costs.clear();
        for record in &mut capture.records {
            costs.push(f64::INFINITY);
            let Some(current) = record.reference.clone() else {
                continue;
            };
            let Ok(po) = localizer.observations(record) else {
                continue;
            };
            let problem = FitProblem {
                observations: &po.observations,
                moment_am2: localizer.moment_am2,
                sigma_a_per_m: localizer.sigma_a_per_m,
            };
            let c_current = cost(&problem, &current.pose());
            let last = costs.len() - 1;
            costs[last] = c_current;
            let Some(other) = record
                .extra
                .get(MIRROR_KEY)
                .and_then(|v| serde_json::from_value::<[[f64; 3]; 3]>(v.clone()).ok())
                .and_then(|m| reference_of(config, m))
            else {
                continue;
            };
            let c_other = cost(&problem, &other.pose());
            if c_other < c_current {
                costs[last] = c_other;
                record
                    .extra
                    .insert(MIRROR_KEY.into(), serde_json::json!(current.prisms_m));
                record.reference = Some(other);
                changed += 1;
            }
        }
        swapped += changed;
        if changed == 0 {
            break;
        }
    }
    Ok(swapped)
}
