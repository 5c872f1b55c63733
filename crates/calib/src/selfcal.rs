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
//!    too small): the loop stops when it passes.
//!
//! On the synthetic office one round is enough for 40 points on 10 seeds of
//! 10, and for 100 points on 9 of 10. Where the start leads the loop nowhere
//! near the noise, it is run once more from the nominal G, the slower way
//! (step 3 left out).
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
//! Where the sensors carry ADC floors (`SensorStart::adc`) every field
//! residual, in the localizations and in the joint solves, is whitened by
//! `σ²I + G·diag(s²)·Gᴴ` (`localize::noise`), as in the joint calibration.

use crate::file::{CalibrationFile, ConsistencyRecord, PoseCalibration};
use crate::joint::bound::{BoundError, BoundSensor, CalibratedBound, GCovariance};
use crate::joint::residuals::{self, BlockResiduals, ConsistencyTest};
use crate::joint::sparse_lm;
use crate::joint::{
    FieldReading, JointProblem, JointSensor, JointState, Loss, PointData, PoseState, SolveError,
    SolveOptions, SolvedSensors, bound_with_calibration, in_reported_gauge, sensors_file,
};
use crate::paper::{CalibrationPoint, PaperOptions, SensorStart, calibrate_sensor};
use localize::capture::{Capture, CaptureRecord};
use localize::prisms::fit_reference;
use localize::rotation::tx_body_rotation;
use localize::solver::{Fit, FitProblem, Observation, SolverOptions, fit_pose, fit_pose_global};
use localize::{CMatrix3, CVector3, Complex64, Pose, SensorAddress};
use nalgebra::{Matrix3, Matrix6, UnitQuaternion, Vector3};

/// The tachymeter's geometry, for anchors whose prisms enter the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tachymeter {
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
    pub tachymeter: Option<Tachymeter>,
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
    #[error("joint solve in round {round}: {source}")]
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
        self.sensors.iter().map(|s| s.g).collect()
    }

    /// The bound at `pose` including this calibration's uncertainty, for a
    /// localization with all its sensors weighted by σ alone (for the ADC
    /// floors, [`bound_with_calibration`] with whitened [`BoundSensor`]s).
    pub fn bound(
        &self,
        pose: &Pose,
        moment_am2: f64,
        sigma_a_per_m: f64,
    ) -> Result<CalibratedBound, BoundError> {
        let sensors: Vec<BoundSensor> = self.sensors.iter().map(BoundSensor::from).collect();
        bound_with_calibration(&sensors, &self.covariance, pose, moment_am2, sigma_a_per_m)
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
        file.consistency = Some(ConsistencyRecord {
            statistic: self.consistency.statistic,
            dof: self.consistency.dof,
            p_value: self.consistency.p_value,
            rounds: self.rounds,
        });
        file
    }
}

/// What the loop works on, read from the capture.
struct Points {
    problem: JointProblem,
    /// Per point, the anchor's start (its reference), where it has one and
    /// anchors are on.
    anchors: Vec<Option<PoseState>>,
    saturated: Vec<usize>,
    skipped: Vec<u32>,
}

