//! The joint problem in a real room (room.md): the field model is
//! `localize::room` (loop TX, finite coils, coil centres, conductors as
//! complex images) instead of eq. (1) at the surveyed positions, and the
//! room's unknowns are estimated with every G and every calibration pose.
//!
//! # Unknowns
//! Per sensor η, 30 real parameters: its G (18, as [`super::problem`]), the
//! correction δ_η of its surveyed position (3) and the centres `o_ηi` of its
//! three coils in its body frame, relative to the position (9). Per
//! conductor, its complex depth `p = exp(ℓ)`, `ℓ = ln|p| + j·arg p` (2):
//! every value of ℓ with `|Im ℓ| < π/2` is a depth with `Re p > 0`, which
//! the physics requires, so the solver moves freely in ℓ and only the phase
//! is clamped (at ±(π/2 − 10⁻³)). A good conductor has `arg p = −π/4`
//! exactly; the phase is left free so that a χ² test can tell a model that
//! does not fit. Every p starts at [`START_SKIN_DEPTH_M`] (a skin depth of
//! 1 m, `p = δ(1 − j)/2`, ferroconcrete at 125 kHz) unless the room model
//! carries a non-zero start; the field is smooth in ℓ, and a search from it
//! reaches the depths of the office's slab (0.36 − 0.36j m) in a few steps.
//!
//! # Priors, and the gauge they fix
//! The field sees each coil at its centre `r_η + δ_η + R_nb·o_ηi`: the data
//! fix those nine coordinates per sensor, not the twelve unknowns. The
//! split between δ_η and the offsets is a three-dimensional gauge the data
//! cannot fix, so both get a prior: δ_η ~ N(0, σ_s²) with σ_s the survey's
//! accuracy (rig.toml's `[room] survey_sigma_m`, default
//! [`DEFAULT_SURVEY_SIGMA_M`]), and every offset coordinate ~ N(0, σ_o²)
//! with σ_o a fraction of a coil's radius (`[room] coil_offset_sigma_m`,
//! default [`DEFAULT_OFFSET_SIGMA_M`]). The priors enter the likelihood as
//! observations (`½(δ/σ_s)²`, `½(o/σ_o)²`) and the χ² test counts them as
//! such. The conductors' depths get no prior: poses at several heights fix
//! them (room.md, "Identifiability"). G's common phase keeps its gauge row.
//!
//! # Which geometry is estimated
//! [`GeometryUnknowns`] says which of the geometry unknowns a solve moves:
//! all of them, each sensor's position alone (its coils at that position),
//! or none (the survey and concentric coils as rig.toml has them). The
//! others stay at zero and drop out of the normal equations, the
//! covariance and the bound. [`crate::joint::calibrate_joint_room`] solves
//! with all of them, then keeps the simplest set that a likelihood-ratio
//! test cannot tell from it: unknowns that are zero within their
//! uncertainty still cost accuracy (each adds its variance to every pose),
//! and a room whose coils are concentric and whose survey is good would
//! otherwise come out worse than the point-dipole calibration of the same
//! capture.
//!
//! # Jacobian
//! The pose columns are `localize::room`'s analytic ones. The geometry and
//! depth columns are central differences of `RoomModel::sensor_field`: a
//! coil's flux mean depends on its own centre only, so six evaluations (the
//! position moved ±h along each axis) give every coil's 3×3 gradient, and
//! from it the columns of δ and of all nine offsets; the field is
//! holomorphic in p, so two evaluations with p moved by ±h give `∂H/∂p`,
//! and `∂H/∂ℓ = p·∂H/∂p`. With h = 10⁻⁴ m against distances of a metre
//! the truncation error is about `(h/r)²/6 ≈ 10⁻⁹` of the column and the
//! rounding about `ε·r/h ≈ 10⁻¹²`, far below the 10⁻³ relative noise of the
//! nearest sensor: the Gauss-Newton steps and the covariance are unaffected.
//!
//! # Solve
//! The same reweighted Gauss-Newton in Levenberg-Marquardt as
//! [`super::sparse_lm`], with the poses eliminated by the Schur complement:
//! the reduced system holds the 30 parameters of every sensor and the
//! conductors' 2 each (a shared block every reading couples to).

