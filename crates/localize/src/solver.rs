//! The maximum-likelihood pose fit of eq. (38):
//! `min_x Σ_η min_α ‖G_η·V_η − H_η(x)·e^{jα_η}‖²`, with the phases removed
//! analytically by eq. (42) (variable projection) and the remaining five
//! degrees of freedom found by a fixed-size Levenberg-Marquardt search with
//! the exact analytic Jacobian of the projected residual.
//!
//! The normal is moved in its tangent plane (`n' = normalize(n + a·u + b·v)`)
//! rather than in (θ, φ), so poses at the poles are no harder than others.
//!
//! The fit is generic over the field model ([`FieldModel`]): model.md's point
//! dipole ([`FitProblem`], a real field) and the room's (crate::room_fit, a
//! complex one) are each a monomorphised instance of the same search.

use crate::pose::tangent_basis;
use crate::{CMatrix3, CVector3, Complex64, Pose};
use nalgebra::{Matrix5, SMatrix, Unit, Vector3, Vector5, Vector6};

/// The tangent basis `(u, v)` of a pose's normal.
pub type Basis = (Vector3<f64>, Vector3<f64>);
/// One sensor's six real residuals and their derivatives in `(x, y, z, a, b)`.
pub type Terms = (Vector6<f64>, SMatrix<f64, 6, 5>);

/// One sensor's contribution to a fit: where it is, its field estimate
/// `z = G·V_RX = (H + w)·e^{jα}` in the navigation frame, and the whitening
/// `W` of its noise (crate::noise): the fit minimises `‖W(z − H e^{jα})‖²`.
/// `None` is `W = I/σ`, model.md's cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub position_m: Vector3<f64>,
    pub field: CVector3,
    pub whitening: Option<CMatrix3>,
}

impl Observation {
    /// An observation with model.md's isotropic field noise.
    pub fn new(position_m: Vector3<f64>, field: CVector3) -> Self {
        Self {
            position_m,
            field,
            whitening: None,
        }
    }
}

/// Everything one pose fit needs besides its start.
#[derive(Debug, Clone, Copy)]
pub struct FitProblem<'a> {
    pub observations: &'a [Observation],
    pub moment_am2: f64,
    /// σ of each complex field component, A/m (model.md, "Noise level").
    pub sigma_a_per_m: f64,
}

/// Stopping rules of the search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverOptions {
    pub max_iterations: u32,
    /// Stop when a step moves the position by less than this, m.
    pub step_tolerance_m: f64,
    /// Stop when a step turns the normal by less than this, rad.
    pub step_tolerance_rad: f64,
    /// Stop when the cost falls by less than this fraction.
    pub cost_tolerance: f64,
    /// Stop when the Gauss-Newton step from the new pose would lower χ²
    /// (twice the cost) by less than this. That decrease is the step's
    /// squared length in units of its own σ (the Fisher information is
    /// twice `JᵀJ`), so 1e-3 stops within a thirtieth of a standard
    /// deviation of the minimum; 0 turns the rule off.
    pub decrease_tolerance: f64,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            step_tolerance_m: 1e-9,
            step_tolerance_rad: 1e-9,
            cost_tolerance: 1e-12,
            decrease_tolerance: 0.0,
        }
    }
}

impl SolverOptions {
    /// The default's rules and the Gauss-Newton rule at 1e-3 in χ²: a fit
    /// stops within a thirtieth of a standard deviation of the minimum,
    /// which adds a thousandth to the estimate's variance, after one step
    /// from a start a few σ away where the default takes five.
    pub fn statistical() -> Self {
        Self {
            decrease_tolerance: 1e-3,
            ..Self::default()
        }
    }
}

/// The result of one fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub pose: Pose,
    /// `Σ min_α ‖z − H e^{jα}‖² / σ²` at `pose` (model.md, "Cost of a fit").
    pub cost: f64,
    pub iterations: u32,
    /// The search met a stopping rule before running out of iterations.
    pub converged: bool,
}

