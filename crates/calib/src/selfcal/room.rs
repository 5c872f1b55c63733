//! The room-aware self-calibration: the room-aware joint problem of
//! [`crate::joint::room`] (per sensor G, its surveyed position's correction
//! and its three coil centres; per conductor its complex depth p) with every
//! reference stripped, started from the field alone.
//!
//! # Route
//! 1. The dipole self-calibration's start and rounds ([`super::start`],
//!    [`super::rounds`]): the realness start, the common scale, the
//!    multi-start localizations, the robust rounds and the polish, all with
//!    model.md's point dipole at the surveyed positions. In a room that the
//!    point dipole does not describe its χ² fails (the floor alone leaves
//!    thousands of times its degrees of freedom in office-real), so its
//!    verdict is not asked for: the state it reached (each G, each pose) is
//!    the start, close enough that the room's solve converges from it (on
//!    office-real, seeds 2019, 7, 11, 3, 4: the first room solve lands at
//!    the noise and the re-localization moves no point by a micrometre).
//! 2. The room-aware joint solve of eq. (36)/(38) with the room's field
//!    model, every correction and offset at zero, each depth at
//!    [`crate::joint::room::RoomState::start`]'s, plain least squares (the
//!    maximum-likelihood estimate), no prisms.
//! 3. Every point localized again with the room's field and the current G
//!    (`localize::room_fit::fit_pose` from its pose); where its χ² is beyond
//!    what the noise allows (p below [`RELOCALIZE_P`]), the room's global
//!    search over the box as well, the better of the two kept.
//! 4. The joint solve again; steps 3-4 repeat while the re-localization
//!    moves a point by more than a millimetre, [`ROOM_ROUNDS`] times at most.
//! 5. The simplest geometry the data cannot tell from every unknown, as
//!    the room-aware joint chooses it ([`crate::joint::GeometrySelection`]),
//!    with the scene's seven similarity directions counted out of the
//!    survey's test (only the priors fix them where anything moves).
//! 6. The two-sided χ² test over the whole model: the field residuals of
//!    every reading and the priors on every correction and offset, against
//!    the degrees of freedom of [`crate::joint::residuals::degrees_of_freedom`]
//!    (each prior is one observation of one unknown, so they add none).
//!
//! Where the first dipole start leads the room solve nowhere near the noise,
//! the dipole's other starts ([`super::ATTEMPTS`]) are tried in turn, as in
//! [`super::calibrate_self`].
//!
//! # Gauges, and what fixes each
//! Without prisms nothing observes the poses but the field, and the field
//! sees only where the TX and the coils are relative to each other (and to
//! the conductors' planes). These directions it does not see, and what
//! fixes each:
//! - a translation of the whole scene (every pose, every coil) along x and
//!   y, and a rotation of it about z (the floor is an infinite plane);
//!   along z, and tilts, the conductors' images see, but a translation along
//!   z with every depth's `Re p` is again invisible;
//! - a common scale of the geometry: every distance times s, every G times
//!   s³ taking up the field's change (the point dipole has no length of its
//!   own; the loops' radii give one only at order `(a/r)²`);
//! - the split of each coil's centre `r_η + δ_η + R_nb·o_ηi` between the
//!   sensor's correction and its coils' offsets (three per sensor).
//!
//! All of them are fixed by the two priors together, the survey's
//! `δ_η ~ N(0, σ_s²)` and the offsets' `o_ηi ~ N(0, σ_o²)` (`[room]
//! survey_sigma_m`, `coil_offset_sigma_m`, as in the joint): they tie the
//! coil centres the field places to the surveyed positions. The frame is
//! therefore only as good as the survey and the coils' concentricity: on
//! office-real (coil centres up to 3 cm off) the trajectory comes out
//! 0.4 % small and 5 mm off, the same on every noise seed and within the
//! calibration's own uncertainty (its bound), while its shape is within
//! 1.2-1.4× the oracle. The common scale of every G is then fixed by the
//! known moment, and each G's common phase (eq. 37) keeps its gauge row,
//! `Im tr(G_startᴴ G) = 0`. Each pose's roll about the TX axis is seen by
//! nothing and held by the unit weight on its step (as in the dipole
//! self-calibration), reported 0.
//!
//! The priors are observations and the χ² test counts them; no direction is
//! left to a silent gauge (the reduced normal matrix is full rank, and the
//! covariance is its inverse).