use super::normal::{self, Coupling, Layout, Linearization, Unknowns, Weights, g_block};
use super::problem::{
    FieldReading, G_PARAMS, JointProblem, JointState, POSE_PARAMS, PoseState, SolveError,
};
use super::residuals::{Projected, model_column, project, whitenings};
use localize::room::{RoomModel, SensorGeometry};
use localize::{CMatrix3, CVector3, Complex64};
use nalgebra::{DMatrix, DVector, Dyn, Matrix3, Matrix6, Rotation3, U6, Vector3};

/// Per sensor: δ (3) and the three coil centres (9).
pub const GEOMETRY_PARAMS: usize = 12;
/// Per sensor in the reduced system: G, then δ, then the offsets.
pub const SENSOR_PARAMS: usize = G_PARAMS + GEOMETRY_PARAMS;
/// Per conductor: `ln|p|`, `arg p`.
pub const CONDUCTOR_PARAMS: usize = 2;
/// The survey's σ per coordinate when rig.toml gives none, m.
pub const DEFAULT_SURVEY_SIGMA_M: f64 = 0.005;
/// The σ of each coil-centre coordinate when rig.toml gives none, m: about
/// an eighth of the office's 15 cm coils, twice the largest offset its
/// builder would leave.
pub const DEFAULT_OFFSET_SIGMA_M: f64 = 0.02;
/// The skin depth every conductor's p starts from, m.
pub const START_SKIN_DEPTH_M: f64 = 1.0;
/// The steps of the central differences (see the module doc).
const GEOMETRY_STEP_M: f64 = 1e-4;
const DEPTH_STEP: f64 = 1e-4;
const MAX_PHASE: f64 = std::f64::consts::FRAC_PI_2 - 1e-3;

/// What the room adds to the joint problem: the field model (its
/// conductors' planes and sides; their depths are [`RoomState::log_p`]),
/// each sensor's rotation `R_nb`, the priors' σ, and which geometry
/// unknowns are estimated.
#[derive(Debug, Clone, PartialEq)]
pub struct RoomTerms {
    pub model: RoomModel,
    /// Per sensor, in the order of [`JointProblem::sensors_m`].
    pub rotations: Vec<Rotation3<f64>>,
    pub survey_sigma_m: f64,
    pub offset_sigma_m: f64,
    pub geometry: GeometryUnknowns,
}

/// Which of each sensor's twelve geometry unknowns a solve estimates; the
/// rest are held at zero (see the module doc). Every conductor's depth is
/// estimated in each case.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GeometryUnknowns {
    /// The position correction δ and the three coil centres.
    All,
    /// δ alone: each sensor's coils move together, concentric.
    Positions,
    /// Neither: the surveyed positions and concentric coils.
    Surveyed,
}

impl GeometryUnknowns {
    /// Whether geometry column `c` (0..3 δ, 3..12 the coil centres) is
    /// estimated.
    pub fn estimates(self, c: usize) -> bool {
        match self {
            Self::All => true,
            Self::Positions => c < 3,
            Self::Surveyed => false,
        }
    }

    /// How many of a sensor's coordinates the field fixes in this set: the
    /// three coil centres (nine) with every unknown, the position (three)
    /// with δ alone. The split between δ and the offsets is the priors'
    /// (module doc), so it adds none.
    pub fn identified_per_sensor(self) -> usize {
        match self {
            Self::All => 9,
            Self::Positions => 3,
            Self::Surveyed => 0,
        }
    }

    /// What the set estimates, for the operator.
    pub fn describe(self) -> &'static str {
        match self {
            Self::All => "each sensor's position and its three coil centres estimated",
            Self::Positions => "each sensor's position estimated, its coils concentric",
            Self::Surveyed => "the surveyed positions, concentric coils",
        }
    }
}

/// The room's unknowns.
#[derive(Debug, Clone, PartialEq)]
pub struct RoomState {
    /// Per sensor, the correction of its surveyed position, m.
    pub delta_m: Vec<Vector3<f64>>,
    /// Per sensor, each coil's centre in the body frame, m.
    pub offsets_m: Vec<[Vector3<f64>; 3]>,
    /// Per conductor, `ln p`.
    pub log_p: Vec<Complex64>,
}

