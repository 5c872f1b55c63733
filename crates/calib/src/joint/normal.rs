//! The one Schur-complement solver of the joint problem, for the point
//! dipole's unknowns ([`super::sparse_lm`], G alone) and the room's
//! ([`super::room`], G with each sensor's geometry and the conductors'
//! depths): the reweighted Gauss-Newton normal equations of eq. (36) with
//! the prisms, the poses' elimination by the Schur complement and their
//! back-substitution, the phase gauge of eq. (37) and the scale pin, the
//! reweighted Levenberg-Marquardt around the steps, and the covariance
//! with its gauge projection. What the reduced unknowns are ([`Unknowns`]:
//! a reading's Jacobian in them, the step's application, its size) and
//! where they lie ([`Layout`]) is each solver's; a reading's coupling to
//! them has a fixed width for G alone, so that the point dipole's products
//! are the fixed-size ones.
//!
//! Adding unknowns: a per-pose unknown widens `U_k` (and the pose step); a
//! per-sensor or shared unknown (a sensor's position, a conductor's image)
//! is a column of the reduced part, with its rows of `W_kη` from the field
//! block's Jacobian.

use super::problem::{
    FieldReading, G_PARAMS, JointProblem, JointState, Loss, POSE_PARAMS, PointData, PoseState,
    SolveError, SolveOptions, SolveReport, Vec18, g_to_params, params_to_g,
};
use super::residuals::{prism_block, whitenings};
use super::room::RoomState;
use localize::lm::{Damping, Ending, minimize_with};
use localize::{CMatrix3, Complex64};
use nalgebra::allocator::Allocator;
use nalgebra::{
    DMatrix, DVector, DefaultAllocator, Dim, Matrix, Matrix6, OMatrix, OVector, RawStorage, U1, U6,
    Vector3, Vector6,
};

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

/// A reading's coupling `W_kη` to the reduced unknowns, `J_poseᵀ J_reduced`:
/// 6 rows and `C` columns, its sensor's unknowns, then the shared ones.
pub(super) type Coupling<C> = OMatrix<f64, U6, C>;

/// Where the reduced unknowns lie: `per_sensor` of them for each of the
/// `sensors`, sensor after sensor (G first), then the `shared` ones (the
/// conductors' depths), to which every reading couples; and which of them
/// are held at zero.
pub(super) struct Layout {
    pub per_sensor: usize,
    pub sensors: usize,
    pub shared: usize,
    pub held: Vec<usize>,
}

impl Layout {
    /// The size of the reduced system.
    pub fn size(&self) -> usize {
        self.per_sensor * self.sensors + self.shared
    }

    /// Where the columns of a reading of sensor η go.
    pub fn indices(&self, eta: usize) -> impl Iterator<Item = usize> + '_ {
        let shared = self.per_sensor * self.sensors;
        (0..self.per_sensor)
            .map(move |c| self.per_sensor * eta + c)
            .chain(shared..shared + self.shared)
    }

    /// `op(m[i, j], block[a, b])` for `i`, `j` the places of a reading of
    /// sensor `rows` and of one of `cols`, of `blockᵀ` where `transpose`.
    fn scatter<R: Dim, C: Dim, S: RawStorage<f64, R, C>>(
        &self,
        m: &mut DMatrix<f64>,
        (rows, cols): (usize, usize),
        block: &Matrix<f64, R, C, S>,
        transpose: bool,
        op: impl Fn(&mut f64, f64),
    ) {
        // Per block, its sensor's part and the shared one, each a
        // contiguous run of rows (columns) of `m`.
        let (p, shared) = (self.per_sensor, self.per_sensor * self.sensors);
        let parts = |eta: usize| [(0, p * eta, p), (p, shared, self.shared)];
        for (b0, i0, nb) in parts(rows) {
            for (c0, j0, nc) in parts(cols) {
                let mut dst = m.view_mut((i0, j0), (nb, nc));
                if transpose {
                    let src = block.view((c0, b0), (nc, nb));
                    for c in 0..nc {
                        for b in 0..nb {
                            op(&mut dst[(b, c)], src[(c, b)]);
                        }
                    }
                } else {
                    dst.zip_apply(&block.view((b0, c0), (nb, nc)), |d, x| op(d, x));
                }
            }
        }
    }
}

