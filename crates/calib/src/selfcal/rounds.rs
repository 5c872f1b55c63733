//! The loop of the self-calibration, round after round (the parent
//! module's doc, steps 1-4): localize every point with the current G (a
//! multi-start search and a local fit, the better kept), a robust joint
//! solve, the basins searched again, and the polish in plain least squares,
//! each solve surviving points that run away; until the χ² test of the
//! polished fit passes or a round changes nothing.

use super::start::Begun;
use super::{RoundReport, SelfCalError, SelfCalOptions, Start};
use crate::joint::diagnosis::passes;
use crate::joint::residuals::{self, ConsistencyTest};
use crate::joint::sparse_lm;
use crate::joint::{
    JointProblem, JointState, Loss, PointData, PoseState, ScalePin, SolveError, SolveOptions,
};
use localize::CMatrix3;
use localize::solver::{
    Fit, FitProblem, GlobalSearch, Observation, SolverOptions, fit_pose, fit_pose_multistart,
};
use nalgebra::Vector3;

/// How the loop ended.
pub(super) struct Rounds {
    pub history: Vec<RoundReport>,
    /// Levenberg-Marquardt iterations over all joint solves.
    pub iterations: u32,
    /// The poses of the first round's localization.
    pub first: Option<Vec<PoseState>>,
    /// The χ² test of the last polish.
    pub test: ConsistencyTest,
    pub passed: bool,
}

/// Run the loop from `begun`, which it leaves at the last round's solution.
pub(super) fn run(
    begun: &mut Begun,
    options: &SelfCalOptions,
    how: Start,
    pin: bool,
) -> Result<Rounds, SelfCalError> {
    let Begun {
        problem,
        state,
        box_m,
        solver,
        first_poses,
        ..
    } = begun;
    let mut out = Rounds {
        history: Vec::new(),
        iterations: 0,
        first: None,
        test: ConsistencyTest {
            statistic: f64::NAN,
            dof: residuals::degrees_of_freedom(problem),
            p_value: 0.0,
        },
        passed: false,
    };
    let mut previous: Option<Vec<PoseState>> = first_poses.clone();
    let mut trimmed = 0;
    let readings = problem.points.iter().map(|p| p.readings.len()).sum();
    let mut best = f64::INFINITY;
    for round in 1..=options.max_rounds.max(1) {
        let (moved, restarted) = relocalize(
            problem,
            &state.g,
            &mut state.poses,
            previous.as_deref(),
            box_m,
            &options.localize,
        );
        if out.first.is_none() {
            out.first = Some(state.poses.clone());
        }
        problem.field_loss = graduated_loss(problem, state, options.field_loss_scale);
        if pin {
            pin_scale(problem, &state.g, readings);
        }
        let robust = solve_and_recover(problem, state, solver, box_m, &options.localize, round);
        problem.scale_pin = None;
        let robust = robust?;
        // The robust solve left the points still in a wrong basin where they
        // were, hardly pulling on G; with the better G the multi-start search
        // finds their basin now, before the polish, rather than a round later.
        let found = if how == Start::Preferred {
            let after_robust = state.poses.clone();
            relocalize(
                problem,
                &state.g,
                &mut state.poses,
                Some(&after_robust),
                box_m,
                &options.localize,
            )
            .1
        } else {
            0
        };
        problem.field_loss = Loss::Squared;
        if pin {
            // The polish too, once with the scale held: a polish from a
            // robust solve in a wrong basin is where the collapse begins.
            pin_scale(problem, &state.g, readings);
            let held = solve_and_recover(problem, state, solver, box_m, &options.localize, round);
            problem.scale_pin = None;
            out.iterations += held?.iterations;
        }
        let plain = solve_and_recover(problem, state, solver, box_m, &options.localize, round)?;
        out.iterations += robust.iterations + plain.iterations;
        let last = out.test;
        out.test = residuals::consistency(problem, &residuals::block_residuals(problem, state));
        let report = RoundReport {
            round,
            relocalized_max_m: moved,
            restarted: restarted + found + robust.lost + plain.lost,
            consistency: out.test,
            iterations: robust.iterations + plain.iterations,
        };
        out.history.push(report);
        // A polish that lost points has not solved the whole problem.
        if plain.lost == 0 && passes(&out.test, options.significance) {
            out.passed = true;
            break;
        }
        let stalled =
            round > 1 && (out.test.statistic - last.statistic).abs() <= 1e-6 * out.test.statistic;
        // Stalled far from the noise (the χ² not halving from its best): some points sit in wrong basins that
        // the G they pulled favours, and their re-localization brings them
        // back each round. Fit G to the better half alone and search every
        // basin again with it, a few times, before the next round.
        let progress = out.test.statistic < 0.5 * best;
        best = best.min(out.test.statistic);
        if round > 1 && !progress && trimmed < 2 && out.test.statistic > 10.0 * out.test.dof {
            trimmed += 1;
            out.iterations += trimmed_fit(problem, state, solver, box_m, &options.localize, round)?;
            previous = Some(state.poses.clone());
            continue;
        }
        // A round that changed nothing will not be followed by one that
        // does: stop and report.
        if stalled && report.restarted == 0 {
            break;
        }
        previous = Some(state.poses.clone());
    }
    Ok(out)
}