/// `W·x` for a real `x`.
#[inline]
pub(crate) fn apply(w: &CMatrix3, x: &Vector3<f64>) -> CVector3 {
    CVector3::new(
        w[(0, 0)] * x[0] + w[(0, 1)] * x[1] + w[(0, 2)] * x[2],
        w[(1, 0)] * x[0] + w[(1, 1)] * x[1] + w[(1, 2)] * x[2],
        w[(2, 0)] * x[0] + w[(2, 1)] * x[1] + w[(2, 2)] * x[2],
    )
}

/// The forward model of a fit and of its bound: the model field `H` at each
/// observation's sensor for a pose, and its five pose columns
/// `∂H/∂(x, y, z, a, b)`, the normal moved along a tangent [`Basis`].
pub trait FieldModel: Sized {
    /// One sensor's model field: real for the point dipole, complex where a
    /// conductor's image is in it.
    type Field: ModelField;
    /// The observations, the moment and σ.
    fn problem(&self) -> &FitProblem<'_>;
    /// `H` at observation `i`'s sensor.
    fn field(&self, i: usize, pose: &Pose) -> Self::Field;
    /// `H` at observation `i`'s sensor with its pose columns.
    fn field_with_pose_columns(
        &self,
        i: usize,
        pose: &Pose,
        basis: &Basis,
    ) -> (Self::Field, [Self::Field; 5]);
    /// The fit from `start`: Levenberg-Marquardt on this field.
    fn fit(&self, start: &Pose, options: &SolverOptions) -> Fit {
        fit_lm(self, start, options)
    }
    /// The fit from nowhere: [`GlobalSearch::default`]'s search of the box.
    fn fit_global(&self, min_m: &Vector3<f64>, max_m: &Vector3<f64>, o: &SolverOptions) -> Fit {
        fit_pose_multistart(self, min_m, max_m, &GlobalSearch::default(), o)
    }
}

/// What a fit and a bound take from one sensor's model field `h` and its pose
/// columns `cols`, in the arithmetic of its kind.
pub trait ModelField: Sized {
    /// Real and imaginary parts of the six whitened, projected residuals
    /// `W(z·e^{-jα} − h)` and their derivative with respect to
    /// `(x, y, z, a, b)`, α following eq. (42): `α = arg((Wh)ᴴ(Wz))`;
    /// `W = I/σ` where the observation has no whitening.
    fn terms(obs: &Observation, h: &Self, cols: &[Self; 5], inv_sigma: f64) -> Terms;
    /// `min_α ‖W(z − h e^{jα})‖²`.
    fn cost(obs: &Observation, h: &Self, inv_sigma: f64) -> f64;
    /// One sensor's Fisher information with the whitening `W`:
    /// `F_αα = 2‖Wh‖²`, `F_pα = −2 Im((WJ)ᴴWh)` and the upper triangle of
    /// `F_pp = 2 Re((WJ)ᴴWJ)` (crate::bound).
    fn information(w: &CMatrix3, h: &Self, cols: &[Self; 5]) -> (f64, [f64; 5], Matrix5<f64>);
}

impl ModelField for Vector3<f64> {
    #[inline]
    fn terms(obs: &Observation, h: &Self, cols: &[Self; 5], inv_sigma: f64) -> Terms {
        match &obs.whitening {
            None => isotropic_terms(&obs.field, h, cols, inv_sigma),
            Some(w) => whitened_terms(w * obs.field, |x: &Vector3<f64>| apply(w, x), h, cols),
        }
    }

    fn cost(obs: &Observation, h: &Self, inv_sigma: f64) -> f64 {
        match &obs.whitening {
            None => crate::phase::phase_free_residual(h, &obs.field) * inv_sigma * inv_sigma,
            Some(w) => {
                let wz = w * obs.field;
                let wh = apply(w, h);
                (wz.norm_squared() + wh.norm_squared() - 2.0 * wh.dotc(&wz).norm_sqr().sqrt())
                    .max(0.0)
            }
        }
    }