/// The unknowns of the joint problem beside the poses, which make the
/// reduced system: G alone (the point dipole's), or G with each sensor's
/// geometry and the conductors' depths (the room's).
pub(super) trait Unknowns
where
    DefaultAllocator:
        Allocator<U6, Self::Width> + Allocator<Self::Width, Self::Width> + Allocator<Self::Width>,
{
    /// The width of a reading's [`Coupling`]: fixed for G alone, so that
    /// its products are the fixed-size ones.
    type Width: Dim;
    /// The reweighted Gauss-Newton system at `state` ([`linearize`]).
    fn linearize(&self, l: &Layout, s: &JointState, w: Weights) -> Linearization<Self::Width>;
    /// The room's unknowns of `state` moved by their rows of the step
    /// `dx`; none for G alone.
    fn moved_room(&self, _state: &JointState, _dx: &DVector<f64>) -> Option<RoomState> {
        None
    }
    /// Whether `dx` moves every unknown beside G by at most `tolerance`.
    fn small_room(&self, _dx: &DVector<f64>, _tolerance: f64) -> bool {
        true
    }
}

/// The gauge rows' weights and each reading's whitening.
pub(super) type Weights<'a> = (&'a [f64], &'a [Vec<CMatrix3>]);

/// The reweighted Gauss-Newton system at one state: the objective, per
/// point its pose block and couplings, the reduced block `V` and its
/// gradient, and the scale pin's `aᵀg − c` (0 without one).
pub(super) struct Linearization<C: Dim>
where
    DefaultAllocator: Allocator<U6, C> + Allocator<C, C> + Allocator<C>,
{
    pub objective: f64,
    pub points: Vec<PointBlock<Coupling<C>>>,
    pub v: DMatrix<f64>,
    pub bv: DVector<f64>,
    pub pin_residual: f64,
}

/// The system at `state`: per reading, `reading` gives its residual `f`,
/// its pose columns and its reduced ones (as [`Layout::indices`] places
/// them); then each sensor's gauge row, then `priors` (objective, `V`,
/// gradient), then the scale pin.
pub(super) fn linearize<C: Dim>(
    problem: &JointProblem,
    layout: &Layout,
    state: &JointState,
    (gauge_w, ws): Weights,
    mut reading: impl FnMut(
        &FieldReading,
        &PoseState,
        &CMatrix3,
    ) -> (Vector6<f64>, Matrix6<f64>, Coupling<C>),
    priors: impl FnOnce(&mut f64, &mut DMatrix<f64>, &mut DVector<f64>),
) -> Linearization<C>
where
    DefaultAllocator: Allocator<U6, C> + Allocator<C, C> + Allocator<C>,
{
    let n = layout.size();
    let mut lin = Linearization {
        objective: 0.0,
        points: Vec::with_capacity(problem.points.len()),
        v: DMatrix::zeros(n, n),
        bv: DVector::zeros(n),
        pin_residual: 0.0,
    };
    for ((point, ps), wk) in problem.points.iter().zip(&state.poses).zip(ws) {
        let mut block = PointBlock::new(point.readings.len());
        for (r, whiten) in point.readings.iter().zip(wk) {
            let (f, jp, jr) = reading(r, ps, whiten);
            let wt = block.add_field(&problem.field_loss, &f, &jp, &mut lin.objective);
            let eta = r.sensor;
            let jtj = jr.tr_mul(&jr);
            layout.scatter(&mut lin.v, (eta, eta), &jtj, false, |m, x| *m += x * wt);
            let jtf = jr.tr_mul(&f);
            for (a, i) in layout.indices(eta).enumerate() {
                lin.bv[i] += jtf[a] * wt;
            }
            block.w.push((eta, jp.tr_mul(&jr) * wt));
        }
        block.add_prisms(problem, point, ps, &mut lin.objective);
        lin.points.push(block);
    }
    for (eta, g) in state.g.iter().enumerate() {
        let (row, res) = weighted_gauge(problem, gauge_w, eta, g);
        let o = layout.per_sensor * eta;
        let mut v = lin.v.view_mut((o, o), (G_PARAMS, G_PARAMS));
        v += row * row.transpose();
        let mut b = lin.bv.rows_mut(o, G_PARAMS);
        b += row * res;
    }
    priors(&mut lin.objective, &mut lin.v, &mut lin.bv);
    lin.pin_residual = scale_pin_residual(problem, &state.g, &mut lin.objective);
    lin
}

/// The Schur complement in the reduced unknowns and the per-point factors
/// it was built from.
struct Reduced {
    s: DMatrix<f64>,
    rhs: DVector<f64>,
    u_inv: Vec<Matrix6<f64>>,
}

