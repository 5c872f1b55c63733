//! What the two solvers of the joint problem share, the point dipole's
//! ([`super::sparse_lm`]) and the room's ([`super::room`]): a point's 6×6
//! pose block of the reweighted Gauss-Newton normal equations of eq. (36)
//! with its prisms, the poses' elimination by the Schur complement and
//! their back-substitution, the phase gauge of eq. (37) and the scale pin,
//! the reweighted Levenberg-Marquardt around a solver's steps, and the
//! covariance's gauge projection. What the reduced unknowns are, and where
//! their blocks lie in the reduced system, stays with each solver.

use super::problem::{
    G_PARAMS, JointProblem, JointState, Loss, POSE_PARAMS, PointData, PoseState, SolveError,
    SolveOptions, SolveReport, Vec18, g_to_params,
};
use super::residuals::{prism_block, whitenings};
use localize::lm::{Damping, Ending, minimize_with};
use localize::{CMatrix3, Complex64};
use nalgebra::{DMatrix, DVector, Matrix6, Vector3, Vector6};

/// The poses' box, `(min, max)` corners ([`SolveOptions::position_bounds_m`]).
pub(super) type Bounds = (Vector3<f64>, Vector3<f64>);

/// One point's rows of the normal equations: its pose's `U_k` and `b_k`,
/// and per reading its sensor and the coupling `W_kη` to the reduced
/// unknowns, in the layout of the solver (`W`).
pub(super) struct PointBlock<W> {
    pub u: Matrix6<f64>,
    pub b: Vector6<f64>,
    pub w: Vec<(usize, W)>,
}

impl<W> PointBlock<W> {
    pub fn new(readings: usize) -> Self {
        Self {
            u: Matrix6::zeros(),
            b: Vector6::zeros(),
            w: Vec::with_capacity(readings),
        }
    }

    /// Adds a field residual `f` with pose columns `jp`, its loss to
    /// `objective`; the weight `ρ'` it returns is the one its reduced
    /// terms take too.
    pub fn add_field(
        &mut self,
        loss: &Loss,
        f: &Vector6<f64>,
        jp: &Matrix6<f64>,
        objective: &mut f64,
    ) -> f64 {
        let s = f.norm_squared();
        *objective += loss.rho(s);
        let wt = loss.weight(s);
        self.u += jp.tr_mul(jp) * wt;
        self.b += jp.tr_mul(f) * wt;
        wt
    }