use super::rounds::{fit_problem, observations};
use super::start::{Begun, begin};
use super::verdict::{FromFirst, Spread, inconsistent};
use super::{
    ATTEMPTS, RoundReport, SelfCalError, SelfCalOptions, consistency_record, keep_closer, rounds,
};
use crate::file::CalibrationFile;
use crate::joint::diagnosis::passes;
use crate::joint::residuals::{self, ConsistencyTest, block_residuals};
use crate::joint::room::{GeometryUnknowns, RoomState, RoomTerms};
use crate::joint::{
    JointCalibration, JointProblem, JointState, Loss, PoseState, RefinedPose, SolvedSensors, chi2,
    in_reported_gauge, placed_room_estimate, room, room_terms_usable, select_geometry, sparse_lm,
};
use crate::paper::SensorStart;
use localize::capture::Capture;
use localize::room::SensorGeometry;
use localize::room_fit::{self, RoomFitProblem};
use localize::solver::SolverOptions;
use nalgebra::Vector3;

/// A point whose room-model χ² has a p-value below this after its local fit
/// is searched for over the whole box too (about one good point in a
/// million is searched for by chance; the search only keeps a better fit).
pub const RELOCALIZE_P: f64 = 1e-6;
/// The scene's translation, rotation and scale: what no field sees.
const SIMILARITY: usize = 7;
/// Re-localizations and solves with the room, at most.
pub const ROOM_ROUNDS: u32 = 4;
/// A re-localization that moves no point by more than this ends the rounds, m.
const SETTLED_M: f64 = 1e-3;

/// The result of [`calibrate_self_room`]: it passed the χ² test.
#[derive(Debug, Clone, PartialEq)]
pub struct RoomSelfCalibration {
    /// As the room-aware joint calibration reports it: every G, each
    /// sensor's estimated position and coil centres and each conductor's
    /// depth with their σ ([`JointCalibration::room`]), the poses (there are
    /// no prisms: `moved_m`, `turned_rad` are from the first localization,
    /// `prisms_used` false, `prism_chi2` 0, `roll_rad` 0), the χ² test.
    pub calibration: JointCalibration,
    /// The dipole self-calibration's χ² where its rounds stopped (the start).
    pub dipole_start: ConsistencyTest,
    /// Rounds of the dipole start, and with the room.
    pub dipole_rounds: u32,
    pub history: Vec<RoundReport>,
    /// Which of the dipole starts ([`super::ATTEMPTS`]) led here (0 is the first).
    pub attempt: usize,
    /// Points left out: fewer than two sensors without a saturated coil.
    pub skipped_points: Vec<u32>,
}

impl RoomSelfCalibration {
    pub fn g(&self) -> Vec<localize::CMatrix3> {
        self.calibration.g()
    }

    /// The calibration file (method `self`) as the room-aware joint writes
    /// it (each estimate with its σ), with the χ² test and the rounds.
    pub fn to_file(&self) -> CalibrationFile {
        let mut file = self.calibration.to_file();
        file.method = Some("self".into());
        file.consistency = Some(consistency_record(
            &self.calibration.consistency,
            self.dipole_rounds + self.history.len() as u32,
        ));
        file
    }
}

/// The room-aware self-calibration of every sensor of `capture` from its
/// field data alone, with `room`'s field model and priors (module doc).
/// The capture's references are not used, whatever `options.anchors` says.
pub fn calibrate_self_room(
    capture: &Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    room: &RoomTerms,
    options: &SelfCalOptions,
) -> Result<RoomSelfCalibration, SelfCalError> {
    if !room_terms_usable(room, sensors.len()) {
        return Err(SelfCalError::BadRoom {
            rotations: room.rotations.len(),
            sensors: sensors.len(),
            survey_sigma_m: room.survey_sigma_m,
            offset_sigma_m: room.offset_sigma_m,
        });
    }
    let options = SelfCalOptions {
        anchors: false,
        tachymeter: None,
        ..*options
    };
    let mut failed: Option<SelfCalError> = None;
    for (attempt, &(how, pin)) in ATTEMPTS.iter().enumerate() {
        let error = match begin(capture, sensors, moment_am2, sigma_a_per_m, &options, how) {
            Ok(mut begun) => {
                // The dipole's verdict is not asked for: its state is the start.
                match rounds::run(&mut begun, &options, how, pin) {
                    Ok(r) => match with_room(begun, &r, room, sensors, &options, attempt) {
                        Ok(cal) => return Ok(cal),
                        Err(e) => e,
                    },
                    Err(e) => e,
                }
            }
            Err(e) => return Err(e),
        };
        let retry = match &error {
            // A settled fit (χ² within a few times its dof) is a model that
            // does not fit, not a start that led astray.
            SelfCalError::Inconsistent { chi2, dof, .. } => *chi2 > 10.0 * dof,
            _ => true,
        };
        keep_closer(&mut failed, error);
        if !retry {
            break;
        }
    }
    Err(failed.expect("one attempt at least"))
}

