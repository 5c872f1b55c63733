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
//! Adding unknowns: a per-pose unknown widens `U_k` (and the pose step); a
//! per-sensor or shared unknown (a sensor's position, a conductor's image)
//! is a column of the reduced part, next to the G of its sensor, with its
//! rows of `W_kη` from the field block's Jacobian: [`linearize`] assembles
//! the blocks, [`reduce`] eliminates the poses, [`damped_step`] solves and
//! back-substitutes, [`apply`] moves the state, and [`solve`] says when a
//! step is small. What the room's solver does alike (a point's
//! pose block, the poses' elimination and back-substitution, the gauge,
//! the scale pin, the damping) is in [`super::normal`].

use super::normal::{
    Bounds, PointBlock, Reduced, add_scale_pin, clamp_positions, eliminate_poses, gauge_covariance,
    gauge_weights, moved_poses, pose_covariance, pose_steps, scale_pin_residual, search,
    weighted_gauge,
};
use super::problem::{
    G_PARAMS, JointProblem, JointState, Mat18, POSE_PARAMS, SolveError, SolveOptions, SolveReport,
    Vec18, g_to_params, params_to_g,
};
use super::residuals::{Mat6x18, field_and_pose_jacobian, field_block, whitenings};
use localize::CMatrix3;
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};

/// The reweighted Gauss-Newton system at one state.
struct Linearization {
    objective: f64,
    /// Per point, with the coupling `W_kη` of each sensor it has a reading
    /// of.
    points: Vec<PointBlock<Mat6x18>>,
    v: Vec<Mat18>,
    bg: Vec<Vec18>,
    /// The scale pin's `aᵀg − c`, where the problem has one.
    pin_residual: f64,
}

