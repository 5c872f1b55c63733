//! The verdict of the self-calibration: the two-sided χ² test of the
//! polished fit decides (the parent module's doc, step 5); a calibration
//! that passes is assembled with its covariance (the inverse Fisher
//! information), one that does not is [`SelfCalError::Inconsistent`] with a
//! hint of what to check, never a silent bad G.

use super::rounds::Rounds;
use super::start::Begun;
use super::{SelfCalError, SelfCalOptions, SelfCalPose, SelfCalibration};
use crate::joint::diagnosis;
use crate::joint::residuals::{self, BlockResiduals, ConsistencyTest};
use crate::joint::sparse_lm;
use crate::joint::{JointProblem, JointState, PoseState, SolvedSensors, in_reported_gauge};
use crate::paper::SensorStart;
use localize::Pose;

/// The calibration of a loop that passed, or the error of one that did not.
pub(super) fn conclude(
    begun: Begun,
    rounds: Rounds,
    sensors: &[SensorStart],
    options: &SelfCalOptions,
) -> Result<SelfCalibration, SelfCalError> {
    let Begun {
        problem,
        mut state,
        started_from_anchors,
        saturated,
        skipped,
        ..
    } = begun;
    let Rounds {
        history,
        iterations,
        first,
        test,
        passed,
    } = rounds;
    in_reported_gauge(&mut state.g, sensors);
    let residuals = residuals::block_residuals(&problem, &state);
    if !passed {
        let (hint, fitting_moment_am2) = hint(
            &problem,
            &state,
            sensors,
            &residuals,
            &test,
            history.len() as u32,
            options,
        );
        return Err(inconsistent(&test, hint, fitting_moment_am2));
    }

    let cov = sparse_lm::covariance(&problem, &state).map_err(|source| SelfCalError::Solve {
        round: history.len() as u32,
        source,
    })?;
    let first = first.unwrap_or_else(|| state.poses.clone());
    let poses = problem
        .points
        .iter()
        .zip(&state.poses)
        .zip(&first)
        .enumerate()
        .map(|(i, ((point, ps), start))| {
            let FromFirst {
                pose,
                moved_m,
                turned_rad,
            } = FromFirst::new(ps, start);
            SelfCalPose {
                k: point.k,
                pose,
                roll_rad: point.prisms_m.map(|_| ps.angles().2),
                moved_m,
                turned_rad,
                anchored: point.prisms_m.is_some(),
                prism_chi2: residuals.prisms[i],
                covariance: cov.poses[i],
            }
        })
        .collect();
    let SolvedSensors {
        sensors: out_sensors,
        covariance,
    } = SolvedSensors::new(&problem, &state.g, &residuals, cov.g, sensors, &saturated);
    Ok(SelfCalibration {
        sensors: out_sensors,
        poses,
        covariance,
        consistency: test,
        rounds: history.len() as u32,
        iterations,
        history,
        anchors_used: problem
            .points
            .iter()
            .filter(|p| p.prisms_m.is_some())
            .count(),
        started_from_anchors,
        skipped_points: skipped,
    })
}

/// A refined pose against the first localization's: without a tachymeter
/// pose that is where the calibration started it, and the field does not
/// see the normal's sign, so the angle is the normals' up to it.
pub(super) struct FromFirst {
    pub pose: Pose,
    pub moved_m: f64,
    pub turned_rad: f64,
}

impl FromFirst {
    pub fn new(refined: &PoseState, first: &PoseState) -> Self {
        let pose = refined.pose();
        let cos = pose.normal.dot(&first.pose().normal).abs().min(1.0);
        Self {
            pose,
            moved_m: (refined.position_m - first.position_m).norm(),
            turned_rad: cos.acos(),
        }
    }
}

/// The error of a calibration that failed `test`, with what to check.
pub(super) fn inconsistent(
    test: &ConsistencyTest,
    hint: String,
    fitting_moment_am2: Option<f64>,
) -> SelfCalError {
    SelfCalError::Inconsistent {
        chi2: test.statistic,
        dof: test.dof,
        // The tail that failed: too large a χ², or too small.
        p: test.p_value.min(1.0 - test.p_value),
        hint,
        fitting_moment_am2,
    }
}