/// `p = δ(1 − j)/2` of a good conductor of skin depth δ.
pub fn depth_of_skin_depth(skin_depth_m: f64) -> Complex64 {
    Complex64::new(0.5 * skin_depth_m, -0.5 * skin_depth_m)
}

impl RoomState {
    /// Every correction and offset zero; each conductor at its model's p
    /// where that is a depth (`Re p > 0`), else at [`START_SKIN_DEPTH_M`].
    pub fn start(sensors: usize, terms: &RoomTerms) -> Self {
        Self {
            delta_m: vec![Vector3::zeros(); sensors],
            offsets_m: vec![[Vector3::zeros(); 3]; sensors],
            log_p: terms
                .model
                .conductors
                .iter()
                .map(|c| {
                    if c.p_m.re > 0.0 {
                        c.p_m.ln()
                    } else {
                        depth_of_skin_depth(START_SKIN_DEPTH_M).ln()
                    }
                })
                .collect(),
        }
    }

    /// Each conductor's p.
    pub fn p(&self) -> Vec<Complex64> {
        self.log_p.iter().map(|l| l.exp()).collect()
    }
}

impl RoomTerms {
    /// The field model with the conductors' depths of `state`.
    pub fn model_at(&self, state: &RoomState) -> RoomModel {
        let mut model = self.model.clone();
        for (c, l) in model.conductors.iter_mut().zip(&state.log_p) {
            c.p_m = l.exp();
        }
        model
    }

    /// Sensor η's geometry at `state`.
    pub fn geometry(
        &self,
        sensors_m: &[Vector3<f64>],
        state: &RoomState,
        eta: usize,
    ) -> SensorGeometry {
        SensorGeometry {
            position_m: sensors_m[eta] + state.delta_m[eta],
            rotation: self.rotations[eta],
            coil_offsets_m: state.offsets_m[eta],
        }
    }

    fn conductor_params(&self) -> usize {
        CONDUCTOR_PARAMS * self.model.conductors.len()
    }

    /// Where the reduced unknowns of `sensors` sensors lie, and which of
    /// them are held at zero.
    pub(super) fn layout(&self, sensors: usize) -> Layout {
        Layout {
            per_sensor: SENSOR_PARAMS,
            sensors,
            shared: self.conductor_params(),
            held: (0..sensors)
                .flat_map(|eta| {
                    (0..GEOMETRY_PARAMS)
                        .filter(|&c| !self.geometry.estimates(c))
                        .map(move |c| SENSOR_PARAMS * eta + G_PARAMS + c)
                })
                .collect(),
        }
    }

    /// `state` with the unknowns this set holds set to zero.
    pub fn held_at_zero(&self, state: &RoomState) -> RoomState {
        let mut out = state.clone();
        for (d, o) in out.delta_m.iter_mut().zip(&mut out.offsets_m) {
            for c in 0..GEOMETRY_PARAMS {
                if !self.geometry.estimates(c) {
                    if c < 3 {
                        d[c] = 0.0;
                    } else {
                        o[(c - 3) / 3][(c - 3) % 3] = 0.0;
                    }
                }
            }
        }
        out
    }
}

fn terms(problem: &JointProblem) -> &RoomTerms {
    problem
        .room
        .as_ref()
        .expect("the room path needs the problem's room terms")
}

fn room_state(state: &JointState) -> &RoomState {
    state
        .room
        .as_ref()
        .expect("the room path needs the state's room unknowns")
}

/// The model field of one reading and its columns: pose `(r, δ)` (the roll
/// column zero), geometry (δ, then coil 0..2's offsets), and per conductor
/// `(ln|p|, arg p)`.
struct ReadingModel {
    h: CVector3,
    pose: [CVector3; POSE_PARAMS],
    geometry: [CVector3; GEOMETRY_PARAMS],
    depth: Vec<CVector3>,
}