fn read_points(
    capture: &Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    options: &SelfCalOptions,
) -> Result<Points, SelfCalError> {
    let offsets = options
        .tachymeter
        .map(|t| t.prism_offsets_m.map(Vector3::from));
    let mut points = Vec::new();
    let mut anchors = Vec::new();
    let mut saturated = vec![0usize; sensors.len()];
    let mut skipped = Vec::new();
    for record in &capture.records {
        if let Some(r) = record
            .sensors
            .iter()
            .find(|r| !sensors.iter().any(|s| s.address == r.address))
        {
            return Err(SelfCalError::UnknownSensor {
                k: record.k,
                address: r.address,
            });
        }
        let mut readings = Vec::with_capacity(sensors.len());
        for (i, s) in sensors.iter().enumerate() {
            let Some(reading) = record.reading(s.address) else {
                continue;
            };
            // G mixes all three coils: one saturated coil spoils the sensor.
            if reading.any_saturated() {
                saturated[i] += 1;
                continue;
            }
            readings.push(FieldReading {
                sensor: i,
                v_rx: reading.v_rx(),
                floor_v: s
                    .adc
                    .map_or_else(Vector3::zeros, |a| a.floor_v(&reading.path)),
            });
        }
        let (anchor, prisms) = anchor_of(record, options, offsets.as_ref());
        if prisms.is_none() && readings.len() < 2 {
            // Two sensors give 12 real equations for 5 + 2 unknowns; fewer
            // and no prisms leave the pose undetermined.
            skipped.push(record.k);
            continue;
        }
        points.push(PointData {
            k: record.k,
            readings,
            prisms_m: prisms,
        });
        anchors.push(anchor);
    }
    for (i, s) in sensors.iter().enumerate() {
        let n = points
            .iter()
            .filter(|p| p.readings.iter().any(|r| r.sensor == i))
            .count();
        if n < 6 {
            return Err(SelfCalError::TooFewPoints {
                address: s.address,
                points: n,
            });
        }
    }
    let problem = JointProblem {
        sensors_m: sensors.iter().map(|s| s.position_m).collect(),
        gauge: sensors.iter().map(|s| s.g_start).collect(),
        points,
        moment_am2,
        sigma_a_per_m,
        prism_offsets_m: offsets.unwrap_or([Vector3::zeros(); 3]),
        prism_sigma_m: options.tachymeter.map_or(1.0, |t| t.sigma_m),
        field_loss: Loss::Squared,
        prism_loss: Loss::Squared,
    };
    Ok(Points {
        problem,
        anchors,
        saturated,
        skipped,
    })
}

/// A record's anchor: its reference pose (the prisms' rigid fit, with the
/// roll, where the tachymeter's geometry is known) and the prisms to fit.
fn anchor_of(
    record: &CaptureRecord,
    options: &SelfCalOptions,
    offsets: Option<&[Vector3<f64>; 3]>,
) -> (Option<PoseState>, Option<[Vector3<f64>; 3]>) {
    let Some(reference) = record.reference.as_ref().filter(|_| options.anchors) else {
        return (None, None);
    };
    let prisms = reference.prisms_m.map(Vector3::from);
    if let Some(fit) = offsets.and_then(|o| fit_reference(o, &prisms)) {
        return (
            Some(PoseState {
                position_m: fit.pose.position_m,
                rotation: UnitQuaternion::from_rotation_matrix(&fit.rotation),
            }),
            Some(prisms),
        );
    }
    (Some(pose_state(&reference.pose(), 0.0)), None)
}

fn pose_state(pose: &Pose, roll_rad: f64) -> PoseState {
    PoseState {
        position_m: pose.position_m,
        rotation: UnitQuaternion::from_rotation_matrix(&tx_body_rotation(
            pose.elevation_rad(),
            pose.azimuth_rad(),
            roll_rad,
        )),
    }
}

/// The field estimates `G·V` of one point, whitened where there are floors.
fn observations(problem: &JointProblem, point: &PointData, g: &[CMatrix3]) -> Vec<Observation> {
    point
        .readings
        .iter()
        .map(|r| {
            let g = &g[r.sensor];
            Observation {
                position_m: problem.sensors_m[r.sensor],
                field: g * r.v_rx,
                whitening: (r.floor_v != Vector3::zeros())
                    .then(|| residuals::whitening(g, problem.sigma_a_per_m, &r.floor_v)),
            }
        })
        .collect()
}

/// Step 1 of a round: every point without prisms localized with `g`, the
/// better of a multi-start search and a local fit from `previous`.
/// Returns the largest move and how many points restarted.
fn relocalize(
    problem: &JointProblem,
    g: &[CMatrix3],
    poses: &mut [PoseState],
    previous: Option<&[PoseState]>,
    box_m: &(Vector3<f64>, Vector3<f64>),
    options: &SolverOptions,
) -> (f64, usize) {
    let mut moved_max: f64 = 0.0;
    let mut restarted = 0;
    for (i, point) in problem.points.iter().enumerate() {
        if point.prisms_m.is_some() {
            // The prisms pin an anchor; the joint solve moves it.
            continue;
        }
        let obs = observations(problem, point, g);
        let fit_problem = FitProblem {
            observations: &obs,
            moment_am2: problem.moment_am2,
            sigma_a_per_m: problem.sigma_a_per_m,
        };
        let global = fit_pose_global(&fit_problem, &box_m.0, &box_m.1, options);
        let local: Option<Fit> = previous.map(|p| fit_pose(&fit_problem, &p[i].pose(), options));
        let best = match local {
            // The multi-start search found another, better basin; both
            // searches end a hair apart in the same one, which is no restart.
            Some(l)
                if global.cost < l.cost * (1.0 - 1e-6)
                    && (global.pose.position_m - l.pose.position_m).norm() > 1e-3 =>
            {
                restarted += 1;
                global
            }
            Some(l) => l,
            None => global,
        };
        if let Some(p) = previous {
            moved_max = moved_max.max((best.pose.position_m - p[i].position_m).norm());
        }
        poses[i] = pose_state(&best.pose, 0.0);
    }
    (moved_max, restarted)
}