/// How the sensors' shares of a failed test are spread, for its hint (the
/// dipole's and the room-aware one's).
pub(super) struct Spread {
    /// Each sensor's share over its expectation, smallest first.
    pub sorted: Vec<f64>,
    pub median: f64,
    /// The sensor with the largest share, and that share's ratio.
    pub worst: usize,
    pub worst_ratio: f64,
    /// The whole χ² over its degrees of freedom.
    pub overall: f64,
}

impl Spread {
    pub fn new(problem: &JointProblem, residuals: &BlockResiduals, test: &ConsistencyTest) -> Self {
        let ratios: Vec<f64> = diagnosis::sensor_shares(problem, residuals)
            .iter()
            .map(diagnosis::Share::ratio)
            .collect();
        let mut sorted = ratios.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let (worst, worst_ratio) = ratios
            .iter()
            .copied()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((0, f64::NAN));
        Self {
            sorted,
            median,
            worst,
            worst_ratio,
            overall: test.statistic / test.dof.max(1.0),
        }
    }

    /// One sensor's share far above the median's (or 1×).
    pub fn stands_out(&self) -> bool {
        self.worst_ratio > diagnosis::STANDOUT * self.median.max(1.0)
    }
}

/// What to do about a failed test: a sensor that stands out (its position
/// or rotation, or its node), residuals high everywhere (the moment or σ),
/// or a loop that did not settle (more points, anchors).
fn hint(
    problem: &JointProblem,
    state: &JointState,
    sensors: &[SensorStart],
    residuals: &BlockResiduals,
    test: &ConsistencyTest,
    rounds: u32,
    options: &SelfCalOptions,
) -> (String, Option<f64>) {
    let spread = Spread::new(problem, residuals, test);
    let stands_out = spread.stands_out();
    let Spread {
        sorted,
        median,
        worst,
        worst_ratio,
        overall,
    } = spread;
    let settle = if options.anchors {
        "add calibration points spread through the room, or more anchors (references with prisms)"
    } else {
        "add calibration points spread through the room, or give 4 or more anchors (references with prisms, --anchors)"
    };
    let sensor = format!(
        "sensor {}'s residual is {worst_ratio:.1}× its expectation while the median sensor's is {median:.1}×: check its position_m and rotation_deg in rig.toml (a sensor 10 cm off its configured position looks like this) and its node",
        sensors[worst].address
    );
    if overall < 3.0 {
        // A settled fit whose residuals are a little too large: one sensor
        // stands out, or they all are (the moment scales every residual, G
        // following it, while σ stays).
        if stands_out {
            (format!("{sensor}; if they are right, {settle}"), None)
        } else {
            let c = diagnosis::moment_factor(problem, state, test.dof);
            let fits = c.map_or_else(String::new, |c| {
                format!(
                    "; with σ right, the moment that fits is {:.4} A·m² ({:.3}× the configured one)",
                    problem.moment_am2 / c,
                    1.0 / c
                )
            });
            (
                format!(
                    "the residual is {overall:.2}× what σ allows, spread over every sensor ({:.2}× to {worst_ratio:.2}×): check the TX moment (a wrong moment scales every residual while σ stays) and σ in rig.toml{fits}; if they are right, {settle}",
                    sorted[0]
                ),
                c.map(|c| problem.moment_am2 / c),
            )
        }
    } else {
        // The loop found no consistent calibration: a wrong sensor pose or
        // moment leaves none to find, and too few points leave the start
        // too far.
        let text = format!(
            "{}the residual is {overall:.0}× what σ allows after {rounds} rounds: check the TX moment and σ, and the sensors' positions and rotations in rig.toml; if they are right, {settle}",
            if stands_out {
                format!("{sensor}; ")
            } else {
                String::new()
            }
        );
        (text, None)
    }
}