fn reading_model(
    model: &RoomModel,
    geometry: &SensorGeometry,
    ps: &super::problem::PoseState,
    moment_am2: f64,
) -> ReadingModel {
    let u = -(ps.rotation * Vector3::y());
    let v = ps.rotation * Vector3::x();
    reading_model_along(model, geometry, &ps.pose(), moment_am2, &u, &v)
}

/// [`reading_model`] at a 5-DoF pose with the normal moved along `u` and
/// `v` (the sixth pose column zero).
fn reading_model_along(
    model: &RoomModel,
    geometry: &SensorGeometry,
    pose: &localize::Pose,
    moment_am2: f64,
    u: &Vector3<f64>,
    v: &Vector3<f64>,
) -> ReadingModel {
    let pose = *pose;
    let (h, cols) = model.sensor_field_with_pose_columns(geometry, &pose, moment_am2, u, v);
    let pose_cols = [
        cols[0],
        cols[1],
        cols[2],
        cols[3],
        cols[4],
        CVector3::zeros(),
    ];
    let r = geometry.rotation.matrix();
    // d[i][j] = ∂u_i/∂c_j: coil i's flux mean against its centre.
    let mut d = [[Complex64::new(0.0, 0.0); 3]; 3];
    let mut geo = [CVector3::zeros(); GEOMETRY_PARAMS];
    for j in 0..3 {
        let mut plus = *geometry;
        plus.position_m[j] += GEOMETRY_STEP_M;
        let mut minus = *geometry;
        minus.position_m[j] -= GEOMETRY_STEP_M;
        let dh = (model.sensor_field(&plus, &pose, moment_am2)
            - model.sensor_field(&minus, &pose, moment_am2))
            / Complex64::new(2.0 * GEOMETRY_STEP_M, 0.0);
        geo[j] = dh;
        for (i, row) in d.iter_mut().enumerate() {
            row[j] = (0..3).map(|l| dh[l] * r[(l, i)]).sum();
        }
    }
    for i in 0..3 {
        let axis = r.column(i).map(|x| Complex64::new(x, 0.0));
        for k in 0..3 {
            let s: Complex64 = (0..3).map(|j| d[i][j] * r[(j, k)]).sum();
            geo[3 + 3 * i + k] = axis * s;
        }
    }
    let mut depth = Vec::with_capacity(CONDUCTOR_PARAMS * model.conductors.len());
    for c in 0..model.conductors.len() {
        let p = model.conductors[c].p_m;
        let step = DEPTH_STEP * p.norm().max(1e-3);
        let mut plus = model.clone();
        plus.conductors[c].p_m = p + step;
        let mut minus = model.clone();
        minus.conductors[c].p_m = p - step;
        let dh_dp = (plus.sensor_field(geometry, &pose, moment_am2)
            - minus.sensor_field(geometry, &pose, moment_am2))
            / Complex64::new(2.0 * step, 0.0);
        depth.push(dh_dp * p);
        depth.push(dh_dp * (p * Complex64::new(0.0, 1.0)));
    }
    ReadingModel {
        h,
        pose: pose_cols,
        geometry: geo,
        depth,
    }
}

/// One reading's whitened Jacobian in its sensor's G and geometry and in
/// every conductor's depth, `columns` of them, in the order of
/// [`Layout::indices`]; for the solve and for the bound alike.
fn reduced_columns(
    pr: &Projected,
    whiten: &CMatrix3,
    rm: &ReadingModel,
    columns: usize,
) -> Coupling<Dyn> {
    let mut jr = Coupling::<Dyn>::zeros_generic(U6, Dyn(columns));
    jr.fixed_view_mut::<6, G_PARAMS>(0, 0).copy_from(&pr.jg);
    for (c, dh) in rm.geometry.iter().chain(&rm.depth).enumerate() {
        jr.set_column(G_PARAMS + c, &model_column(pr, whiten, dh));
    }
    jr
}