/// A joint solve that survives points running away: with G still far off,
/// the field of a point can fit worse than no field at all, and a point then
/// moves off to where its field vanishes until its normal block is singular.
/// Such a point is taken out and the solve goes on with the others; its
/// index is returned so that it can be re-localized with the better G.
fn solve_tolerant(
    problem: &JointProblem,
    state: &mut JointState,
    options: &SolveOptions,
    round: u32,
) -> Result<(u32, Vec<usize>), SelfCalError> {
    let mut keep: Vec<usize> = (0..problem.points.len()).collect();
    let mut dropped = Vec::new();
    loop {
        let sub = JointProblem {
            points: keep.iter().map(|&i| problem.points[i].clone()).collect(),
            ..problem.clone()
        };
        let mut sub_state = JointState {
            g: state.g.clone(),
            poses: keep.iter().map(|&i| state.poses[i]).collect(),
        };
        let result = sparse_lm::solve(&sub, &mut sub_state, options);
        // The state the solve reached, also when it stopped on an error.
        state.g = sub_state.g;
        for (&i, p) in keep.iter().zip(sub_state.poses) {
            state.poses[i] = p;
        }
        match result {
            Ok(report) => return Ok((report.iterations, dropped)),
            // Give up on a solve that loses more than a quarter of its points:
            // that is no longer a few runaways.
            Err(SolveError::SingularPose { k })
                if 4 * (dropped.len() + 1) < problem.points.len() =>
            {
                let at = keep.iter().position(|&i| problem.points[i].k == k).ok_or(
                    SelfCalError::Solve {
                        round,
                        source: SolveError::SingularPose { k },
                    },
                )?;
                dropped.push(keep.remove(at));
            }
            Err(source) => return Err(SelfCalError::Solve { round, source }),
        }
    }
}

/// Re-localize the points in `which` (runaways, or outside the box) with
/// `g` by the multi-start search alone.
fn restart_points(
    problem: &JointProblem,
    g: &[CMatrix3],
    poses: &mut [PoseState],
    which: &[usize],
    box_m: &(Vector3<f64>, Vector3<f64>),
    options: &SolverOptions,
) {
    for &i in which {
        let obs = observations(problem, &problem.points[i], g);
        let fit_problem = FitProblem {
            observations: &obs,
            moment_am2: problem.moment_am2,
            sigma_a_per_m: problem.sigma_a_per_m,
        };
        let fit = fit_pose_global(&fit_problem, &box_m.0, &box_m.1, options);
        poses[i] = pose_state(&fit.pose, 0.0);
    }
}

/// The points (without prisms) whose pose is not finite or left the box by
/// more than a metre.
fn outside(
    problem: &JointProblem,
    poses: &[PoseState],
    box_m: &(Vector3<f64>, Vector3<f64>),
) -> Vec<usize> {
    let margin = Vector3::repeat(1.0);
    let (lo, hi) = (box_m.0 - margin, box_m.1 + margin);
    problem
        .points
        .iter()
        .zip(poses)
        .enumerate()
        .filter(|(_, (p, s))| {
            let r = s.position_m;
            p.prisms_m.is_none()
                && !(r.iter().all(|x| x.is_finite())
                    && (0..3).all(|i| r[i] >= lo[i] && r[i] <= hi[i]))
        })
        .map(|(i, _)| i)
        .collect()
}