    #[inline]
    fn information(w: &CMatrix3, h: &Self, cols: &[Self; 5]) -> (f64, [f64; 5], Matrix5<f64>) {
        // Every term is `(Wa)ᴴ(Wb) = aᵀ·WᴴW·b` of real vectors: with
        // `WᴴW = M + jN` (M symmetric, N antisymmetric) the information
        // takes real 3×3 products only, half the complex ones' work.
        let (m, n) = crate::bound::gram(w);
        let nh = n * h;
        let mcols = cols.map(|c| m * c);
        let mut f_pp = Matrix5::zeros();
        for i in 0..5 {
            for j in i..5 {
                f_pp[(i, j)] = 2.0 * cols[i].dot(&mcols[j]);
            }
        }
        let f_pa = std::array::from_fn(|i| -2.0 * cols[i].dot(&nh));
        (2.0 * h.dot(&(m * h)), f_pa, f_pp)
    }
}

impl ModelField for CVector3 {
    #[inline]
    fn terms(obs: &Observation, h: &Self, cols: &[Self; 5], inv_sigma: f64) -> Terms {
        match &obs.whitening {
            // W = I/σ: scalings, not the seven products of a 3×3 complex matrix.
            None => whitened_terms(
                obs.field * Complex64::new(inv_sigma, 0.0),
                |x: &CVector3| x * Complex64::new(inv_sigma, 0.0),
                h,
                cols,
            ),
            Some(w) => whitened_terms(w * obs.field, |x: &CVector3| w * x, h, cols),
        }
    }

    fn cost(obs: &Observation, h: &Self, inv_sigma: f64) -> f64 {
        let w = obs
            .whitening
            .unwrap_or_else(|| CMatrix3::identity() * Complex64::new(inv_sigma, 0.0));
        let wz = w * obs.field;
        let wh = w * h;
        (wz.norm_squared() + wh.norm_squared() - 2.0 * wh.dotc(&wz).norm()).max(0.0)
    }

    fn information(w: &CMatrix3, h: &Self, cols: &[Self; 5]) -> (f64, [f64; 5], Matrix5<f64>) {
        let wh = w * h;
        let wc = cols.map(|c| w * c);
        let mut f_pp = Matrix5::zeros();
        for i in 0..5 {
            for j in i..5 {
                f_pp[(i, j)] = 2.0 * wc[i].dotc(&wc[j]).re;
            }
        }
        let f_pa = std::array::from_fn(|i| -2.0 * wc[i].dotc(&wh).im);
        (2.0 * wh.norm_squared(), f_pa, f_pp)
    }
}

/// model.md's point dipole at each observation's position.
impl FieldModel for FitProblem<'_> {
    type Field = Vector3<f64>;
    fn problem(&self) -> &FitProblem<'_> {
        self
    }
    #[inline]
    fn field(&self, i: usize, pose: &Pose) -> Vector3<f64> {
        crate::dipole::field(&self.observations[i].position_m, pose, self.moment_am2)
    }
    #[inline]
    fn field_with_pose_columns(
        &self,
        i: usize,
        pose: &Pose,
        b: &Basis,
    ) -> (Vector3<f64>, [Vector3<f64>; 5]) {
        let p = &self.observations[i].position_m;
        crate::dipole::field_with_pose_columns(p, pose, self.moment_am2, &b.0, &b.1)
    }
}

/// [`ModelField::terms`] of a real field for `W = I/σ`, in real arithmetic: with a real model
/// field, `c = hᵀz`, and the residual's imaginary part is that of `z·e`.
#[inline]
fn isotropic_terms(
    z: &CVector3,
    h: &Vector3<f64>,
    cols: &[Vector3<f64>; 5],
    inv_sigma: f64,
) -> Terms {
    let c = z[0] * h[0] + z[1] * h[1] + z[2] * h[2];
    let c2 = c.norm_sqr();
    let e = if c2 > 0.0 {
        c.conj() / c2.sqrt()
    } else {
        Complex64::new(1.0, 0.0)
    };
    let ze = [z[0] * e, z[1] * e, z[2] * e];
    let mut res = Vector6::zeros();
    for i in 0..3 {
        res[i] = (ze[i].re - h[i]) * inv_sigma;
        res[i + 3] = ze[i].im * inv_sigma;
    }
    let mut jac = SMatrix::<f64, 6, 5>::zeros();
    for (k, dh) in cols.iter().enumerate() {
        // dα = Im(∂hᵀz / c) = Im(c̄·∂hᵀz) / |c|².
        let s = z[0] * dh[0] + z[1] * dh[1] + z[2] * dh[2];
        let d_alpha = if c2 > 0.0 {
            (c.re * s.im - c.im * s.re) / c2
        } else {
            0.0
        };
        for i in 0..3 {
            // ∂r = −j·dα·z·e − ∂h
            jac[(i, k)] = (d_alpha * ze[i].im - dh[i]) * inv_sigma;
            jac[(i + 3, k)] = -d_alpha * ze[i].re * inv_sigma;
        }
    }
    (res, jac)
}