/// `S = V − Σ W_kᵀ U_k⁻¹ W_k`, `rhs = b − Σ W_kᵀ U_k⁻¹ b_k`, with the
/// diagonals of U and V scaled by `1 + λ` (Marquardt's damping), the scale
/// pin (rank one across every sensor's G) added, and each held unknown a
/// constant: eliminating the poses and dropping its row and column
/// commute, so it drops out here, its step zero.
fn reduce<C: Dim>(
    problem: &JointProblem,
    layout: &Layout,
    lin: &Linearization<C>,
    lambda: f64,
) -> Result<Reduced, SolveError>
where
    DefaultAllocator: Allocator<U6, C> + Allocator<C, C> + Allocator<C>,
{
    let mut s = lin.v.clone();
    for i in 0..s.nrows() {
        s[(i, i)] *= 1.0 + lambda;
    }
    let mut rhs = lin.bv.clone();
    let mut u_inv = Vec::with_capacity(lin.points.len());
    for (point, block) in problem.points.iter().zip(&lin.points) {
        let mut u = block.u;
        for i in 0..POSE_PARAMS {
            u[(i, i)] *= 1.0 + lambda;
        }
        let ui = u
            .cholesky()
            .map(|c| c.inverse())
            .ok_or(SolveError::SingularPose { k: point.k })?;
        let ub = ui * block.b;
        // T_b = U⁻¹ W_b once per reading, then S_ab −= W_aᵀ T_b.
        let t: Vec<Coupling<C>> = block.w.iter().map(|(_, wb)| ui * wb).collect();
        for (a, (ia, wa)) in block.w.iter().enumerate() {
            let r = wa.tr_mul(&ub);
            for (c, i) in layout.indices(*ia).enumerate() {
                rhs[i] -= r[c];
            }
            for (b, (ib, _)) in block.w.iter().enumerate().skip(a) {
                let sab = wa.tr_mul(&t[b]);
                layout.scatter(&mut s, (*ia, *ib), &sab, false, |m, x| *m -= x);
                if a != b {
                    layout.scatter(&mut s, (*ib, *ia), &sab, true, |m, x| *m -= x);
                }
            }
        }
        u_inv.push(ui);
    }
    if let Some(pin) = &problem.scale_pin {
        let mut a = DVector::<f64>::zeros(s.nrows());
        for (eta, d) in pin.direction.iter().enumerate() {
            a.rows_mut(layout.per_sensor * eta, G_PARAMS).copy_from(d);
        }
        s.ger(pin.weight, &a, &a, 1.0);
        rhs.axpy(pin.weight * lin.pin_residual, &a, 1.0);
    }
    for &i in &layout.held {
        s.row_mut(i).fill(0.0);
        s.column_mut(i).fill(0.0);
        s[(i, i)] = 1.0;
        rhs[i] = 0.0;
    }
    Ok(Reduced { s, rhs, u_inv })
}

/// The step damped by λ: the reduced system solved, the poses
/// back-substituted, `δp_k = −U_k⁻¹ (b_k + Σ_η W_kη δx_η)`.
fn damped_step<C: Dim>(
    problem: &JointProblem,
    layout: &Layout,
    lin: &Linearization<C>,
    lambda: f64,
) -> Result<(DVector<f64>, Vec<Vector6<f64>>), SolveError>
where
    DefaultAllocator: Allocator<U6, C> + Allocator<C, C> + Allocator<C>,
{
    let red = reduce(problem, layout, lin, lambda)?;
    let chol = red.s.cholesky().ok_or(SolveError::SingularReduced)?;
    let dx = -chol.solve(&red.rhs);
    let dp = lin
        .points
        .iter()
        .zip(&red.u_inv)
        .map(|(block, ui)| {
            let mut b = block.b;
            for (eta, wk) in &block.w {
                let x = OVector::<f64, C>::from_iterator_generic(
                    wk.shape_generic().1,
                    U1,
                    layout.indices(*eta).map(|i| dx[i]),
                );
                b += wk * x;
            }
            -(ui * b)
        })
        .collect();
    Ok((dx, dp))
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

/// The covariances at a solution: of every reduced unknown, of every G
/// alone (18 per sensor), and of each pose.
pub(super) type Covariances = (DMatrix<f64>, DMatrix<f64>, Vec<Matrix6<f64>>);

/// The solve and the covariance of one problem, behind one type, so that
/// the choice of its unknowns is made once.
pub(super) trait Solver {
    fn solve(
        &self,
        state: &mut JointState,
        options: &SolveOptions,
    ) -> Result<SolveReport, SolveError>;
    fn covariance(&self, state: &JointState) -> Result<Covariances, SolveError>;
}

/// The one Schur-complement solver: a problem, where its reduced unknowns
/// lie, and what they are.
pub(super) struct Schur<'a, U> {
    pub problem: &'a JointProblem,
    pub layout: Layout,
    pub unknowns: U,
}