/// The realness start of one sensor: `X` real with `G_nom·(I + jX)·V_k`
/// real up to a phase at every point, by alternating between each point's
/// phase (given X, the α that makes `(I + jX)V e^{−jα}` most nearly real)
/// and X (given the phases, linear least squares), each point's voltages
/// normalised so that every point counts alike. `None` when the points do
/// not determine X.
pub fn realness_start(v_rx: &[CVector3], steps: u32) -> Option<Matrix3<f64>> {
    let units: Vec<CVector3> = v_rx
        .iter()
        .filter(|v| v.norm() > 0.0)
        .map(|v| v / Complex64::new(v.norm(), 0.0))
        .collect();
    if units.len() < 4 {
        return None;
    }
    let j = Complex64::new(0.0, 1.0);
    let mut x = Matrix3::<f64>::zeros();
    for _ in 0..steps {
        let d = CMatrix3::identity() + x.map(|e| j * e);
        let (mut qp, mut pp) = (Matrix3::<f64>::zeros(), Matrix3::<f64>::zeros());
        for v in &units {
            let w = d * v;
            let a = w.map(|z| z.im);
            let b = w.map(|z| z.re);
            // min over α of ‖a cos α − b sin α‖²: the smaller eigenvector of
            // [[a·a, −a·b], [−a·b, b·b]].
            let (aa, ab, bb) = (a.dot(&a), a.dot(&b), b.dot(&b));
            let alpha = 0.5 * (-2.0 * ab).atan2(aa - bb) + std::f64::consts::FRAC_PI_2;
            let u = v * Complex64::from_polar(1.0, -alpha);
            let (p, q) = (u.map(|z| z.re), u.map(|z| z.im));
            qp += q * p.transpose();
            pp += p * p.transpose();
        }
        let next = -(qp * pp.try_inverse()?);
        let change = (next - x).norm();
        x = next;
        if change < 1e-10 {
            break;
        }
    }
    x.iter().all(|e| e.is_finite()).then_some(x)
}

/// The member `φ` of the family that realness leaves (`t = tan φ`):
/// `I + jX_t` with `X_t = (I − tX)⁻¹(X + tI)`, as real up to a phase as
/// `I + jX` (it is `(I − tX)⁻¹·(1 + jt)·(I + jX)`: a real matrix on the left,
/// a complex scalar), but a different real distortion of the field, which
/// only the geometry tells apart.
pub fn realness_member(x: &Matrix3<f64>, phi: f64) -> Option<Matrix3<f64>> {
    let (s, c) = phi.sin_cos();
    (Matrix3::identity() * c - x * s)
        .try_inverse()
        .map(|m| m * (x * c + Matrix3::identity() * s))
}

/// Members of the family tried per sensor.
const MEMBERS: usize = 36;

/// `G_nom·(I + jX)`.
fn with_imaginary(g_nom: &CMatrix3, x: &Matrix3<f64>) -> CMatrix3 {
    g_nom * (CMatrix3::identity() + x.map(|e| Complex64::new(0.0, e)))
}

