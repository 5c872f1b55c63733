//! The sparse Levenberg-Marquardt of the joint problem: its reweighted
//! Gauss-Newton normal equations, solved with the poses eliminated by the
//! Schur complement, steered by `localize::lm` (the one damping rule of the
//! workspace), and the covariance of a solution.
//!
//! The negative log-likelihood `F = Σ_ηk ρ(‖f_ηk‖²) + ½ Σ_k ρ(‖q_k‖²)`
//! ([`super::residuals`]) has the Fisher information `2·N`, with `N` the
//! Gauss-Newton matrix assembled here, so the covariance is `N⁻¹/2`. The
//! losses are solved by iteratively reweighted Gauss-Newton inside
//! Levenberg-Marquardt.
//!
//! The normal matrix has a block-diagonal 6×6 pose part `U_k`, a
//! block-diagonal 18×18 G part `V_η` and a dense coupling `W_kη`. Each step
//! eliminates the poses by the Schur complement,
//! `S = V − Σ_k W_kᵀ U_k⁻¹ W_k` (18·N_s square, a dense Cholesky),
//! and back-substitutes `δp_k = −U_k⁻¹ (b_k + W_k δg)`. Poses and G are
//! strongly coupled; alternating between them converges far too slowly.
//!
//! The unknowns beside the poses are the point dipole's G alone or the
//! room's ([`super::room`]): [`solver`] chooses them once, and
//! [`super::normal`] is the one Schur-complement solver of both.

use super::normal::{
    self, Layout, Linearization, Schur, Solver, Unknowns, Weights, clamp_positions,
};
use super::problem::{
    FieldReading, G_PARAMS, JointProblem, JointState, PoseState, SolveError, SolveOptions,
    SolveReport,
};
use super::residuals::{field_and_pose_jacobian, field_block};
use super::room::{RoomCovariance, RoomUnknowns};
use localize::CMatrix3;
use nalgebra::{Const, DMatrix, Matrix6};

fn check_shape(problem: &JointProblem, state: &JointState) -> Result<(), SolveError> {
    let ns = problem.sensors_m.len();
    if problem.gauge.len() != ns
        || state.g.len() != ns
        || state.poses.len() != problem.points.len()
        || problem.room.is_some() != state.room.is_some()
        || problem
            .room
            .as_ref()
            .zip(state.room.as_ref())
            .is_some_and(|(t, r)| {
                t.rotations.len() != ns
                    || r.delta_m.len() != ns
                    || r.offsets_m.len() != ns
                    || r.log_p.len() != t.model.conductors.len()
            })
    {
        return Err(SolveError::Shape {
            sensors: ns,
            gauges: problem.gauge.len(),
            g: state.g.len(),
            poses: state.poses.len(),
            points: problem.points.len(),
        });
    }
    for p in &problem.points {
        if let Some(r) = p.readings.iter().find(|r| r.sensor >= ns) {
            return Err(SolveError::SensorIndex {
                k: p.k,
                sensor: r.sensor,
            });
        }
    }
    Ok(())
}

/// The point dipole's reduced unknowns: each sensor's G.
struct Dipole<'a>(&'a JointProblem);

impl Unknowns for Dipole<'_> {
    type Width = Const<G_PARAMS>;

    fn linearize(&self, l: &Layout, s: &JointState, w: Weights) -> Linearization<Self::Width> {
        let problem = self.0;
        let reading = |r: &FieldReading, ps: &PoseState, whiten: &CMatrix3| {
            let (h, dh) =
                field_and_pose_jacobian(&problem.sensors_m[r.sensor], ps, problem.moment_am2);
            let (f, jg, jp) = field_block(&s.g[r.sensor], &r.v_rx, &h, &dh, whiten);
            (f, jp, jg)
        };
        normal::linearize(problem, l, s, w, reading, |_, _, _| {})
    }
}

/// The solver of `problem` at the shape of `state`, in the room's unknowns
/// where the problem has a room, else in the point dipole's, G alone (the
/// room's special case without geometry and conductors, with eq. (1)'s
/// field).
fn solver<'a>(
    problem: &'a JointProblem,
    state: &JointState,
) -> Result<Box<dyn Solver + 'a>, SolveError> {
    check_shape(problem, state)?;
    let sensors = problem.sensors_m.len();
    Ok(match &problem.room {
        Some(terms) => Box::new(Schur {
            problem,
            layout: terms.layout(sensors),
            unknowns: RoomUnknowns { problem, terms },
        }),
        None => Box::new(Schur {
            problem,
            layout: Layout {
                per_sensor: G_PARAMS,
                sensors,
                shared: 0,
                held: Vec::new(),
            },
            unknowns: Dipole(problem),
        }),
    })
}

/// Levenberg-Marquardt on the joint problem from `state`, which it leaves at
/// the solution (G in the gauge of `problem.gauge`), as [`normal::solve`]
/// steers it.
pub fn solve(
    problem: &JointProblem,
    state: &mut JointState,
    options: &SolveOptions,
) -> Result<SolveReport, SolveError> {
    let solver = solver(problem, state)?;
    // Every step's positions are clamped into the bounds; a start outside
    // them would make every candidate a jump back in that no damping
    // shortens, and the search would end where it began.
    clamp_positions(&mut state.poses, options.position_bounds_m.as_ref());
    solver.solve(state, options)
}

/// The covariances at a solution.
#[derive(Debug, Clone, PartialEq)]
pub struct JointCovariance {
    /// Of all G parameters (18 per sensor, sensor after sensor, in the
    /// order of [`g_to_params`]), in the gauge `Im tr(G_refᴴ G) = 0`.
    pub g: DMatrix<f64>,
    /// Of each pose in its local coordinates `(r, δ)`; a pose without prisms
    /// has its roll held, so row and column 5 are zero.
    pub poses: Vec<Matrix6<f64>>,
}

/// The inverse Fisher information at `state` (a solution), `(2N)⁻¹` with the
/// losses' weights, its G block taken in the gauge: with `d_η = vec(j·G_η)`
/// the phase direction (`J·d_η = 0` exactly) and `g_η` the gauge row, the
/// penalised inverse is projected by `P = I − Σ d_η g_ηᵀ / (g_ηᵀ d_η)`, which
/// removes the penalty's arbitrary variance along `d_η` and nothing else.
pub fn covariance(
    problem: &JointProblem,
    state: &JointState,
) -> Result<JointCovariance, SolveError> {
    covariances(problem, state).map(|(cov, _)| cov)
}

/// [`covariance`], and where the problem has a room the covariance of
/// every reduced unknown of the room's.
pub fn covariances(
    problem: &JointProblem,
    state: &JointState,
) -> Result<(JointCovariance, Option<RoomCovariance>), SolveError> {
    let (reduced, g, poses) = solver(problem, state)?.covariance(state)?;
    let room = problem.room.is_some().then(|| RoomCovariance {
        reduced,
        poses: poses.clone(),
    });
    Ok((JointCovariance { g, poses }, room))
}
