//! Self-calibration: every sensor's G and every calibration pose from the
//! field alone, without a tachymeter.
//!
//! The paper (Hehn et al. 2019, Section IV-C, eq. 36) calibrates each G
//! against the tachymeter's reference poses. With the sensors' positions
//! known (measured once, when they are mounted) and the TX moment known, the
//! field data alone determine every G and every calibration pose up to each
//! G's phase (eq. 37) and the TX roll, which the field cannot see: the joint
//! problem of [`crate::joint`] without prisms. A common scale of the
//! moment and all G would be free, but the known moment fixes it, and the
//! known field σ makes a wrong moment visible in the χ² (the residuals scale
//! with it while σ does not).
//!
//! Starting is the hard part. The nominal G of eq. (28) (with the sensor's
//! rotation, `g_start`) is 55-95 % off the true one (coupling times the coil
//! Q), the first localizations of eq. (38) with it are tens of centimetres
//! off, and a single joint solve from there does not converge. Two things
//! make it converge.
//!
//! The realness start. The nominal G of eq. (28) is real, and what the coil
//! Q amplifies (detuning on the diagonal of eq. 3, the mutual inductances
//! `jωM·C` off it) enters to first order as `G ≈ G_nom·(I + jX)` with X
//! real, up to about 2.5 in the office. The field of a real moment is real,
//! so `G·V` must be real up to each point's phase: that fixes X from the
//! voltages alone ([`realness_start`]), up to a one-parameter family
//! ([`realness_member`]) that only the geometry tells apart, so the member
//! is chosen by how well each sensor fits poses localized with the others,
//! alternating a few times. On the office captures (nominal G 55-95 %
//! off) the best member of each sensor's family is 3-10 % off the true G.
//!
//! The scale. The moment and the common scale of every G are one unknown to
//! the field (`G·V = H(m)`), so a start whose scale is off is off for every
//! sensor at once; before the loop, one common factor of the start's G is
//! fitted (`common_scale`). A moment set 1.2× too large no longer leads
//! the loop into a false minimum: it settles, and its χ² says what is wrong.
//!
//! Then the loop of [`calibrate_self`], round after round:
//! 1. localize every point with the current G: the multi-start search of
//!    `localize::solver::fit_pose_global` over the room, and a local fit from
//!    the point's previous estimate, the better kept (a point whose pose fell
//!    into a wrong basin under a poor G finds its way out once G improves);
//! 2. solve jointly with a heavy-tailed (Cauchy) loss per (sensor, point)
//!    block, so that the points still in a wrong basin hardly pull on G;
//! 3. search every point's basin again with that better G;
//! 4. polish in plain least squares (the maximum-likelihood estimate: a
//!    solve started from the truth ends at the same cost and G);
//! 5. the χ² test of the polished fit ([`crate::joint::residuals::consistency`]),
//!    two-sided (a moment too small, or σ too large, makes every residual
//!    too small): the loop stops when it passes;
//! 6. where a round leaves the χ² far from the noise and not halved from
//!    its best, a trimmed fit: G solved on the half of the points that fit
//!    best, every point localized again with it, a few times (points in a
//!    wrong basin pull G towards a G that keeps them there; the better half
//!    does not), twice per run at most.
//!
//! On the synthetic office one round is enough for 40 points on 10 seeds of
//! 10, and for 100 points on 9 of 10. Where the start leads the loop nowhere
//! near the noise, it is run again from other starts (`ATTEMPTS`): the
//! nominal G, the slower way (step 3 left out), and both once more with the
//! common scale of every G held in the robust solve and a first polish
//! ([`crate::joint::ScalePin`]). Without prisms the field alone has a way
//! out that is no solution, every G shrinking together while the poses move
//! off to where the field vanishes; from a start tens of per cent off, in a
//! room several metres across, it lowers the cost, and a run that takes it
//! ends against the walls with every G nearly zero.
//!
//! The χ² test decides success: a calibration that never passes it is
//! [`SelfCalError::Inconsistent`], with a hint of what to do (a sensor that
//! stands out; or, residuals off alike everywhere, the moment that fits the
//! noise), never a silent bad G.
//!
//! References that a capture does hold can serve as anchors
//! ([`SelfCalOptions::anchors`]): with four or more, the paper's per-sensor
//! calibration (eq. 36) at those poses starts G. Four poses barely determine
//! a G (20 equations for 17 unknowns), and in the office a sensor far from
//! them starts up to 180 % off, but the others localize every point well
//! and, given the poses, each G is a linear fit: one round was enough on 5
//! seeds of 5. With the tachymeter's geometry
//! ([`SelfCalOptions::tachymeter`]) the anchors' prisms also enter the fit
//! as observations, as in [`crate::joint`], and see their roll.
//!
//! In a room that model.md's point dipole does not describe (room.md), the
//! room-aware self-calibration ([`room`]) starts from this loop's state and
//! estimates the room's unknowns with G and the poses.
//!
//! Where the sensors carry ADC floors (`SensorStart::adc`) every field
//! residual, in the localizations and in the joint solves, is whitened by
//! `σ²I + G·diag(s²)·Gᴴ` (`localize::noise`), as in the joint calibration.