/// Steps of [`trimmed_fit`].
const TRIM_STEPS: usize = 4;

/// The trimmed fit of a stalled loop: a plain solve on the half of the
/// points that fit best (least trimmed squares: points in wrong basins fit
/// worse than those in theirs, and a half of the points still determines
/// every G), then every point localized again with that G, the better of
/// the multi-start search and the local fit kept; [`TRIM_STEPS`] times.
/// Returns the solves' iterations.
fn trimmed_fit(
    problem: &JointProblem,
    state: &mut JointState,
    solver: &SolveOptions,
    box_m: &(Vector3<f64>, Vector3<f64>),
    localize: &SolverOptions,
    round: u32,
) -> Result<u32, SelfCalError> {
    let mut iterations = 0;
    for _ in 0..TRIM_STEPS {
        let costs: Vec<f64> = residuals::block_residuals(problem, state)
            .field
            .iter()
            .map(|c| c.iter().sum::<f64>() / c.len().max(1) as f64)
            .collect();
        let mut order: Vec<usize> = (0..costs.len()).collect();
        order.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]));
        let mut keep: Vec<usize> = order[..order.len().div_ceil(2)].to_vec();
        keep.sort_unstable();
        let (mut sub, mut sub_state) = subset(problem, state, &keep);
        sub.field_loss = Loss::Squared;
        // Every sensor needs points of its own in the half.
        if (0..problem.sensors_m.len()).any(|eta| points_seen_by(&sub.points, eta) < MIN_POINTS) {
            break;
        }
        let (it, _) = solve_tolerant(&sub, &mut sub_state, solver, round)?;
        iterations += it;
        state.g = sub_state.g;
        let previous = state.poses.clone();
        relocalize(
            problem,
            &state.g,
            &mut state.poses,
            Some(&previous),
            box_m,
            localize,
        );
    }
    Ok(iterations)
}

/// Hold the common scale of every G at that of `g` in the next solves.
fn pin_scale(problem: &mut JointProblem, g: &[CMatrix3], readings: usize) {
    problem.scale_pin = Some(ScalePin::at(
        g,
        problem.moment_am2,
        problem.sigma_a_per_m,
        readings,
    ));
}

/// The points `keep` of `problem`, with their poses and every G of `state`,
/// as a problem of their own.
fn subset(
    problem: &JointProblem,
    state: &JointState,
    keep: &[usize],
) -> (JointProblem, JointState) {
    let sub = JointProblem {
        points: keep.iter().map(|&i| problem.points[i].clone()).collect(),
        ..problem.clone()
    };
    let sub_state = JointState {
        room: None,
        g: state.g.clone(),
        poses: keep.iter().map(|&i| state.poses[i]).collect(),
    };
    (sub, sub_state)
}

/// The points a sensor needs at the least for its G (17 real unknowns).
pub(super) const MIN_POINTS: usize = 6;

/// How many of `points` sensor `eta` reads.
pub(super) fn points_seen_by(points: &[PointData], eta: usize) -> usize {
    points
        .iter()
        .filter(|p| p.readings.iter().any(|r| r.sensor == eta))
        .count()
}