    /// Adds the point's prisms, their loss to `objective`.
    pub fn add_prisms(
        &mut self,
        problem: &JointProblem,
        point: &PointData,
        ps: &PoseState,
        objective: &mut f64,
    ) {
        match &point.prisms_m {
            Some(measured) => {
                let inv_sigma_p = problem.prism_sigma_m.recip();
                let (q, j) = prism_block(ps, &problem.prism_offsets_m, measured, inv_sigma_p);
                let s = q.norm_squared();
                // ½: the prism coordinates are real with variance σ_p².
                *objective += 0.5 * problem.prism_loss.rho(s);
                let wt = 0.5 * problem.prism_loss.weight(s);
                self.u += j.tr_mul(&j) * wt;
                self.b += j.tr_mul(&q) * wt;
            }
            None => {
                // Nothing sees the roll: keep it (its column is exactly zero,
                // so this fixes δ_z = 0 and touches nothing else).
                self.u[(5, 5)] += 1.0;
            }
        }
    }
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

/// Sensor η's weighted gauge row and residual `Im tr(G_refᴴ G)` at `g`.
pub(super) fn weighted_gauge(
    problem: &JointProblem,
    gauge_w: &[f64],
    eta: usize,
    g: &CMatrix3,
) -> (Vec18, f64) {
    let row = gauge_row(&problem.gauge[eta]) * gauge_w[eta];
    let res = (problem.gauge[eta].adjoint() * g).trace().im * gauge_w[eta];
    (row, res)
}

/// The scale pin's `aᵀg − c` at `g`, its penalty added to `objective`; 0
/// where the problem has no pin.
pub(super) fn scale_pin_residual(
    problem: &JointProblem,
    g: &[CMatrix3],
    objective: &mut f64,
) -> f64 {
    match &problem.scale_pin {
        Some(pin) => {
            let residual = pin.residual(g);
            *objective += pin.weight * residual.powi(2);
            residual
        }
        None => 0.0,
    }
}

/// The Schur complement in a solver's reduced unknowns and the per-point
/// factors it was built from.
pub(super) struct Reduced {
    pub s: DMatrix<f64>,
    pub rhs: DVector<f64>,
    pub u_inv: Vec<Matrix6<f64>>,
}

/// Eliminates every point's pose: its `U_k⁻¹` with the diagonal scaled by
/// `1 + λ` (Marquardt's damping), handed with `U_k⁻¹ b_k` and the point's
/// couplings to `subtract`, which takes `W_kᵀ U_k⁻¹ W_k` and
/// `W_kᵀ U_k⁻¹ b_k` from the reduced system. Returns every `U_k⁻¹`.
pub(super) fn eliminate_poses<W>(
    problem: &JointProblem,
    points: &[PointBlock<W>],
    lambda: f64,
    mut subtract: impl FnMut(&Matrix6<f64>, &Vector6<f64>, &[(usize, W)]),
) -> Result<Vec<Matrix6<f64>>, SolveError> {
    let mut u_inv = Vec::with_capacity(points.len());
    for (point, block) in problem.points.iter().zip(points) {
        let mut u = block.u;
        for i in 0..POSE_PARAMS {
            u[(i, i)] *= 1.0 + lambda;
        }
        let ui = u
            .cholesky()
            .map(|c| c.inverse())
            .ok_or(SolveError::SingularPose { k: point.k })?;
        subtract(&ui, &(ui * block.b), &block.w);
        u_inv.push(ui);
    }
    Ok(u_inv)
}

/// Adds the scale pin, rank one across every sensor's G (`w·a·aᵀ` and
/// `w·a·(aᵀg − c)`), to the reduced system, where sensor η's G starts at
/// row `stride·η`.
pub(super) fn add_scale_pin(
    problem: &JointProblem,
    pin_residual: f64,
    stride: usize,
    s: &mut DMatrix<f64>,
    rhs: &mut DVector<f64>,
) {
    if let Some(pin) = &problem.scale_pin {
        let mut a = DVector::<f64>::zeros(s.nrows());
        for (eta, d) in pin.direction.iter().enumerate() {
            a.rows_mut(stride * eta, G_PARAMS).copy_from(d);
        }
        s.ger(pin.weight, &a, &a, 1.0);
        rhs.axpy(pin.weight * pin_residual, &a, 1.0);
    }
}

/// The poses back-substituted, `δp_k = −U_k⁻¹ (b_k + Σ_η W_kη δx_η)`, with
/// `w_dx(η, W_kη)` the product of a coupling with its unknowns' step.
pub(super) fn pose_steps<W>(
    points: &[PointBlock<W>],
    u_inv: &[Matrix6<f64>],
    mut w_dx: impl FnMut(usize, &W) -> Vector6<f64>,
) -> Vec<Vector6<f64>> {
    points
        .iter()
        .zip(u_inv)
        .map(|(block, ui)| {
            let mut b = block.b;
            for (eta, wk) in &block.w {
                b += w_dx(*eta, wk);
            }
            -(ui * b)
        })
        .collect()
}

/// Every position clamped into `bounds`.
pub(super) fn clamp_positions(poses: &mut [PoseState], bounds: Option<&Bounds>) {
    if let Some((lo, hi)) = bounds {
        for p in poses {
            p.position_m = p.position_m.sup(lo).inf(hi);
        }
    }
}

/// Every pose moved by its step, its position clamped into `bounds`.
pub(super) fn moved_poses(
    poses: &[PoseState],
    dp: &[Vector6<f64>],
    bounds: Option<&Bounds>,
) -> Vec<PoseState> {
    let mut next: Vec<PoseState> = poses.iter().zip(dp).map(|(p, d)| p.retract(d)).collect();
    clamp_positions(&mut next, bounds);
    next
}

/// Levenberg-Marquardt on the joint problem from `state`, which it leaves
/// at the solution.
///
/// Where readings carry ADC floors, their whitening depends on G: it is
/// held fixed during a search and recomputed from the new G for another,
/// [`SolveOptions::reweighting_rounds`] times at most (it settles after one
/// or two, as G moves by a fraction of a per cent). Each search is steered
/// by `localize::lm`: Marquardt's damping of the diagonals, raised from at
/// least 1e-9 (a system this size loses that much to rounding anyway).
///
/// The solver gives `linearize(state, gauge weights, whitenings)`, the
/// objective and its system; `damped_step(system, λ)`, where
/// [`SolveError::SingularReduced`] asks for more damping; `apply(state,
/// step, bounds)`; and `small_step(state, step)`, whether a step moves
/// every unknown by less than [`SolveOptions::step_tolerance`].
pub(super) fn search<L, D>(
    problem: &JointProblem,
    state: &mut JointState,
    options: &SolveOptions,
    linearize: impl Fn(&JointState, &[f64], &[Vec<CMatrix3>]) -> (f64, L),
    damped_step: impl Fn(&L, f64) -> Result<D, SolveError>,
    apply: impl Fn(&JointState, &D, Option<&Bounds>) -> JointState,
    small_step: impl Fn(&JointState, &D) -> bool,
) -> Result<SolveReport, SolveError> {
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
    let gauge_w = gauge_weights(problem);
    let damping = Damping {
        max_iterations: options.max_iterations,
        initial_lambda: options.initial_lambda,
        min_lambda: 1e-12,
        raise_from: 1e-9,
    };
    for _ in 0..rounds {
        let ws = whitenings(problem, &state.g);
        let r = minimize_with(
            state,
            &damping,
            |s| linearize(s, &gauge_w, &ws),
            |s, lin, lambda| match damped_step(lin, lambda) {
                Ok(step) => {
                    let next = apply(s, &step, options.position_bounds_m.as_ref());
                    Ok(Some((next, step)))
                }
                Err(SolveError::SingularReduced) => Ok(None),
                Err(e) => Err(e),
            },
            |s, step, before, after| {
                small_step(s, step) || before - after <= options.cost_tolerance * after
            },
        )?;
        if r.ending == Ending::Singular {
            return Err(SolveError::SingularReduced);
        }
        report = SolveReport {
            objective: r.cost,
            iterations: report.iterations + r.iterations,
            converged: r.converged,
        };
    }
    Ok(report)
}

/// The covariance of the reduced unknowns from `S⁻¹` (the penalised
/// inverse), `P·(S⁻¹/2)·Pᵀ` symmetric to the last bit: with
/// `d_η = vec(j·G_η)` the phase direction (`J·d_η = 0` exactly) and `g_η`
/// the gauge row, `P = I − Σ d_η g_ηᵀ / (g_ηᵀ d_η)` removes the penalty's
/// arbitrary variance along `d_η` and nothing else. Sensor η's G starts at
/// row `stride·η`.
pub(super) fn gauge_covariance(
    problem: &JointProblem,
    g: &[CMatrix3],
    s_inv: &DMatrix<f64>,
    stride: usize,
) -> DMatrix<f64> {
    let n = s_inv.nrows();
    let mut p = DMatrix::<f64>::identity(n, n);
    for (eta, g) in g.iter().enumerate() {
        let d = g_to_params(&(g * Complex64::new(0.0, 1.0)));
        let row = gauge_row(&problem.gauge[eta]);
        let gd = row.dot(&d);
        if gd.abs() > 0.0 {
            let mut block = p.fixed_view_mut::<18, 18>(stride * eta, stride * eta);
            block -= d * row.transpose() / gd;
        }
    }
    let cov = &p * (s_inv * 0.5) * p.transpose();
    // Symmetric to the last bit, so that its upper triangle is all of it.
    (&cov + cov.transpose()) * 0.5
}

/// A pose's covariance `(U⁻¹ + T S⁻¹ Tᵀ)/2` with `T = U⁻¹ W` over the
/// reduced unknowns (the phase direction does not reach the poses,
/// `W·d = 0`, so the penalty needs no projection here); a point without
/// prisms has its roll held, so row and column 5 are zero.
pub(super) fn pose_covariance(
    point: &PointData,
    ui: &Matrix6<f64>,
    t: &DMatrix<f64>,
    s_inv: &DMatrix<f64>,
) -> Matrix6<f64> {
    let coupled = t * s_inv * t.transpose();
    let mut c = (ui + Matrix6::from_fn(|i, j| coupled[(i, j)])) * 0.5;
    if point.prisms_m.is_none() {
        c.row_mut(5).fill(0.0);
        c.column_mut(5).fill(0.0);
    }
    c
}