use crate::file::{CalibrationFile, ConsistencyRecord, PoseCalibration};
use crate::joint::bound::{BoundError, CalibratedBound, GCovariance};
use crate::joint::residuals::ConsistencyTest;
use crate::joint::{JointSensor, SolveError, SolveOptions, sensors_bound, sensors_file, sensors_g};
use crate::paper::SensorStart;
use localize::capture::Capture;
use localize::solver::SolverOptions;
use localize::{CMatrix3, Pose, SensorAddress};
use nalgebra::{Matrix6, Vector3};

/// The tachymeter's geometry, for anchors whose prisms enter the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrismGeometry {
    /// The prisms in the TX body frame, m.
    pub prism_offsets_m: [[f64; 3]; 3],
    /// σ of each measured prism coordinate, m.
    pub sigma_m: f64,
}

/// Settings of the self-calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelfCalOptions {
    /// The joint solves (the Cauchy one and the polish).
    pub solver: SolveOptions,
    /// The localizations of the calibration points.
    pub localize: SolverOptions,
    /// The box the multi-start localization searches; `None` is the
    /// bounding box of the sensors' positions (mounted around the room, they
    /// bound where the TX is seen well).
    pub search_box_m: Option<(Vector3<f64>, Vector3<f64>)>,
    /// c² of the Cauchy loss on each (sensor, point) block `‖f‖²` in the
    /// robust solve (a good block's is about 5).
    pub field_loss_scale: f64,
    /// Rounds of the loop at most.
    pub max_rounds: u32,
    /// The χ² test fails where either tail's p-value is below this (about
    /// twice this is the probability that a good calibration is rejected).
    /// The lower tail matters here: a moment set too small, or σ too large,
    /// makes every residual too small (G scales with the moment).
    pub significance: f64,
    /// Start G from the realness of the field (module doc) rather than
    /// from the nominal G alone, where the anchors do not start it.
    pub realness_start: bool,
    /// Use the capture's reference poses, where it has any, as anchors:
    /// with [`MIN_ANCHORS`] or more seen by every sensor they start G.
    pub anchors: bool,
    /// With anchors, their prisms as observations (and their roll seen);
    /// without it the anchors only start G.
    pub tachymeter: Option<PrismGeometry>,
    /// The room-aware self-calibration keeps a simpler set of geometry
    /// unknowns where its likelihood-ratio test passes at this level
    /// (`crate::joint::GeometrySelection`); 0 keeps every unknown.
    pub room_model_test_probability: f64,
}