/// [`ModelField::terms`] with a whitening matrix (crate::noise), from `wz = Wz`
/// and `whiten`, `x ↦ Wx`: for the point dipole's real model field, and for
/// the room's complex one (crate::room_fit).
#[inline(always)]
pub(crate) fn whitened_terms<H>(
    wz: CVector3,
    whiten: impl Fn(&H) -> CVector3,
    h: &H,
    cols: &[H; 5],
) -> Terms {
    let wh = whiten(h);
    let c = wh.dotc(&wz);
    // |c| as √|c|², not hypot: no overflow is possible at these magnitudes.
    let c2 = c.norm_sqr();
    let c_abs = c2.sqrt();
    let e = if c_abs > 0.0 {
        c.conj() / c_abs
    } else {
        Complex64::new(1.0, 0.0)
    };
    // 1/c as c̄/|c|²: one division for the five columns.
    let c_inv = if c2 > 0.0 {
        c.conj() / c2
    } else {
        Complex64::new(0.0, 0.0)
    };
    let wze = wz * e;
    let mut res = Vector6::zeros();
    for i in 0..3 {
        let r = wze[i] - wh[i];
        res[i] = r.re;
        res[i + 3] = r.im;
    }
    let mut jac = SMatrix::<f64, 6, 5>::zeros();
    for (k, dh) in cols.iter().enumerate() {
        let wdh = whiten(dh);
        // dα/dθ = Im((W∂h)ᴴ(Wz) / c): the phase follows the model.
        let d_alpha = (wdh.dotc(&wz) * c_inv).im;
        for i in 0..3 {
            // ∂r/∂θ = −j·Wz·e·dα/dθ − W∂h/∂θ
            let dr = Complex64::new(0.0, -d_alpha) * wze[i] - wdh[i];
            jac[(i, k)] = dr.re;
            jac[(i + 3, k)] = dr.im;
        }
    }
    (res, jac)
}

/// The cost at `pose`: model.md's `Σ min_α ‖z − H e^{jα}‖²/σ²`, each term
/// weighted by its observation's whitening where it has one.
pub fn cost<M: FieldModel>(model: &M, pose: &Pose) -> f64 {
    let problem = model.problem();
    let inv_sigma = problem.sigma_a_per_m.recip();
    let obs = problem.observations.iter().enumerate();
    obs.map(|(i, o)| M::Field::cost(o, &model.field(i, pose), inv_sigma))
        .sum()
}

/// The stacked projected residual vector (6 per sensor) and its Jacobian in
/// the local coordinates `(x, y, z, a, b)` around `pose`; for tests and for
/// callers that need the full matrices.
pub fn residuals_and_jacobian<M: FieldModel>(model: &M, pose: &Pose) -> (Vec<f64>, Vec<[f64; 5]>) {
    let (mut res, mut jac) = (Vec::new(), Vec::new());
    each_sensor_terms(model, pose, |r, j| {
        for i in 0..6 {
            res.push(r[i]);
            jac.push([j[(i, 0)], j[(i, 1)], j[(i, 2)], j[(i, 3)], j[(i, 4)]]);
        }
    });
    (res, jac)
}