/// `Σ (δ/σ_s)² + (o/σ_o)²`: the priors' χ².
pub fn prior_chi2(terms: &RoomTerms, state: &RoomState) -> f64 {
    let d: f64 = state.delta_m.iter().map(|d| d.norm_squared()).sum();
    let o: f64 = state
        .offsets_m
        .iter()
        .flat_map(|o| o.iter())
        .map(|o| o.norm_squared())
        .sum();
    d / terms.survey_sigma_m.powi(2) + o / terms.offset_sigma_m.powi(2)
}

/// The room's reduced unknowns: each sensor's G, position correction and
/// coil centres, then the conductors' depths.
pub(super) struct RoomUnknowns<'a> {
    pub problem: &'a JointProblem,
    pub terms: &'a RoomTerms,
}

impl Unknowns for RoomUnknowns<'_> {
    type Width = Dyn;

    fn linearize(&self, l: &Layout, state: &JointState, w: Weights) -> Linearization<Dyn> {
        let (problem, terms) = (self.problem, self.terms);
        let room = room_state(state);
        let model = terms.model_at(room);
        let ns = problem.sensors_m.len();
        let m = SENSOR_PARAMS + terms.conductor_params();
        let geometries: Vec<SensorGeometry> = (0..ns)
            .map(|eta| terms.geometry(&problem.sensors_m, room, eta))
            .collect();
        let reading = |r: &FieldReading, ps: &PoseState, whiten: &CMatrix3| {
            let eta = r.sensor;
            let rm = reading_model(&model, &geometries[eta], ps, problem.moment_am2);
            let pr = project(&state.g[eta], &r.v_rx, &rm.h, whiten);
            let mut jp = Matrix6::<f64>::zeros();
            for (c, dh) in rm.pose.iter().enumerate() {
                jp.set_column(c, &model_column(&pr, whiten, dh));
            }
            (pr.f, jp, reduced_columns(&pr, whiten, &rm, m))
        };
        // The priors: `½(x/σ)²` per coordinate, whose Gauss-Newton terms
        // are `½/σ²` on the diagonal and `½x/σ²` in the gradient.
        let priors = |objective: &mut f64, v: &mut DMatrix<f64>, bv: &mut DVector<f64>| {
            for eta in 0..ns {
                let o = SENSOR_PARAMS * eta + G_PARAMS;
                let values = room.delta_m[eta]
                    .iter()
                    .map(|x| (*x, terms.survey_sigma_m))
                    .chain(
                        room.offsets_m[eta]
                            .iter()
                            .flat_map(|v| v.iter().map(|x| (*x, terms.offset_sigma_m))),
                    );
                for (c, (x, sigma)) in values.enumerate() {
                    let inv = sigma.powi(-2);
                    *objective += 0.5 * x * x * inv;
                    v[(o + c, o + c)] += 0.5 * inv;
                    bv[o + c] += 0.5 * x * inv;
                }
            }
        };
        normal::linearize(problem, l, state, w, reading, priors)
    }

    fn moved_room(&self, state: &JointState, dx: &DVector<f64>) -> Option<RoomState> {
        let room = room_state(state);
        let o = |eta: usize| SENSOR_PARAMS * eta + G_PARAMS;
        let base = SENSOR_PARAMS * room.delta_m.len();
        Some(RoomState {
            delta_m: (room.delta_m.iter().enumerate())
                .map(|(eta, d)| d + dx.fixed_rows::<3>(o(eta)))
                .collect(),
            offsets_m: (room.offsets_m.iter().enumerate())
                .map(|(eta, c)| {
                    std::array::from_fn(|i| c[i] + dx.fixed_rows::<3>(o(eta) + 3 + 3 * i))
                })
                .collect(),
            log_p: (room.log_p.iter().enumerate())
                .map(|(c, l)| {
                    let re = l.re + dx[base + 2 * c];
                    let im = (l.im + dx[base + 2 * c + 1]).clamp(-MAX_PHASE, MAX_PHASE);
                    Complex64::new(re, im)
                })
                .collect(),
        })
    }

    fn small_room(&self, dx: &DVector<f64>, tolerance: f64) -> bool {
        let ns = self.problem.sensors_m.len();
        (0..ns).all(|eta| {
            dx.rows(SENSOR_PARAMS * eta + G_PARAMS, GEOMETRY_PARAMS)
                .amax()
                <= tolerance
        }) && dx
            .rows(SENSOR_PARAMS * ns, dx.len() - SENSOR_PARAMS * ns)
            .iter()
            .all(|x| x.abs() <= tolerance)
    }
}