impl Default for SelfCalOptions {
    fn default() -> Self {
        Self {
            solver: SolveOptions::default(),
            localize: SolverOptions::default(),
            search_box_m: None,
            field_loss_scale: 25.0,
            max_rounds: 12,
            significance: 1e-3,
            realness_start: true,
            anchors: false,
            tachymeter: None,
            room_model_test_probability: 0.01,
        }
    }
}

/// The anchors needed for the paper's calibration at them to start G
/// (4 points × 5 real equations each, after the phase, for 17 unknowns).
pub const MIN_ANCHORS: usize = 4;

/// A calibration pose after the self-calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelfCalPose {
    pub k: u32,
    pub pose: Pose,
    /// The roll ρ of `R_TX = Rz(φ)·Ry(θ)·Rz(ρ)`: seen only by an anchor's
    /// prisms, `None` for every other point.
    pub roll_rad: Option<f64>,
    /// Distance from the first localization (with the nominal G), m: how far
    /// the calibration moved the point.
    pub moved_m: f64,
    /// Angle between the first localization's normal and this one (up to
    /// the sign of the normal, which the field does not see).
    pub turned_rad: f64,
    /// The point's prisms took part in the fit.
    pub anchored: bool,
    /// The prisms' `Σ ‖r + R b_i − p_i‖²/σ_p²` of an anchor.
    pub prism_chi2: Option<f64>,
    /// Covariance in the local coordinates `(r, δ)`, `R = R̂·exp([δ]×)`;
    /// row and column 5 (the roll) are zero where no prisms see it.
    pub covariance: Matrix6<f64>,
}

/// One round of the loop, for the record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoundReport {
    pub round: u32,
    /// The largest distance a point moved in this round's re-localization
    /// (from its previous estimate; 0 in the first round), m.
    pub relocalized_max_m: f64,
    /// Points whose multi-start localization beat the local fit from the
    /// previous estimate.
    pub restarted: usize,
    /// The χ² test after the polish.
    pub consistency: ConsistencyTest,
    /// Levenberg-Marquardt iterations of the round's two solves.
    pub iterations: u32,
}

/// The result of [`calibrate_self`]: it passed the χ² test.
#[derive(Debug, Clone, PartialEq)]
pub struct SelfCalibration {
    /// `points` and `residual` as the joint calibration reports them;
    /// `covariance` in the gauge `Im tr(G_startᴴ G) = 0`.
    pub sensors: Vec<JointSensor>,
    pub poses: Vec<SelfCalPose>,
    /// Of all G, sensor after sensor as in `sensors`.
    pub covariance: GCovariance,
    pub consistency: ConsistencyTest,
    pub rounds: u32,
    /// Levenberg-Marquardt iterations over all joint solves.
    pub iterations: u32,
    pub history: Vec<RoundReport>,
    /// Points whose prisms were used.
    pub anchors_used: usize,
    /// G started from the paper's calibration at the anchors (else nominal).
    pub started_from_anchors: bool,
    /// Points left out: fewer than two sensors without a saturated coil.
    pub skipped_points: Vec<u32>,
}