/// The robust loss of a round, graduated: the Cauchy scale starts at the
/// median block's cost, so that half the blocks weigh fully while G is far
/// off, and shrinks to `floor` as the blocks come in.
fn graduated_loss(problem: &JointProblem, state: &JointState, floor: f64) -> Loss {
    let mut costs: Vec<f64> = residuals::block_residuals(problem, state)
        .field
        .into_iter()
        .flatten()
        .collect();
    costs.sort_by(f64::total_cmp);
    let median = costs.get(costs.len() / 2).copied().unwrap_or(0.0);
    Loss::Cauchy {
        scale: floor.max(median),
    }
}

/// A joint solve of a round.
struct Solved {
    iterations: u32,
    /// Points that ran away or left the box, localized again.
    lost: usize,
}

/// A joint solve ([`solve_tolerant`]) whose lost points (runaways, or
/// outside the box) are localized again with the new G.
fn solve_and_recover(
    problem: &JointProblem,
    state: &mut JointState,
    solver: &SolveOptions,
    box_m: &(Vector3<f64>, Vector3<f64>),
    localize: &SolverOptions,
    round: u32,
) -> Result<Solved, SelfCalError> {
    let (iterations, mut lost) = solve_tolerant(problem, state, solver, round)?;
    lost.extend(outside(problem, &state.poses, box_m));
    restart_points(problem, &state.g, &mut state.poses, &lost, box_m, localize);
    Ok(Solved {
        iterations,
        lost: lost.len(),
    })
}

/// The field estimates `G·V` of one point at the sensors' `positions_m`,
/// whitened where there are floors.
pub(super) fn observations(
    problem: &JointProblem,
    point: &PointData,
    g: &[CMatrix3],
    positions_m: &[Vector3<f64>],
) -> Vec<Observation> {
    point
        .readings
        .iter()
        .map(|r| {
            let g = &g[r.sensor];
            Observation {
                position_m: positions_m[r.sensor],
                field: g * r.v_rx,
                whitening: (r.floor_v != Vector3::zeros())
                    .then(|| residuals::whitening(g, problem.sigma_a_per_m, &r.floor_v)),
            }
        })
        .collect()
}

/// The pose fit of one point from its field estimates `obs`.
pub(super) fn fit_problem<'a>(problem: &JointProblem, obs: &'a [Observation]) -> FitProblem<'a> {
    FitProblem {
        observations: obs,
        moment_am2: problem.moment_am2,
        sigma_a_per_m: problem.sigma_a_per_m,
    }
}

/// Step 1 of a round: every point without prisms localized with `g`, the
/// better of a multi-start search and a local fit from `previous`.
/// Returns the largest move and how many points restarted.
pub(super) fn relocalize(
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
        let obs = observations(problem, point, g, &problem.sensors_m);
        let fit_problem = fit_problem(problem, &obs);
        let global = multistart(&fit_problem, box_m, options);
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
        poses[i] = PoseState::from_pose(&best.pose, 0.0);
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
        let (sub, mut sub_state) = subset(problem, state, &keep);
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
        let obs = observations(problem, &problem.points[i], g, &problem.sensors_m);
        let fit_problem = fit_problem(problem, &obs);
        let fit = multistart(&fit_problem, box_m, options);
        poses[i] = PoseState::from_pose(&fit.pose, 0.0);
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

/// The grid spacing of the multi-start localization, m. With G still off,
/// a point's cost has basins a metre or two apart; the pose fit's own
/// default grid (6 × 5 × 4 over the box) is 2 m coarse in a 12 m room, and
/// in random rooms a quarter of the calibrations ended at a false minimum
/// with it, points locked into wrong basins.
const SEARCH_SPACING_M: f64 = 1.0;
/// Local fits from the grid's best cells.
const SEARCH_STARTS: usize = 16;

/// The multi-start localization of a calibration point over the room.
fn multistart(
    problem: &FitProblem<'_>,
    box_m: &(Vector3<f64>, Vector3<f64>),
    options: &SolverOptions,
) -> Fit {
    let search = GlobalSearch::with_spacing(&box_m.0, &box_m.1, SEARCH_SPACING_M, SEARCH_STARTS);
    fit_pose_multistart(problem, &box_m.0, &box_m.1, &search, options)
}