impl<U: Unknowns> Solver for Schur<'_, U>
where
    DefaultAllocator: Allocator<U6, U::Width> + Allocator<U::Width, U::Width> + Allocator<U::Width>,
{
    /// Levenberg-Marquardt on the joint problem from `state` in `unknowns`,
    /// which it leaves at the solution.
    ///
    /// Where readings carry ADC floors, their whitening depends on G: it is
    /// held fixed during a search and recomputed from the new G for another,
    /// [`SolveOptions::reweighting_rounds`] times at most (it settles after one
    /// or two, as G moves by a fraction of a per cent). Each search is steered
    /// by `localize::lm`: Marquardt's damping of the diagonals, raised from at
    /// least 1e-9 (a system this size loses that much to rounding anyway); a
    /// singular reduced system asks for more damping.
    fn solve(
        &self,
        state: &mut JointState,
        options: &SolveOptions,
    ) -> Result<SolveReport, SolveError> {
        let (problem, layout, unknowns) = (self.problem, &self.layout, &self.unknowns);
        let tolerance = options.step_tolerance;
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
                |s| {
                    let lin = unknowns.linearize(layout, s, (&gauge_w, &ws));
                    (lin.objective, lin)
                },
                |s, lin, lambda| match damped_step(problem, layout, lin, lambda) {
                    Ok((dx, dp)) => {
                        let stride = layout.per_sensor;
                        let next = JointState {
                            g: (s.g.iter().enumerate())
                                .map(|(eta, g)| {
                                    params_to_g(
                                        &(g_to_params(g) + dx.fixed_rows::<18>(stride * eta)),
                                    )
                                })
                                .collect(),
                            poses: moved_poses(&s.poses, &dp, options.position_bounds_m.as_ref()),
                            room: unknowns.moved_room(s, &dx),
                        };
                        Ok(Some((next, (dx, dp))))
                    }
                    Err(SolveError::SingularReduced) => Ok(None),
                    Err(e) => Err(e),
                },
                |s, (dx, dp), before, after| {
                    let stride = layout.per_sensor;
                    let small_g = s.g.iter().enumerate().all(|(eta, g)| {
                        dx.rows(stride * eta, G_PARAMS).norm() <= tolerance * g.norm()
                    });
                    (small_g
                        && unknowns.small_room(dx, tolerance)
                        && dp.iter().all(|d| d.amax() <= tolerance))
                        || before - after <= options.cost_tolerance * after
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

    /// The inverse Fisher information at `state` (a solution), `(2N)⁻¹` with
    /// the losses' weights: of every reduced unknown, in the phase gauge
    /// ([`gauge_covariance`]; a held unknown's rows zero), and of each pose
    /// ([`pose_covariance`]).
    fn covariance(&self, state: &JointState) -> Result<Covariances, SolveError> {
        let (problem, layout) = (self.problem, &self.layout);
        let gauge_w = gauge_weights(problem);
        let ws = whitenings(problem, &state.g);
        let lin = self.unknowns.linearize(layout, state, (&gauge_w, &ws));
        let red = reduce(problem, layout, &lin, 0.0)?;
        let n = red.s.nrows();
        let mut s_inv = red
            .s
            .cholesky()
            .ok_or(SolveError::SingularReduced)?
            .inverse();
        for &i in &layout.held {
            s_inv.row_mut(i).fill(0.0);
            s_inv.column_mut(i).fill(0.0);
        }
        let reduced = gauge_covariance(problem, &state.g, &s_inv, layout.per_sensor);
        // Pose k: U⁻¹ + U⁻¹ W S⁻¹ Wᵀ U⁻¹.
        let poses = lin
            .points
            .iter()
            .zip(&red.u_inv)
            .zip(&problem.points)
            .map(|((block, ui), point)| {
                let mut t = DMatrix::<f64>::zeros(POSE_PARAMS, n);
                for (eta, wk) in &block.w {
                    let tk = ui * wk;
                    for (c, i) in layout.indices(*eta).enumerate() {
                        for r in 0..POSE_PARAMS {
                            t[(r, i)] += tk[(r, c)];
                        }
                    }
                }
                pose_covariance(point, ui, &t, &s_inv)
            })
            .collect();
        let g = g_block(&reduced, layout.per_sensor, state.g.len());
        Ok((reduced, g, poses))
    }
}

/// The covariance of every G alone (18 per sensor) from one of the reduced
/// unknowns, where sensor η's G starts at row `stride·η`.
pub(super) fn g_block(reduced: &DMatrix<f64>, stride: usize, sensors: usize) -> DMatrix<f64> {
    DMatrix::from_fn(G_PARAMS * sensors, G_PARAMS * sensors, |i, j| {
        let (a, b) = (i / G_PARAMS, j / G_PARAMS);
        reduced[(stride * a + i % G_PARAMS, stride * b + j % G_PARAMS)]
    })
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