/// Steps 2-5 of the module doc from the dipole's state in `begun`.
fn with_room(
    begun: Begun,
    dipole: &rounds::Rounds,
    terms: &RoomTerms,
    sensors: &[SensorStart],
    options: &SelfCalOptions,
    attempt: usize,
) -> Result<RoomSelfCalibration, SelfCalError> {
    let Begun {
        mut problem,
        mut state,
        box_m,
        solver,
        saturated,
        skipped,
        ..
    } = begun;
    let dipole_rounds = dipole.history.len() as u32;
    let first = dipole.first.clone().unwrap_or_else(|| state.poses.clone());
    problem.room = Some(terms.clone());
    problem.field_loss = Loss::Squared;
    problem.scale_pin = None;
    state.room = Some(RoomState::start(sensors.len(), terms));
    let solve = |problem: &JointProblem, state: &mut JointState, round: u32| {
        sparse_lm::solve(problem, state, &solver)
            .map_err(|source| SelfCalError::Solve {
                round: dipole_rounds + round,
                source,
            })
            .map(|r| (r.iterations, r.converged))
    };
    let (mut iterations, mut converged) = solve(&problem, &mut state, 1)?;
    let mut history = Vec::new();
    let mut test = residuals::consistency(&problem, &block_residuals(&problem, &state));
    for round in 1..=ROOM_ROUNDS {
        let (moved, restarted) = relocalize_room(&problem, &mut state, &box_m, &options.localize);
        let (it, conv) = solve(&problem, &mut state, round + 1)?;
        iterations += it;
        converged = conv;
        test = residuals::consistency(&problem, &block_residuals(&problem, &state));
        history.push(RoundReport {
            round,
            relocalized_max_m: moved,
            restarted,
            consistency: test,
            iterations: it,
        });
        if moved <= SETTLED_M && restarted == 0 {
            break;
        }
    }
    // The scene's similarity (seven directions) is the priors' alone in
    // every set but the surveyed one, where the survey fixes it.
    let selection = if options.room_model_test_probability > 0.0 {
        let (selection, more) = select_geometry(
            &mut problem,
            &mut state,
            sensors,
            &solver,
            options.room_model_test_probability,
            SIMILARITY,
        )
        .map_err(|source| SelfCalError::Solve {
            round: dipole_rounds + history.len() as u32 + 1,
            source,
        })?;
        iterations += more;
        if selection.kept != GeometryUnknowns::All {
            test = residuals::consistency(&problem, &block_residuals(&problem, &state));
        }
        Some(selection)
    } else {
        None
    };
    let terms = problem.room.as_ref().expect("the room's terms").clone();
    in_reported_gauge(&mut state.g, sensors);
    let residuals = block_residuals(&problem, &state);
    if !passes(&test, options.significance) {
        return Err(inconsistent(
            &test,
            hint(&problem, &residuals, &test, sensors),
            None,
        ));
    }
    let cov = room::covariance(&problem, &state).map_err(|source| SelfCalError::Solve {
        round: dipole_rounds + history.len() as u32 + 1,
        source,
    })?;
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
            RefinedPose {
                k: point.k,
                pose,
                roll_rad: 0.0,
                rotation: ps.rotation.to_rotation_matrix(),
                moved_m,
                turned_rad,
                prisms_used: false,
                prism_chi2: 0.0,
                covariance: cov.poses[i],
            }
        })
        .collect();
    let SolvedSensors {
        sensors: mut out_sensors,
        covariance,
    } = SolvedSensors::new(
        &problem,
        &state.g,
        &residuals,
        cov.g(sensors.len()),
        sensors,
        &saturated,
    );
    let room_state = state.room.as_ref().expect("the room's unknowns");
    let estimate = placed_room_estimate(
        &mut out_sensors,
        &terms,
        room_state,
        &cov,
        sensors,
        residuals.prior,
        selection,
    );
    let field_cost: f64 = out_sensors.iter().map(|s| s.residual).sum();
    Ok(RoomSelfCalibration {
        calibration: JointCalibration {
            sensors: out_sensors,
            poses,
            flagged: Vec::new(),
            covariance,
            cost: field_cost,
            field_cost,
            prism_cost: 0.0,
            consistency: test,
            iterations: dipole.iterations + iterations,
            converged,
            unreferenced_points: 0,
            room: Some(estimate),
        },
        dipole_start: dipole.test,
        dipole_rounds,
        history,
        attempt,
        skipped_points: skipped,
    })
}