/// The covariance of a solution with the room: every reduced parameter
/// (per sensor G, δ, offsets; then each conductor's `ln|p|`, `arg p`), G
/// in its phase gauge as [`super::sparse_lm::covariance`], and each pose.
#[derive(Debug, Clone, PartialEq)]
pub struct RoomCovariance {
    pub reduced: DMatrix<f64>,
    pub poses: Vec<Matrix6<f64>>,
}

impl RoomCovariance {
    /// The covariance of every G alone (18 per sensor).
    pub fn g(&self, sensors: usize) -> DMatrix<f64> {
        g_block(&self.reduced, SENSOR_PARAMS, sensors)
    }

    /// Sensor η's 12×12 geometry block (δ, then the offsets).
    pub fn geometry(&self, eta: usize) -> DMatrix<f64> {
        geometry_block(&self.reduced, eta)
    }

    /// σ of `(Re p, Im p)` of conductor `c` at depth `p`, `sensors` sensors.
    pub fn depth_sigma(&self, sensors: usize, c: usize, p: Complex64) -> [f64; 2] {
        let o = SENSOR_PARAMS * sensors + CONDUCTOR_PARAMS * c;
        let cov = self.reduced.view((o, o), (2, 2)).into_owned();
        // dp = p·(dℓ_re + j dℓ_im).
        let j = nalgebra::Matrix2::new(p.re, -p.im, p.im, p.re);
        let cov = nalgebra::Matrix2::from_fn(|i, k| cov[(i, k)]);
        let c = j * cov * j.transpose();
        [c[(0, 0)].max(0.0).sqrt(), c[(1, 1)].max(0.0).sqrt()]
    }
}

/// Sensor η's 12×12 geometry block (δ, then the offsets) of a covariance
/// over the reduced unknowns ([`RoomCovariance::reduced`], a calibration
/// file's `[room_covariance]`).
pub fn geometry_block(reduced: &DMatrix<f64>, eta: usize) -> DMatrix<f64> {
    let o = SENSOR_PARAMS * eta + G_PARAMS;
    reduced
        .view((o, o), (GEOMETRY_PARAMS, GEOMETRY_PARAMS))
        .into_owned()
}

/// The 9×9 covariance of a sensor's three coil centres `δ + R·o_i` (the
/// navigation frame, coil by coil) from its geometry block: what the field
/// fixes of its geometry, without the split between δ and the offsets that
/// only the priors fix.
pub fn centres_covariance(geometry: &DMatrix<f64>, rotation: &Matrix3<f64>) -> DMatrix<f64> {
    let mut j = DMatrix::<f64>::zeros(9, GEOMETRY_PARAMS);
    for i in 0..3 {
        j.view_mut((3 * i, 0), (3, 3)).fill_with_identity();
        j.view_mut((3 * i, 3 + 3 * i), (3, 3)).copy_from(rotation);
    }
    &j * geometry * j.transpose()
}

/// The inverse Fisher information at a solution with the room.
pub fn covariance(
    problem: &JointProblem,
    state: &JointState,
) -> Result<RoomCovariance, SolveError> {
    let (_, room) = super::sparse_lm::covariances(problem, state)?;
    Ok(room.expect("the room path needs the problem's room terms"))
}

/// The bound at a trajectory pose with the room's field, with and without
/// the calibration's uncertainty: `CRB(x | room known)` and `A·Cov·Aᵀ`,
/// `A = (J_pᵀJ_p)⁻¹ J_pᵀ J_θ` over every reduced unknown θ (each sensor's
/// G, position correction and coil centres, each conductor's depth), as
/// `super::bound` does for G alone (the pose in the tangent coordinates
/// `(x, y, z, a, b)` of `localize::bound`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoomBound {
    pub known: nalgebra::Matrix5<f64>,
    pub calibration: nalgebra::Matrix5<f64>,
}