/// Why a self-calibration failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SelfCalError {
    #[error("σ must be positive and finite: field σ = {0} A/m")]
    BadSigma(f64),
    #[error("the TX moment must be positive and finite: {0} A·m²")]
    BadMoment(f64),
    #[error("the tachymeter σ must be positive and finite: {0} m")]
    BadPrismSigma(f64),
    #[error("the prism offsets {0:?} are collinear: they do not determine the TX rotation")]
    CollinearPrisms([[f64; 3]; 3]),
    #[error("point k={k}: sensor {address} is in the capture but not in the configuration")]
    UnknownSensor { k: u32, address: SensorAddress },
    #[error(
        "sensor {address}: only {points} usable calibration points (no saturated coil, at least one other sensor); its G has 17 real unknowns and needs at least 6"
    )]
    TooFewPoints {
        address: SensorAddress,
        points: usize,
    },
    #[error(
        "the room's terms: {rotations} sensor rotations for {sensors} sensors, survey σ {survey_sigma_m} m, coil-offset σ {offset_sigma_m} m (both must be positive)"
    )]
    BadRoom {
        rotations: usize,
        sensors: usize,
        survey_sigma_m: f64,
        offset_sigma_m: f64,
    },
    #[error("joint solve in round {round}")]
    Solve { round: u32, source: SolveError },
    #[error(
        "the self-calibration is inconsistent with the noise: χ² = {chi2:.0} for {dof:.0} degrees of freedom (p = {p:.1e}, the nearer tail); {hint}"
    )]
    Inconsistent {
        chi2: f64,
        dof: f64,
        p: f64,
        hint: String,
        /// Where every sensor's residual is off alike: the TX moment that
        /// would fit the noise if σ is right, A·m² (also in the hint).
        fitting_moment_am2: Option<f64>,
    },
}

impl SelfCalibration {
    pub fn g(&self) -> Vec<CMatrix3> {
        sensors_g(&self.sensors)
    }

    /// The bound at `pose` including this calibration's uncertainty, for a
    /// localization with all its sensors weighted by σ alone (for the ADC
    /// floors, [`crate::joint::bound_with_calibration`] with whitened
    /// [`crate::joint::BoundSensor`]s).
    pub fn bound(
        &self,
        pose: &Pose,
        moment_am2: f64,
        sigma_a_per_m: f64,
    ) -> Result<CalibratedBound, BoundError> {
        sensors_bound(
            &self.sensors,
            &self.covariance,
            pose,
            moment_am2,
            sigma_a_per_m,
        )
    }

    /// The calibration file (method `self`) with the refined poses, the G
    /// covariance and the χ² test. In the `[[pose]]` tables `moved_m` and
    /// `turned_rad` are from the first localization (there is no tachymeter
    /// pose), `prisms_used` marks the anchors, `roll_rad` is 0 and
    /// `prism_chi2` 0 where no prisms were used.
    pub fn to_file(&self) -> CalibrationFile {
        let mut file = sensors_file("self", &self.sensors, &self.covariance);
        file.poses = self
            .poses
            .iter()
            .map(|p| PoseCalibration {
                k: p.k,
                position_m: p.pose.position_m.into(),
                elevation_rad: p.pose.elevation_rad(),
                azimuth_rad: p.pose.azimuth_rad(),
                roll_rad: p.roll_rad.unwrap_or(0.0),
                moved_m: p.moved_m,
                turned_rad: p.turned_rad,
                prisms_used: p.anchored,
                prism_chi2: p.prism_chi2.unwrap_or(0.0),
            })
            .collect();
        file.consistency = Some(consistency_record(&self.consistency, self.rounds));
        file
    }
}

/// The file's record of a self-calibration's χ² test after `rounds` (the
/// test passed: no verdict), for the dipole and the room-aware one alike;
/// the joint calibration's (no rounds) adds its diagnosis' verdict.
pub(crate) fn consistency_record(test: &ConsistencyTest, rounds: u32) -> ConsistencyRecord {
    ConsistencyRecord {
        statistic: test.statistic,
        dof: test.dof,
        p_value: test.p_value,
        rounds,
        verdict: None,
    }
}