/// [`ModelField::terms`] of every observation at `pose`, in order.
#[inline(always)]
fn each_sensor_terms<M: FieldModel>(
    model: &M,
    pose: &Pose,
    mut each: impl FnMut(&Vector6<f64>, &SMatrix<f64, 6, 5>),
) {
    let basis = tangent_basis(&pose.normal);
    let problem = model.problem();
    let inv_sigma = problem.sigma_a_per_m.recip();
    for (i, o) in problem.observations.iter().enumerate() {
        let (h, cols) = model.field_with_pose_columns(i, pose, &basis);
        let (r, j) = M::Field::terms(o, &h, &cols, inv_sigma);
        each(&r, &j);
    }
}

/// Move `pose` by the local step `(dx, dy, dz, a, b)`.
pub fn retract(pose: &Pose, step: &Vector5<f64>) -> Pose {
    let (u, v) = tangent_basis(&pose.normal);
    let n = pose.normal.into_inner() + u * step[3] + v * step[4];
    Pose {
        position_m: pose.position_m + Vector3::new(step[0], step[1], step[2]),
        normal: Unit::new_normalize(n),
    }
}

fn normal_equations<M: FieldModel>(model: &M, pose: &Pose) -> (f64, Matrix5<f64>, Vector5<f64>) {
    let mut jtj = Matrix5::zeros();
    let mut jtr = Vector5::zeros();
    let mut cost = 0.0;
    each_sensor_terms(model, pose, |r, j| {
        cost += r.norm_squared();
        add_normal(&mut jtj, &mut jtr, r, j);
    });
    mirror_upper(&mut jtj);
    (cost, jtj, jtr)
}

/// Adds one sensor's `Jᵀr` and the upper triangle of its `JᵀJ` (symmetric).
#[inline(always)]
pub(crate) fn add_normal(
    jtj: &mut Matrix5<f64>,
    jtr: &mut Vector5<f64>,
    r: &Vector6<f64>,
    j: &SMatrix<f64, 6, 5>,
) {
    for a in 0..5 {
        let ja = j.column(a);
        jtr[a] += ja.dot(r);
        for b in a..5 {
            jtj[(a, b)] += ja.dot(&j.column(b));
        }
    }
}

/// The lower triangle of a symmetric matrix from its upper one.
pub(crate) fn mirror_upper(m: &mut Matrix5<f64>) {
    for a in 0..5 {
        for b in 0..a {
            m[(a, b)] = m[(b, a)];
        }
    }
}

/// The fit from `start` with `model`'s own search: Levenberg-Marquardt for
/// the point dipole, the anchored surrogate for the room (crate::room_fit).
pub fn fit_pose<M: FieldModel>(model: &M, start: &Pose, options: &SolverOptions) -> Fit {
    model.fit(start, options)
}

/// Levenberg-Marquardt from `start` on `model`'s field at every step.
pub fn fit_lm<M: FieldModel>(model: &M, start: &Pose, options: &SolverOptions) -> Fit {
    let rule = stopping_rule(options);
    let out = crate::lm::minimize_seeing(
        *start,
        &lm_settings(options),
        |p| normal_equations(model, p),
        retract,
        |step, before, after, jtj, jtr| {
            rule(step, before, after)
                || (options.decrease_tolerance > 0.0
                    && gauss_newton_decrease(jtj, jtr) <= options.decrease_tolerance)
        },
    );
    Fit {
        pose: out.state,
        cost: out.cost,
        iterations: out.iterations,
        converged: out.converged,
    }
}

/// The χ² decrease `2·gᵀ(JᵀJ)⁻¹g` (`g = Jᵀr`) of the undamped
/// Gauss-Newton step from where `jtj`, `jtr` were taken; infinite where
/// `JᵀJ` is not positive definite.
fn gauss_newton_decrease(jtj: &Matrix5<f64>, jtr: &Vector5<f64>) -> f64 {
    jtj.cholesky()
        .map_or(f64::INFINITY, |ch| 2.0 * jtr.dot(&ch.solve(jtr)))
}

/// The damping of every pose fit.
pub(crate) fn lm_settings(options: &SolverOptions) -> crate::lm::LmSettings {
    crate::lm::LmSettings {
        max_iterations: options.max_iterations,
        initial_lambda: 1e-3,
        min_lambda: 1e-12,
        diagonal_floor: 1e-12,
    }
}