/// Step 3 of the module doc: every point localized again with the room's
/// field, the current G and the current room unknowns. Returns the largest
/// move and how many points the global search moved.
fn relocalize_room(
    problem: &JointProblem,
    state: &mut JointState,
    box_m: &(Vector3<f64>, Vector3<f64>),
    options: &SolverOptions,
) -> (f64, usize) {
    let terms = problem.room.as_ref().expect("the room's terms");
    let room_state = state.room.as_ref().expect("the room's unknowns");
    let model = terms.model_at(room_state);
    let geometries: Vec<SensorGeometry> = (0..problem.sensors_m.len())
        .map(|eta| terms.geometry(&problem.sensors_m, room_state, eta))
        .collect();
    let positions_m: Vec<Vector3<f64>> = geometries.iter().map(|g| g.position_m).collect();
    let mut moved_max: f64 = 0.0;
    let mut restarted = 0;
    for (point, ps) in problem.points.iter().zip(state.poses.iter_mut()) {
        if point.prisms_m.is_some() || point.readings.len() < 2 {
            continue;
        }
        let obs = observations(problem, point, &state.g, &positions_m);
        let geometry: Vec<SensorGeometry> = point
            .readings
            .iter()
            .map(|r| geometries[r.sensor])
            .collect();
        let fit_problem = RoomFitProblem {
            base: fit_problem(problem, &obs),
            model: &model,
            geometry: &geometry,
        };
        let mut best = room_fit::fit_pose(&fit_problem, &ps.pose(), options);
        let dof = (5 * point.readings.len() - 5) as f64;
        if 2.0 * best.cost > chi2::quantile_upper(RELOCALIZE_P, dof) || !best.cost.is_finite() {
            let global = room_fit::fit_pose_global(&fit_problem, &box_m.0, &box_m.1, options);
            if global.cost < best.cost * (1.0 - 1e-6)
                && (global.pose.position_m - best.pose.position_m).norm() > SETTLED_M
            {
                restarted += 1;
                best = global;
            }
        }
        if !best.pose.position_m.iter().all(|x| x.is_finite()) {
            continue;
        }
        moved_max = moved_max.max((best.pose.position_m - ps.position_m).norm());
        *ps = PoseState::from_pose(&best.pose, 0.0);
    }
    (moved_max, restarted)
}

/// What a failed room-aware test suggests: a sensor that stands out, or a
/// residual spread over every sensor (a conductor or a loop rig.toml does
/// not describe, or the moment and σ).
fn hint(
    problem: &JointProblem,
    residuals: &residuals::BlockResiduals,
    test: &ConsistencyTest,
    sensors: &[SensorStart],
) -> String {
    let spread = Spread::new(problem, residuals, test);
    let stands_out = spread.stands_out();
    let Spread {
        sorted,
        median,
        worst,
        worst_ratio,
        overall,
    } = spread;
    let room = "the room model of rig.toml (its loops and conductors) does not explain the field: a conductor it does not name (a metal ceiling, a wall), or a wrong plane, leaves a residual like this";
    if stands_out {
        format!(
            "with the room model the residual is {overall:.2}× what σ allows; sensor {}'s is {worst_ratio:.1}× its expectation while the median sensor's is {median:.1}×: check its position_m and rotation_deg in rig.toml and its node; else {room}",
            sensors[worst].address
        )
    } else {
        format!(
            "with the room model the residual is {overall:.2}× what σ allows, spread over every sensor ({:.2}× to {worst_ratio:.2}×): {room}; check also the TX moment and σ",
            sorted[0]
        )
    }
}

#[cfg(test)]
mod tests;