/// The self-calibration of every sensor of `capture` from its field data,
/// the sensors' known positions (and rotations, through `g_start`), the TX
/// `moment_am2` and the field σ; reference poses only as optional anchors.
pub fn calibrate_self(
    capture: &Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    options: &SelfCalOptions,
) -> Result<SelfCalibration, SelfCalError> {
    let mut failed: Option<SelfCalError> = None;
    for (i, &(how, pin)) in ATTEMPTS.iter().enumerate() {
        // One run of the loop from one start.
        let result = start::begin(capture, sensors, moment_am2, sigma_a_per_m, options, how)
            .and_then(|mut begun| {
                let rounds = rounds::run(&mut begun, options, how, pin)?;
                verdict::conclude(begun, rounds, sensors, options)
            });
        let error = match result {
            Ok(cal) => return Ok(cal),
            Err(e) => e,
        };
        // A settled fit (χ² within a few times its degrees of freedom: a
        // model error of a few per cent, a wrong moment or σ) is no false
        // minimum that another start would leave; the first attempt's
        // input errors (no points, bad σ) do not depend on the start.
        let retry = match &error {
            SelfCalError::Inconsistent { chi2, dof, .. } => *chi2 > 10.0 * dof,
            SelfCalError::Solve { .. } => true,
            _ => false,
        };
        keep_closer(&mut failed, error);
        if !retry || i + 1 == ATTEMPTS.len() {
            break;
        }
    }
    Err(failed.expect("one attempt at least"))
}

/// Of the attempts that failed, keeps in `failed` the one that settled
/// closest to the noise: it says best what is wrong (a wrong moment leaves
/// a settled fit with every residual a little too large).
fn keep_closer(failed: &mut Option<SelfCalError>, error: SelfCalError) {
    let closer = match (&error, &*failed) {
        (_, None) => true,
        (
            SelfCalError::Inconsistent { chi2: c, .. },
            Some(SelfCalError::Inconsistent { chi2: best, .. }),
        ) => c < best,
        (SelfCalError::Inconsistent { .. }, Some(_)) => true,
        _ => false,
    };
    if closer {
        *failed = Some(error);
    }
}

/// The starts tried in turn until one passes the χ² test, each with or
/// without the common scale held in its robust solves
/// ([`crate::joint::ScalePin`]). The preferred start (anchors or realness)
/// picks one member of a family per sensor, and the anchors' start is only
/// as good as a few tachymeter poses; from a start tens of per cent off the
/// loop can end in a minimum far from the noise (a χ² many times its
/// degrees of freedom), and which start avoids that varies from room to
/// room: on 100 random rooms (`tests/rooms.rs`) the first two ended there
/// in 11, all four in 7 (before the trimmed fit of the rounds).
const ATTEMPTS: [(Start, bool); 4] = [
    (Start::Preferred, false),
    (Start::Nominal, false),
    (Start::Preferred, true),
    (Start::Nominal, true),
];

/// Where G starts, and how the loop goes from there.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Start {
    /// The anchors' where the options allow it and there are enough, else
    /// the realness start where the options allow it, else the nominal G;
    /// every round searches every point's basin again between its robust
    /// solve and its polish, which saves a round where the start is good.
    Preferred,
    /// The nominal G, and the basins searched once a round only: from a
    /// start that did not settle, the search between the solves can lock
    /// points into basins that a still poor G favours (seed 4 of 100
    /// synthetic points), which the slower way avoids.
    Nominal,
}

/// Of the error of a wrong moment, its χ², degrees of freedom and p-value
/// and the moment its hint names as the one that fits; panics where the
/// error is another or the hint does not name that moment as the error
/// reports it. The phasor-level and the realistic tests each hold these
/// against their own tolerances.
#[cfg(any(test, feature = "test-support"))]
pub fn moment_named(err: &SelfCalError) -> (f64, f64, f64, f64) {
    let SelfCalError::Inconsistent {
        chi2,
        dof,
        p,
        hint,
        fitting_moment_am2,
    } = err
    else {
        panic!("{err}");
    };
    assert!(hint.contains("TX moment"), "{hint}");
    let fits = fitting_moment_am2.expect(hint);
    assert!(
        hint.contains(&format!("the moment that fits is {fits:.4} A·m²")),
        "{hint}"
    );
    (*chi2, *dof, *p, fits)
}

pub mod room;
mod rounds;
mod start;
mod verdict;

pub use start::{realness_member, realness_start};

#[cfg(test)]
mod tests;