/// When a pose fit stops after an accepted step: the step is below both
/// tolerances, or the cost fell by less than its tolerance.
pub(crate) fn stopping_rule(
    options: &SolverOptions,
) -> impl Fn(&Vector5<f64>, f64, f64) -> bool + '_ {
    move |step: &Vector5<f64>, before: f64, after: f64| {
        let small_step = step.fixed_rows::<3>(0).norm() < options.step_tolerance_m
            && step.fixed_rows::<2>(3).norm() < options.step_tolerance_rad;
        small_step || before - after <= options.cost_tolerance * before.max(1e-300)
    }
}

/// How [`fit_pose_multistart`] searches a box: a grid of positions, each
/// with seven normals, and Levenberg-Marquardt from the best few.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GlobalSearch {
    /// Grid points along x, y and z.
    pub grid: [usize; 3],
    /// Local fits from the grid's lowest costs.
    pub starts: usize,
}

impl Default for GlobalSearch {
    fn default() -> Self {
        Self {
            grid: [6, 5, 4],
            starts: 8,
        }
    }
}

impl GlobalSearch {
    /// A grid no coarser than `spacing_m` over the box, at least the
    /// default's, with `starts` local fits.
    pub fn with_spacing(
        box_min_m: &Vector3<f64>,
        box_max_m: &Vector3<f64>,
        spacing_m: f64,
        starts: usize,
    ) -> Self {
        let d = Self::default();
        let size = box_max_m - box_min_m;
        Self {
            grid: std::array::from_fn(|i| d.grid[i].max((size[i] / spacing_m).ceil() as usize)),
            starts,
        }
    }
}

/// A coarse search over a box for a start when no prior pose is known
/// ([`FieldModel::fit_global`]; for the point dipole the cost on a grid of
/// positions × normals, then Levenberg-Marquardt from the best few, keeping
/// the best result).
pub fn fit_pose_global<M: FieldModel>(
    model: &M,
    box_min_m: &Vector3<f64>,
    box_max_m: &Vector3<f64>,
    options: &SolverOptions,
) -> Fit {
    model.fit_global(box_min_m, box_max_m, options)
}

/// A search of the box with the grid and the number of starts of `search`.
pub fn fit_pose_multistart<M: FieldModel>(
    problem: &M,
    box_min_m: &Vector3<f64>,
    box_max_m: &Vector3<f64>,
    search: &GlobalSearch,
    options: &SolverOptions,
) -> Fit {
    let grid = search.grid;
    let normals = [
        Vector3::new(1.0, 0.0, 0.0),
        Vector3::new(0.0, 1.0, 0.0),
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(1.0, 1.0, 1.0),
        Vector3::new(-1.0, 1.0, 1.0),
        Vector3::new(1.0, -1.0, 1.0),
        Vector3::new(-1.0, -1.0, 1.0),
    ];
    let mut candidates: Vec<(f64, Pose)> = Vec::new();
    for ix in 0..grid[0] {
        for iy in 0..grid[1] {
            for iz in 0..grid[2] {
                let f = Vector3::new(
                    (ix as f64 + 0.5) / grid[0] as f64,
                    (iy as f64 + 0.5) / grid[1] as f64,
                    (iz as f64 + 0.5) / grid[2] as f64,
                );
                let p = box_min_m + (box_max_m - box_min_m).component_mul(&f);
                for n in &normals {
                    let pose = Pose::new(p, *n);
                    candidates.push((cost(problem, &pose), pose));
                }
            }
        }
    }
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut best: Option<Fit> = None;
    for (_, start) in candidates.iter().take(search.starts.max(1)) {
        let fit = problem.fit(start, options);
        if best.as_ref().is_none_or(|b| fit.cost < b.cost) {
            best = Some(fit);
        }
    }
    best.unwrap_or(Fit {
        pose: Pose::new(*box_min_m, Vector3::z()),
        cost: f64::INFINITY,
        iterations: 0,
        converged: false,
    })
}