fn check_shape(problem: &JointProblem, state: &JointState) -> Result<(), SolveError> {
    let ns = problem.sensors_m.len();
    if problem.gauge.len() != ns
        || state.g.len() != ns
        || state.poses.len() != problem.points.len()
        || problem.room.is_some() != state.room.is_some()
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

fn linearize(
    problem: &JointProblem,
    state: &JointState,
    gauge_w: &[f64],
    ws: &[Vec<CMatrix3>],
) -> Linearization {
    let ns = problem.sensors_m.len();
    let mut lin = Linearization {
        objective: 0.0,
        points: Vec::with_capacity(problem.points.len()),
        v: vec![Mat18::zeros(); ns],
        bg: vec![Vec18::zeros(); ns],
        pin_residual: 0.0,
    };
    for ((point, ps), wk) in problem.points.iter().zip(&state.poses).zip(ws) {
        let mut block = PointBlock::new(point.readings.len());
        for (reading, whiten) in point.readings.iter().zip(wk) {
            let (h, dh) =
                field_and_pose_jacobian(&problem.sensors_m[reading.sensor], ps, problem.moment_am2);
            let (f, jg, jp) = field_block(&state.g[reading.sensor], &reading.v_rx, &h, &dh, whiten);
            let wt = block.add_field(&problem.field_loss, &f, &jp, &mut lin.objective);
            lin.v[reading.sensor] += jg.tr_mul(&jg) * wt;
            lin.bg[reading.sensor] += jg.tr_mul(&f) * wt;
            block.w.push((reading.sensor, jp.tr_mul(&jg) * wt));
        }
        block.add_prisms(problem, point, ps, &mut lin.objective);
        lin.points.push(block);
    }
    for (eta, g) in state.g.iter().enumerate() {
        let (row, res) = weighted_gauge(problem, gauge_w, eta, g);
        lin.v[eta] += row * row.transpose();
        lin.bg[eta] += row * res;
    }
    lin.pin_residual = scale_pin_residual(problem, &state.g, &mut lin.objective);
    lin
}

/// `S = V − Σ W_kᵀ U_k⁻¹ W_k`, `rhs = b_G − Σ W_kᵀ U_k⁻¹ b_k`, with the
/// diagonals of U and V scaled by `1 + λ` (Marquardt's damping).
fn reduce(problem: &JointProblem, lin: &Linearization, lambda: f64) -> Result<Reduced, SolveError> {
    let ns = lin.v.len();
    let n = G_PARAMS * ns;
    let mut s = DMatrix::<f64>::zeros(n, n);
    let mut rhs = DVector::<f64>::zeros(n);
    for (eta, (v, b)) in lin.v.iter().zip(&lin.bg).enumerate() {
        let mut v = *v;
        for i in 0..G_PARAMS {
            v[(i, i)] *= 1.0 + lambda;
        }
        s.fixed_view_mut::<18, 18>(G_PARAMS * eta, G_PARAMS * eta)
            .copy_from(&v);
        rhs.fixed_rows_mut::<18>(G_PARAMS * eta).copy_from(b);
    }
    let u_inv = eliminate_poses(problem, &lin.points, lambda, |ui, ub, w| {
        // T_b = U⁻¹ W_b once per sensor, then S_ab −= W_aᵀ T_b.
        let t: Vec<Mat6x18> = w.iter().map(|(_, wb)| ui * wb).collect();
        for (a, (ia, wa)) in w.iter().enumerate() {
            let mut r = rhs.fixed_rows_mut::<18>(G_PARAMS * ia);
            r -= wa.tr_mul(ub);
            for (b, (ib, _)) in w.iter().enumerate().skip(a) {
                let block = wa.tr_mul(&t[b]);
                let mut sab = s.fixed_view_mut::<18, 18>(G_PARAMS * ia, G_PARAMS * ib);
                sab -= block;
                if ia != ib {
                    let mut sba = s.fixed_view_mut::<18, 18>(G_PARAMS * ib, G_PARAMS * ia);
                    sba -= block.transpose();
                }
            }
        }
    })?;
    add_scale_pin(problem, lin.pin_residual, G_PARAMS, &mut s, &mut rhs);
    Ok(Reduced { s, rhs, u_inv })
}

/// One damped Gauss-Newton step.
struct Step {
    /// Per sensor, in the order of [`g_to_params`].
    dg: Vec<Vec18>,
    /// Per point, `(δr, δ)`.
    dp: Vec<Vector6<f64>>,
}

/// The step damped by λ: the reduced system in G solved, the poses
/// back-substituted.
fn damped_step(
    problem: &JointProblem,
    lin: &Linearization,
    lambda: f64,
) -> Result<Step, SolveError> {
    let red = reduce(problem, lin, lambda)?;
    let chol = red.s.cholesky().ok_or(SolveError::SingularReduced)?;
    let dg = -chol.solve(&red.rhs);
    let dg: Vec<Vec18> = (0..lin.v.len())
        .map(|eta| dg.fixed_rows::<18>(G_PARAMS * eta).into_owned())
        .collect();
    let dp = pose_steps(&lin.points, &red.u_inv, |eta, wk| wk * dg[eta]);
    Ok(Step { dg, dp })
}

/// The state moved by `step`, its positions clamped into `bounds`.
fn apply(state: &JointState, step: &Step, bounds: Option<&Bounds>) -> JointState {
    JointState {
        g: state
            .g
            .iter()
            .zip(&step.dg)
            .map(|(g, d)| params_to_g(&(g_to_params(g) + d)))
            .collect(),
        poses: moved_poses(&state.poses, &step.dp, bounds),
        room: None,
    }
}

/// Levenberg-Marquardt on the joint problem from `state`, which it leaves at
/// the solution (G in the gauge of `problem.gauge`), as [`search`] steers
/// it.
pub fn solve(
    problem: &JointProblem,
    state: &mut JointState,
    options: &SolveOptions,
) -> Result<SolveReport, SolveError> {
    check_shape(problem, state)?;
    // Every step's positions are clamped into the bounds; a start outside
    // them would make every candidate a jump back in that no damping
    // shortens, and the search would end where it began. The room's solver
    // shares the clamped start.
    clamp_positions(&mut state.poses, options.position_bounds_m.as_ref());
    if problem.room.is_some() {
        return super::room::solve(problem, state, options);
    }
    let tolerance = options.step_tolerance;
    search(
        problem,
        state,
        options,
        |s, gauge_w, ws| {
            let lin = linearize(problem, s, gauge_w, ws);
            (lin.objective, lin)
        },
        |lin, lambda| damped_step(problem, lin, lambda),
        apply,
        |s, step| {
            step.dg
                .iter()
                .zip(&s.g)
                .all(|(d, g)| d.norm() <= tolerance * g.norm())
                && step.dp.iter().all(|d| d.amax() <= tolerance)
        },
    )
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
    check_shape(problem, state)?;
    if problem.room.is_some() {
        let cov = super::room::covariance(problem, state)?;
        return Ok(JointCovariance {
            g: cov.g(state.g.len()),
            poses: cov.poses,
        });
    }
    let gauge_w = gauge_weights(problem);
    let ws = whitenings(problem, &state.g);
    let lin = linearize(problem, state, &gauge_w, &ws);
    let red = reduce(problem, &lin, 0.0)?;
    let n = G_PARAMS * state.g.len();
    let s_inv = red
        .s
        .cholesky()
        .ok_or(SolveError::SingularReduced)?
        .inverse();
    let cov_g = gauge_covariance(problem, &state.g, &s_inv, G_PARAMS);
    // Pose k: U⁻¹ + U⁻¹ W S⁻¹ Wᵀ U⁻¹.
    let poses = lin
        .points
        .iter()
        .zip(&red.u_inv)
        .zip(&problem.points)
        .map(|((block, ui), point)| {
            let mut t = DMatrix::<f64>::zeros(POSE_PARAMS, n);
            for (eta, wk) in &block.w {
                t.fixed_view_mut::<6, 18>(0, G_PARAMS * eta)
                    .copy_from(&(ui * wk));
            }
            pose_covariance(point, ui, &t, &s_inv)
        })
        .collect();
    Ok(JointCovariance { g: cov_g, poses })
}