/// What [`bound_at`] needs of a solution: the problem's room terms and
/// surveyed positions, the solved state, and the covariance of every
/// reduced unknown ([`RoomCovariance::reduced`]).
#[derive(Debug, Clone, Copy)]
pub struct SolvedRoom<'a> {
    pub terms: &'a RoomTerms,
    pub sensors_m: &'a [Vector3<f64>],
    pub g: &'a [CMatrix3],
    pub state: &'a RoomState,
    pub covariance: &'a DMatrix<f64>,
}

/// [`RoomBound`] at `pose` for a localization with the sensors `used`
/// (indices, each with its whitening; `None` is `I/σ`).
pub fn bound_at(
    solved: &SolvedRoom<'_>,
    used: &[(usize, Option<CMatrix3>)],
    pose: &localize::Pose,
    moment_am2: f64,
    sigma_a_per_m: f64,
) -> Option<RoomBound> {
    let layout = solved.terms.layout(solved.sensors_m.len());
    let n = solved.covariance.nrows();
    let model = solved.terms.model_at(solved.state);
    let (u, v) = pose.tangent_basis();
    let mut jtj = nalgebra::Matrix5::<f64>::zeros();
    let mut jpt = DMatrix::<f64>::zeros(5, n);
    for &(eta, w) in used {
        let geometry = solved.terms.geometry(solved.sensors_m, solved.state, eta);
        let rm = reading_model_along(&model, &geometry, pose, moment_am2, &u, &v);
        let g = solved.g[eta];
        let v_rx = g.try_inverse()? * rm.h;
        let w =
            w.unwrap_or_else(|| CMatrix3::identity() * Complex64::new(sigma_a_per_m.recip(), 0.0));
        let pr = project(&g, &v_rx, &rm.h, &w);
        let mut jp = nalgebra::SMatrix::<f64, 6, 5>::zeros();
        for c in 0..5 {
            jp.set_column(c, &model_column(&pr, &w, &rm.pose[c]));
        }
        let jr = reduced_columns(&pr, &w, &rm, SENSOR_PARAMS + layout.shared);
        jtj += jp.tr_mul(&jp);
        let block = jp.tr_mul(&jr);
        for (c, i) in layout.indices(eta).enumerate() {
            for r in 0..5 {
                jpt[(r, i)] += block[(r, c)];
            }
        }
    }
    let jtj_inv = jtj.try_inverse()?;
    let a = DMatrix::from_fn(5, 5, |i, j| jtj_inv[(i, j)]) * &jpt;
    let cal = &a * solved.covariance * a.transpose();
    Some(RoomBound {
        known: jtj_inv * 0.5,
        calibration: nalgebra::Matrix5::from_fn(|i, j| 0.5 * (cal[(i, j)] + cal[(j, i)])),
    })
}

/// Each reading's `‖f‖²` with the room's field (see
/// [`super::residuals::block_residuals`]).
pub(super) fn field_costs(problem: &JointProblem, state: &JointState) -> Vec<Vec<f64>> {
    let terms = terms(problem);
    let room = room_state(state);
    let model = terms.model_at(room);
    let ws = whitenings(problem, &state.g);
    let geometries: Vec<SensorGeometry> = (0..problem.sensors_m.len())
        .map(|eta| terms.geometry(&problem.sensors_m, room, eta))
        .collect();
    problem
        .points
        .iter()
        .zip(&state.poses)
        .zip(&ws)
        .map(|((point, ps), w)| {
            let pose = ps.pose();
            point
                .readings
                .iter()
                .zip(w)
                .map(|(r, w)| {
                    let h = model.sensor_field(&geometries[r.sensor], &pose, problem.moment_am2);
                    project(&state.g[r.sensor], &r.v_rx, &h, w).f.norm_squared()
                })
                .collect()
        })
        .collect()
}

/// The priors' χ² at `state` where the problem has a room, else 0.
pub(super) fn prior_cost(problem: &JointProblem, state: &JointState) -> f64 {
    match (&problem.room, &state.room) {
        (Some(t), Some(r)) => prior_chi2(t, r),
        _ => 0.0,
    }
}

#[cfg(test)]
mod tests;
