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
//! back-substitutes, [`apply`] moves the state. The damping and the
//! stopping rules stay in [`solve`].

use super::problem::{
    G_PARAMS, JointProblem, JointState, Mat18, POSE_PARAMS, SolveError, SolveOptions, SolveReport,
    Vec18, g_to_params, params_to_g,
};
use super::residuals::{Mat6x18, field_and_pose_jacobian, field_block, prism_block, whitenings};
use localize::lm::{Damping, Ending, minimize_with};
use localize::{CMatrix3, Complex64};
use nalgebra::{DMatrix, DVector, Matrix6, Vector3, Vector6};

/// The reweighted Gauss-Newton system at one state.
struct Linearization {
    objective: f64,
    u: Vec<Matrix6<f64>>,
    bp: Vec<Vector6<f64>>,
    v: Vec<Mat18>,
    bg: Vec<Vec18>,
    /// Per point, the coupling `W_kη` of each sensor it has a reading of.
    w: Vec<Vec<(usize, Mat6x18)>>,
    /// The scale pin's `aᵀg − c`, where the problem has one.
    pin_residual: f64,
}

/// The gauge row of sensor η: `∂ Im tr(G_refᴴ G) / ∂params`.
pub(super) fn gauge_row(g_ref: &CMatrix3) -> Vec18 {
    let mut row = Vec18::zeros();
    for r in 0..3 {
        for c in 0..3 {
            // Im(conj(s)·g) = Re(s)·Im(g) − Im(s)·Re(g).
            let s = g_ref[(r, c)];
            row[2 * (3 * r + c)] = -s.im;
            row[2 * (3 * r + c) + 1] = s.re;
        }
    }
    row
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

/// Weigh the gauge row like one well-measured field residual, so that it
/// pins the phase without dwarfing or vanishing against the data.
pub(super) fn gauge_weights(problem: &JointProblem) -> Vec<f64> {
    // The field of the TX at 1 m sets the scale of a field residual.
    let h_scale = problem.moment_am2 / (4.0 * std::f64::consts::PI);
    problem
        .gauge
        .iter()
        .map(|g| h_scale / (problem.sigma_a_per_m * g.norm_squared().max(1e-300)))
        .collect()
}

fn linearize(
    problem: &JointProblem,
    state: &JointState,
    gauge_w: &[f64],
    ws: &[Vec<CMatrix3>],
) -> Linearization {
    let ns = problem.sensors_m.len();
    let inv_sigma_p = problem.prism_sigma_m.recip();
    let mut lin = Linearization {
        objective: 0.0,
        u: Vec::with_capacity(problem.points.len()),
        bp: Vec::with_capacity(problem.points.len()),
        v: vec![Mat18::zeros(); ns],
        bg: vec![Vec18::zeros(); ns],
        w: Vec::with_capacity(problem.points.len()),
        pin_residual: 0.0,
    };
    for ((point, ps), wk) in problem.points.iter().zip(&state.poses).zip(ws) {
        let mut u = Matrix6::zeros();
        let mut bp = Vector6::zeros();
        let mut w = Vec::with_capacity(point.readings.len());
        for (reading, whiten) in point.readings.iter().zip(wk) {
            let (h, dh) =
                field_and_pose_jacobian(&problem.sensors_m[reading.sensor], ps, problem.moment_am2);
            let (f, jg, jp) = field_block(&state.g[reading.sensor], &reading.v_rx, &h, &dh, whiten);
            let s = f.norm_squared();
            lin.objective += problem.field_loss.rho(s);
            let wt = problem.field_loss.weight(s);
            u += jp.tr_mul(&jp) * wt;
            bp += jp.tr_mul(&f) * wt;
            lin.v[reading.sensor] += jg.tr_mul(&jg) * wt;
            lin.bg[reading.sensor] += jg.tr_mul(&f) * wt;
            w.push((reading.sensor, jp.tr_mul(&jg) * wt));
        }
        match &point.prisms_m {
            Some(measured) => {
                let (q, j) = prism_block(ps, &problem.prism_offsets_m, measured, inv_sigma_p);
                let s = q.norm_squared();
                // ½: the prism coordinates are real with variance σ_p².
                lin.objective += 0.5 * problem.prism_loss.rho(s);
                let wt = 0.5 * problem.prism_loss.weight(s);
                u += j.tr_mul(&j) * wt;
                bp += j.tr_mul(&q) * wt;
            }
            None => {
                // Nothing sees the roll: keep it (its column is exactly zero,
                // so this fixes δ_z = 0 and touches nothing else).
                u[(5, 5)] += 1.0;
            }
        }
        lin.u.push(u);
        lin.bp.push(bp);
        lin.w.push(w);
    }
    for (eta, g) in state.g.iter().enumerate() {
        let row = gauge_row(&problem.gauge[eta]) * gauge_w[eta];
        let res = (problem.gauge[eta].adjoint() * g).trace().im * gauge_w[eta];
        lin.v[eta] += row * row.transpose();
        lin.bg[eta] += row * res;
    }
    if let Some(pin) = &problem.scale_pin {
        lin.pin_residual = pin.residual(&state.g);
        lin.objective += pin.weight * lin.pin_residual.powi(2);
    }
    lin
}

/// The Schur complement in G and the per-point factors it was built from.
struct Reduced {
    s: DMatrix<f64>,
    rhs: DVector<f64>,
    u_inv: Vec<Matrix6<f64>>,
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
    let mut u_inv = Vec::with_capacity(lin.u.len());
    for (k, (u, w)) in lin.u.iter().zip(&lin.w).enumerate() {
        let mut u = *u;
        for i in 0..POSE_PARAMS {
            u[(i, i)] *= 1.0 + lambda;
        }
        let ui = u
            .cholesky()
            .map(|c| c.inverse())
            .ok_or(SolveError::SingularPose {
                k: problem.points[k].k,
            })?;
        let ub = ui * lin.bp[k];
        // T_b = U⁻¹ W_b once per sensor, then S_ab −= W_aᵀ T_b.
        let t: Vec<Mat6x18> = w.iter().map(|(_, wb)| ui * wb).collect();
        for (a, (ia, wa)) in w.iter().enumerate() {
            let mut r = rhs.fixed_rows_mut::<18>(G_PARAMS * ia);
            r -= wa.tr_mul(&ub);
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
        u_inv.push(ui);
    }
    if let Some(pin) = &problem.scale_pin {
        // Rank one across every sensor's G: `w·a·aᵀ` and `w·a·(aᵀg − c)`.
        let a = DVector::from_iterator(n, pin.direction.iter().flat_map(|d| d.iter().copied()));
        s.ger(pin.weight, &a, &a, 1.0);
        rhs.axpy(pin.weight * lin.pin_residual, &a, 1.0);
    }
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
    let dp = lin
        .w
        .iter()
        .enumerate()
        .map(|(k, w)| {
            let mut b = lin.bp[k];
            for (eta, wk) in w {
                b += wk * dg[*eta];
            }
            -(red.u_inv[k] * b)
        })
        .collect();
    Ok(Step { dg, dp })
}

/// The state moved by `step`, its positions clamped into `bounds`.
fn apply(
    state: &JointState,
    step: &Step,
    bounds: Option<&(Vector3<f64>, Vector3<f64>)>,
) -> JointState {
    let mut next = JointState {
        g: state
            .g
            .iter()
            .zip(&step.dg)
            .map(|(g, d)| params_to_g(&(g_to_params(g) + d)))
            .collect(),
        poses: state
            .poses
            .iter()
            .zip(&step.dp)
            .map(|(p, d)| p.retract(d))
            .collect(),
        room: None,
    };
    if let Some((lo, hi)) = bounds {
        for p in &mut next.poses {
            p.position_m = p.position_m.sup(lo).inf(hi);
        }
    }
    next
}

/// Levenberg-Marquardt on the joint problem from `state`, which it leaves at
/// the solution (G in the gauge of `problem.gauge`).
///
/// Where readings carry ADC floors, their whitening depends on G: it is
/// held fixed during a search and recomputed from the new G for another,
/// [`SolveOptions::reweighting_rounds`] times at most (it settles after one
/// or two, as G moves by a fraction of a per cent).
pub fn solve(
    problem: &JointProblem,
    state: &mut JointState,
    options: &SolveOptions,
) -> Result<SolveReport, SolveError> {
    check_shape(problem, state)?;
    if problem.room.is_some() {
        return super::room::solve(problem, state, options);
    }
    // Every step's positions are clamped into the bounds; a start outside
    // them would make every candidate a jump back in that no damping
    // shortens, and the search would end where it began.
    if let Some((lo, hi)) = &options.position_bounds_m {
        for p in &mut state.poses {
            p.position_m = p.position_m.sup(lo).inf(hi);
        }
    }
    let weighted = problem
        .points
        .iter()
        .flat_map(|p| &p.readings)
        .any(|r| r.floor_v != Vector3::zeros());
    let rounds = if weighted {
        options.reweighting_rounds.max(1)
    } else {
        1
    };
    let mut report = SolveReport {
        objective: f64::NAN,
        iterations: 0,
        converged: false,
    };
    for _ in 0..rounds {
        let ws = whitenings(problem, &state.g);
        let r = levenberg_marquardt(problem, state, options, &ws)?;
        report = SolveReport {
            objective: r.objective,
            iterations: report.iterations + r.iterations,
            converged: r.converged,
        };
    }
    Ok(report)
}

/// One search at fixed whitenings `ws`, steered by `localize::lm`:
/// Marquardt's damping of the diagonals, raised from at least 1e-9 (a
/// system this size loses that much to rounding anyway).
fn levenberg_marquardt(
    problem: &JointProblem,
    state: &mut JointState,
    options: &SolveOptions,
    ws: &[Vec<CMatrix3>],
) -> Result<SolveReport, SolveError> {
    let gauge_w = gauge_weights(problem);
    let damping = Damping {
        max_iterations: options.max_iterations,
        initial_lambda: options.initial_lambda,
        min_lambda: 1e-12,
        raise_from: 1e-9,
    };
    let report = minimize_with(
        state,
        &damping,
        |s| {
            let lin = linearize(problem, s, &gauge_w, ws);
            (lin.objective, lin)
        },
        |s, lin, lambda| match damped_step(problem, lin, lambda) {
            Ok(step) => {
                let next = apply(s, &step, options.position_bounds_m.as_ref());
                Ok(Some((next, step)))
            }
            Err(SolveError::SingularReduced) => Ok(None),
            Err(e) => Err(e),
        },
        |s, step, before, after| {
            let small_step = step
                .dg
                .iter()
                .zip(&s.g)
                .all(|(d, g)| d.norm() <= options.step_tolerance * g.norm())
                && step.dp.iter().all(|d| d.amax() <= options.step_tolerance);
            small_step || before - after <= options.cost_tolerance * after
        },
    )?;
    if report.ending == Ending::Singular {
        return Err(SolveError::SingularReduced);
    }
    Ok(SolveReport {
        objective: report.cost,
        iterations: report.iterations,
        converged: report.converged,
    })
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
    let ns = state.g.len();
    let n = G_PARAMS * ns;
    let s_inv = red
        .s
        .cholesky()
        .ok_or(SolveError::SingularReduced)?
        .inverse();
    let mut p = DMatrix::<f64>::identity(n, n);
    for (eta, g) in state.g.iter().enumerate() {
        let d = g_to_params(&(g * Complex64::new(0.0, 1.0)));
        let row = gauge_row(&problem.gauge[eta]);
        let gd = row.dot(&d);
        if gd.abs() > 0.0 {
            let mut block = p.fixed_view_mut::<18, 18>(G_PARAMS * eta, G_PARAMS * eta);
            block -= d * row.transpose() / gd;
        }
    }
    let cov_g_penalised = &s_inv * 0.5;
    let cov_g = &p * &cov_g_penalised * p.transpose();
    // Symmetric to the last bit, so that its upper triangle is all of it.
    let cov_g = (&cov_g + cov_g.transpose()) * 0.5;
    // Pose k: U⁻¹ + U⁻¹ W S⁻¹ Wᵀ U⁻¹ (the phase direction does not reach
    // the poses, W·d = 0, so the penalty needs no projection here).
    let poses = lin
        .w
        .iter()
        .enumerate()
        .map(|(k, w)| {
            let ui = red.u_inv[k];
            let mut t = DMatrix::<f64>::zeros(POSE_PARAMS, n);
            for (eta, wk) in w {
                t.fixed_view_mut::<6, 18>(0, G_PARAMS * eta)
                    .copy_from(&(ui * wk));
            }
            let coupled = &t * &s_inv * t.transpose();
            let mut c = (ui + Matrix6::from_fn(|i, j| coupled[(i, j)])) * 0.5;
            if problem.points[k].prisms_m.is_none() {
                c.row_mut(5).fill(0.0);
                c.column_mut(5).fill(0.0);
            }
            c
        })
        .collect();
    Ok(JointCovariance { g: cov_g, poses })
}