/// The start of G from the field alone (module doc): per sensor the
/// realness X, then the member of its family that fits the geometry best,
/// alternating with a localization of every point, a few times. Sensors
/// whose nominal G is not real, or whose points do not determine X, keep
/// the nominal G.
fn realness_g(
    problem: &JointProblem,
    start: &[PoseState],
    sensors: &[SensorStart],
    box_m: &(Vector3<f64>, Vector3<f64>),
    options: &SolverOptions,
) -> Vec<CMatrix3> {
    let xs: Vec<Option<Matrix3<f64>>> = sensors
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let g = s.g_start;
            let real = g.iter().all(|z| z.im.abs() <= 1e-9 * g.norm());
            let v: Vec<CVector3> = problem
                .points
                .iter()
                .filter_map(|p| p.readings.iter().find(|r| r.sensor == i).map(|r| r.v_rx))
                .collect();
            real.then(|| realness_start(&v, 200)).flatten()
        })
        .collect();
    // First the member closest to the nominal (the smallest ‖X_t‖).
    let mut phis: Vec<f64> = xs
        .iter()
        .map(|x| {
            let Some(x) = x else { return 0.0 };
            let grid = (0..4 * MEMBERS).map(|i| {
                -std::f64::consts::FRAC_PI_2
                    + std::f64::consts::PI * (i as f64 + 0.5) / (4 * MEMBERS) as f64
            });
            grid.min_by(|a, b| {
                let n = |p: f64| realness_member(x, p).map_or(f64::INFINITY, |m| m.norm());
                n(*a).total_cmp(&n(*b))
            })
            .unwrap_or(0.0)
        })
        .collect();
    let g_of = |phis: &[f64]| -> Vec<CMatrix3> {
        sensors
            .iter()
            .zip(&xs)
            .zip(phis)
            .map(
                |((s, x), &phi)| match x.and_then(|x| realness_member(&x, phi)) {
                    Some(xt) => with_imaginary(&s.g_start, &xt),
                    None => s.g_start,
                },
            )
            .collect()
    };
    // The anchors with prisms keep their start; the others are localized.
    let mut poses = start.to_vec();
    for _ in 0..4 {
        let g = g_of(&phis);
        relocalize(problem, &g, &mut poses, None, box_m, options);
        let mut changed = false;
        for (i, x) in xs.iter().enumerate() {
            let Some(x) = x else { continue };
            let fields: Vec<(Vector3<f64>, CVector3)> = problem
                .points
                .iter()
                .zip(&poses)
                .filter_map(|(p, ps)| {
                    let r = p.readings.iter().find(|r| r.sensor == i)?;
                    let h = localize::dipole::field(
                        &problem.sensors_m[i],
                        &ps.pose(),
                        problem.moment_am2,
                    );
                    Some((h, r.v_rx))
                })
                .collect();
            // The sensor's misfit at these poses with the best common real
            // scale (a member carries a scale of its own): Σ‖H‖² −
            // (Σ|Hᵀz|)²/Σ‖z‖², relative to Σ‖H‖².
            let misfit = |phi: f64| {
                let Some(xt) = realness_member(x, phi) else {
                    return f64::INFINITY;
                };
                let g = with_imaginary(&sensors[i].g_start, &xt);
                let (mut hh, mut hz, mut zz) = (0.0, 0.0, 0.0);
                for (h, v) in &fields {
                    let z = g * v;
                    hh += h.norm_squared();
                    hz += h.map(|e| Complex64::new(e, 0.0)).dotc(&z).norm();
                    zz += z.norm_squared();
                }
                1.0 - hz * hz / (zz * hh).max(f64::MIN_POSITIVE)
            };
            let best = (0..MEMBERS)
                .map(|m| {
                    -std::f64::consts::FRAC_PI_2
                        + std::f64::consts::PI * (m as f64 + 0.5) / MEMBERS as f64
                })
                .chain([phis[i]])
                .min_by(|a, b| misfit(*a).total_cmp(&misfit(*b)))
                .unwrap_or(phis[i]);
            if (best - phis[i]).abs() > 1e-12 {
                changed = true;
                phis[i] = best;
            }
        }
        if !changed {
            break;
        }
    }
    g_of(&phis)
}

/// The common scale of every G that fits the field best, poses localized
/// (from `poses`) at each trial scale. The moment and the common scale of
/// the G are one unknown to the field (`G·V = H(m)` is linear in both), so
/// a start whose scale is off is a start off for every sensor at once, and
/// one the loop does not always recover from (a moment set 1.2× too large
/// led it to a false minimum): the scale is a one-dimensional fit, done
/// once, before the loop. Golden section on `ln c` over `[½, 2]`.
fn common_scale(
    problem: &JointProblem,
    g: &[CMatrix3],
    poses: &[PoseState],
    options: &SolverOptions,
) -> f64 {
    let cost = |ln_c: f64| -> f64 {
        let scaled: Vec<CMatrix3> = g
            .iter()
            .map(|g| g * Complex64::new(ln_c.exp(), 0.0))
            .collect();
        problem
            .points
            .iter()
            .zip(poses)
            .map(|(point, pose)| {
                let obs = observations(problem, point, &scaled);
                let fit_problem = FitProblem {
                    observations: &obs,
                    moment_am2: problem.moment_am2,
                    sigma_a_per_m: problem.sigma_a_per_m,
                };
                fit_pose(&fit_problem, &pose.pose(), options).cost
            })
            .sum::<f64>()
            // The residuals scale with G where the geometry lets the poses
            // follow (further off, the field weaker): per unit of scale,
            // what is left is the geometry's misfit, which a shrinking G
            // does not lower.
            / (2.0 * ln_c).exp()
    };
    let ratio = 0.5 * (5f64.sqrt() - 1.0);
    let (mut a, mut b) = (-std::f64::consts::LN_2, std::f64::consts::LN_2);
    let (mut x1, mut x2) = (b - ratio * (b - a), a + ratio * (b - a));
    let (mut f1, mut f2) = (cost(x1), cost(x2));
    for _ in 0..20 {
        if f1 <= f2 {
            b = x2;
            (x2, f2) = (x1, f1);
            x1 = b - ratio * (b - a);
            f1 = cost(x1);
        } else {
            a = x1;
            (x1, f1) = (x2, f2);
            x2 = a + ratio * (b - a);
            f2 = cost(x2);
        }
    }
    (0.5 * (a + b)).exp()
}

/// G from the paper's calibration (eq. 36) at the anchors' poses, for the
/// sensors that see at least [`MIN_ANCHORS`] of them; `None` otherwise.
fn g_from_anchors(
    problem: &JointProblem,
    anchors: &[Option<PoseState>],
    sensors: &[SensorStart],
) -> Option<Vec<CMatrix3>> {
    sensors
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let points: Vec<CalibrationPoint> = problem
                .points
                .iter()
                .zip(anchors)
                .filter_map(|(p, a)| {
                    let a = a.as_ref()?;
                    let r = p.readings.iter().find(|r| r.sensor == i)?;
                    Some(CalibrationPoint {
                        k: p.k,
                        h: localize::dipole::field(&s.position_m, &a.pose(), problem.moment_am2),
                        v_rx: r.v_rx,
                        floor_v: r.floor_v,
                    })
                })
                .collect();
            (points.len() >= MIN_ANCHORS).then(|| {
                calibrate_sensor(
                    &points,
                    &s.g_start,
                    problem.sigma_a_per_m,
                    &PaperOptions::default(),
                )
                .g
            })
        })
        .collect()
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
    let first = calibrate_self_once(
        capture,
        sensors,
        moment_am2,
        sigma_a_per_m,
        options,
        Start::Preferred,
    );
    // The realness start picks one member of a family per sensor (and the
    // anchors' start is only as good as a few tachymeter poses); where that
    // start leads the loop into a minimum far from the noise (a χ² many
    // times its degrees of freedom: it did not settle, as opposed to a model
    // error of a few per cent), start once more from the nominal G alone.
    match &first {
        Err(SelfCalError::Inconsistent { chi2, dof, .. })
            if (options.realness_start || options.anchors) && *chi2 > 10.0 * dof =>
        {
            match calibrate_self_once(
                capture,
                sensors,
                moment_am2,
                sigma_a_per_m,
                options,
                Start::Nominal,
            ) {
                Ok(cal) => Ok(cal),
                // Both failed: the one that settled closer to the noise says
                // better what is wrong (a wrong moment leaves a settled fit
                // with every residual a little too large).
                Err(retry @ SelfCalError::Inconsistent { chi2: c, .. }) if c < *chi2 => Err(retry),
                Err(_) => first,
            }
        }
        _ => first,
    }
}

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

/// One run of the loop from one start: [`calibrate_self`] without the retry.
fn calibrate_self_once(
    capture: &Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    options: &SelfCalOptions,
    how: Start,
) -> Result<SelfCalibration, SelfCalError> {
    let good = |x: f64| x.is_finite() && x > 0.0;
    if !good(sigma_a_per_m) {
        return Err(SelfCalError::BadSigma(sigma_a_per_m));
    }
    if !good(moment_am2) {
        return Err(SelfCalError::BadMoment(moment_am2));
    }
    if let Some(t) = &options.tachymeter {
        if !good(t.sigma_m) {
            return Err(SelfCalError::BadPrismSigma(t.sigma_m));
        }
        let o = t.prism_offsets_m.map(Vector3::from);
        if fit_reference(&o, &o).is_none() {
            return Err(SelfCalError::CollinearPrisms(t.prism_offsets_m));
        }
    }
    let Points {
        mut problem,
        anchors,
        saturated,
        skipped,
    } = read_points(capture, sensors, moment_am2, sigma_a_per_m, options)?;
    let box_m = options.search_box_m.unwrap_or_else(|| {
        let first = sensors[0].position_m;
        sensors.iter().fold((first, first), |(lo, hi), s| {
            (lo.inf(&s.position_m), hi.sup(&s.position_m))
        })
    });

    // The poses stay in the room (with a margin for points near a wall):
    // see `SolveOptions::position_bounds_m`.
    let margin = Vector3::repeat(0.5);
    let solver = SolveOptions {
        position_bounds_m: options
            .solver
            .position_bounds_m
            .or(Some((box_m.0 - margin, box_m.1 + margin))),
        ..options.solver
    };
    // Four anchors or more seen by every sensor start G by the paper's
    // calibration at their poses (module doc). Else the realness start,
    // which needs no reference.
    let anchor_g = (options.anchors && how == Start::Preferred)
        .then(|| g_from_anchors(&problem, &anchors, sensors))
        .flatten();
    let started_from_anchors = anchor_g.is_some();
    let start: Vec<PoseState> = anchors
        .iter()
        .map(|a| a.unwrap_or(pose_state(&Pose::new(box_m.0, Vector3::z()), 0.0)))
        .collect();
    let mut state = JointState {
        g: anchor_g.unwrap_or_else(|| {
            if options.realness_start && how == Start::Preferred {
                realness_g(&problem, &start, sensors, &box_m, &options.localize)
            } else {
                sensors.iter().map(|s| s.g_start).collect()
            }
        }),
        poses: start,
    };
    let mut first_poses: Option<Vec<PoseState>> = None;
    if !started_from_anchors {
        relocalize(
            &problem,
            &state.g,
            &mut state.poses,
            None,
            &box_m,
            &options.localize,
        );
        let c = common_scale(&problem, &state.g, &state.poses, &options.localize);
        for g in &mut state.g {
            *g *= Complex64::new(c, 0.0);
        }
        first_poses = Some(state.poses.clone());
    }

    let mut history = Vec::new();
    let mut iterations = 0;
    let mut first: Option<Vec<PoseState>> = None;
    let mut previous: Option<Vec<PoseState>> = first_poses;
    let mut passed = false;
    let mut test = ConsistencyTest {
        statistic: f64::NAN,
        dof: residuals::degrees_of_freedom(&problem),
        p_value: 0.0,
    };
    for round in 1..=options.max_rounds.max(1) {
        let (moved, restarted) = relocalize(
            &problem,
            &state.g,
            &mut state.poses,
            previous.as_deref(),
            &box_m,
            &options.localize,
        );
        if first.is_none() {
            first = Some(state.poses.clone());
        }
        // Graduated: the Cauchy scale starts at the median block's cost, so
        // that half the blocks weigh fully while G is far off, and shrinks to
        // `field_loss_scale` as the blocks come in.
        let mut costs: Vec<f64> = residuals::block_residuals(&problem, &state)
            .field
            .into_iter()
            .flatten()
            .collect();
        costs.sort_by(f64::total_cmp);
        let median = costs.get(costs.len() / 2).copied().unwrap_or(0.0);
        let scale = options.field_loss_scale.max(median);
        problem.field_loss = Loss::Cauchy { scale };
        let (robust, mut lost) = solve_tolerant(&problem, &mut state, &solver, round)?;
        lost.extend(outside(&problem, &state.poses, &box_m));
        restart_points(
            &problem,
            &state.g,
            &mut state.poses,
            &lost,
            &box_m,
            &options.localize,
        );
        // The robust solve left the points still in a wrong basin where they
        // were, hardly pulling on G; with the better G the multi-start search
        // finds their basin now, before the polish, rather than a round later.
        let found = if how == Start::Preferred {
            let after_robust = state.poses.clone();
            relocalize(
                &problem,
                &state.g,
                &mut state.poses,
                Some(&after_robust),
                &box_m,
                &options.localize,
            )
            .1
        } else {
            0
        };
        problem.field_loss = Loss::Squared;
        let (plain, lost_polishing) = solve_tolerant(&problem, &mut state, &solver, round)?;
        let mut lost_polishing = lost_polishing;
        lost_polishing.extend(outside(&problem, &state.poses, &box_m));
        restart_points(
            &problem,
            &state.g,
            &mut state.poses,
            &lost_polishing,
            &box_m,
            &options.localize,
        );
        iterations += robust + plain;
        let last = test;
        test = residuals::consistency(&problem, &residuals::block_residuals(&problem, &state));
        history.push(RoundReport {
            round,
            relocalized_max_m: moved,
            restarted: restarted + found + lost.len() + lost_polishing.len(),
            consistency: test,
            iterations: robust + plain,
        });
        // A polish that lost points has not solved the whole problem.
        if lost_polishing.is_empty() && passes(&test, options.significance) {
            passed = true;
            break;
        }
        // A round that changed nothing will not be followed by one that
        // does: stop and report.
        if round > 1
            && history[history.len() - 1].restarted == 0
            && (test.statistic - last.statistic).abs() <= 1e-6 * test.statistic
        {
            break;
        }
        previous = Some(state.poses.clone());
    }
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
        return Err(SelfCalError::Inconsistent {
            chi2: test.statistic,
            dof: test.dof,
            // The tail that failed: too large a χ², or too small.
            p: test.p_value.min(1.0 - test.p_value),
            hint,
            fitting_moment_am2,
        });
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
            let pose = ps.pose();
            let cos = pose.normal.dot(&start.pose().normal).abs().min(1.0);
            SelfCalPose {
                k: point.k,
                pose,
                roll_rad: point.prisms_m.map(|_| ps.angles().2),
                moved_m: (ps.position_m - start.position_m).norm(),
                turned_rad: cos.acos(),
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

/// The two-sided χ² test: neither tail below `significance`.
fn passes(test: &ConsistencyTest, significance: f64) -> bool {
    test.p_value >= significance && 1.0 - test.p_value >= significance
}

/// The factor `c` by which the moment is off if σ is right: with the moment
/// divided by `c` (and every G with it, which the field cannot tell apart)
/// every residual shrinks by `c`, and `c` is where the χ² meets its degrees
/// of freedom. Where there are ADC floors, they do not scale, so `c` is
/// found by bisection on the whitened χ² rather than as `√(χ²/dof)`.
fn moment_factor(problem: &JointProblem, state: &JointState, dof: f64) -> Option<f64> {
    let (mut scaled, mut scaled_state) = (problem.clone(), state.clone());
    let mut chi2 = |c: f64| {
        scaled.moment_am2 = problem.moment_am2 / c;
        for (g, g0) in scaled_state.g.iter_mut().zip(&state.g) {
            *g = g0.unscale(c);
        }
        residuals::consistency(&scaled, &residuals::block_residuals(&scaled, &scaled_state))
            .statistic
    };
    // χ²(c) falls as c grows.
    let (mut lo, mut hi) = (0.25f64, 4.0f64);
    if !(chi2(lo) >= dof && chi2(hi) <= dof) {
        return None;
    }
    for _ in 0..50 {
        let mid = (lo * hi).sqrt();
        if chi2(mid) > dof {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some((lo * hi).sqrt())
}

/// Each sensor's χ² share: `(2·Σ‖f‖², dof)` with the pose's five degrees of
/// freedom spread over the readings of its point.
fn sensor_shares(problem: &JointProblem, residuals: &BlockResiduals) -> Vec<(f64, f64)> {
    let mut out = vec![(0.0, -17.0); problem.sensors_m.len()];
    for (point, costs) in problem.points.iter().zip(&residuals.field) {
        let n = point.readings.len() as f64;
        for (r, c) in point.readings.iter().zip(costs) {
            out[r.sensor].0 += 2.0 * c;
            out[r.sensor].1 += 5.0 - 5.0 / n;
        }
    }
    out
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
    let shares = sensor_shares(problem, residuals);
    let ratios: Vec<f64> = shares.iter().map(|(c, d)| c / d.max(1.0)).collect();
    let mut sorted = ratios.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let (worst, worst_ratio) = ratios
        .iter()
        .copied()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((0, f64::NAN));
    let overall = test.statistic / test.dof.max(1.0);
    let settle = if options.anchors {
        "add calibration points spread through the room, or more anchors (references with prisms)"
    } else {
        "add calibration points spread through the room, or give 4 or more anchors (references with prisms, --anchors)"
    };
    let stands_out = worst_ratio > 3.0 * median.max(1.0);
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
            let c = moment_factor(problem, state, test.dof);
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

#[cfg(test)]
mod tests;
