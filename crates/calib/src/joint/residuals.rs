//! The residual blocks of the joint problem and their Jacobians, and the
//! χ² test of a solution.
//!
//! - per sensor η and point k, the projected field residual of eq. (36)/(38),
//!   `f_ηk = W(G_η·V_ηk·e^{−jα_ηk} − H_η(pose_k))` with `α_ηk` the optimal
//!   phase of eq. (42), removed analytically (variable projection, as in
//!   `localize::solver`, with its exact Jacobian), and `W` the whitening of
//!   the field estimate (`I/σ`, or with the ADC floors `localize::noise`);
//! - per point with prisms, `q_ik = (r_k + R_k·b_i − p_ik) / σ_p`.
//!
//! The negative log-likelihood is `F = Σ_ηk ‖f_ηk‖² + ½ Σ_k ‖q_k‖²` (each
//! complex field component has `E|w|² = σ²`, each prism coordinate a real
//! variance `σ_p²`).

use super::problem::{JointProblem, JointState, PoseState};
use localize::dipole::field_with_jacobian;
use localize::{CMatrix3, CVector3, Complex64};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector6};

/// The Jacobian of one field block with respect to its sensor's G.
pub type Mat6x18 = SMatrix<f64, 6, 18>;

/// The field residual of one (sensor, point) and its derivatives.
///
/// `f = W(G v e^{−jα} − h)` with `α = arg((Wh)ᴴ W G v)` (eq. 42 for the
/// whitened residual), stacked as `[Re f; Im f]`; `J_G` with respect to
/// [`g_to_params`]; `J_p` with respect to whatever the `N` columns of
/// `dh = ∂h/∂p` stand for. The phase follows both: `dα = Im(dc / c)`,
/// `c = (Wh)ᴴ W G v`. `W = I/σ` is model.md's cost; W is held fixed here
/// (it depends on G only through the ADC floors, see [`whitening`]).
pub fn field_block<const N: usize>(
    g: &CMatrix3,
    v: &CVector3,
    h: &Vector3<f64>,
    dh: &SMatrix<f64, 3, N>,
    w: &CMatrix3,
) -> (Vector6<f64>, Mat6x18, SMatrix<f64, 6, N>) {
    let real = |x: &Vector3<f64>| x.map(|a| Complex64::new(a, 0.0));
    let p = project(g, v, &real(h), w);
    let mut jp = SMatrix::<f64, 6, N>::zeros();
    for col in 0..N {
        jp.set_column(
            col,
            &model_column(&p, w, &real(&dh.column(col).into_owned())),
        );
    }
    (p.f, p.jg, jp)
}

/// The projected field residual for a complex model field `h` (the room's,
/// or eq. (1)'s as a complex vector): `f` and `J_G` of [`field_block`], and
/// what the columns of the model's unknowns need ([`model_column`]).
pub(super) struct Projected {
    pub f: Vector6<f64>,
    pub jg: Mat6x18,
    c_inv: Complex64,
    wy: CVector3,
    wye: CVector3,
}

pub(super) fn project(g: &CMatrix3, v: &CVector3, h: &CVector3, w: &CMatrix3) -> Projected {
    let wy = w * (g * v);
    let wh = w * h;
    let c = wh.dotc(&wy);
    let c_abs = c.norm();
    let (e, c_inv) = if c_abs > 0.0 {
        (c.conj() / c_abs, c.inv())
    } else {
        (Complex64::new(1.0, 0.0), Complex64::new(0.0, 0.0))
    };
    let wye = wy * e;
    let mut f = Vector6::zeros();
    for i in 0..3 {
        let r = wye[i] - wh[i];
        f[i] = r.re;
        f[i + 3] = r.im;
    }
    let mut jg = Mat6x18::zeros();
    for row in 0..3 {
        let w_col = w.column(row).into_owned();
        for col in 0..3 {
            for (part, unit) in [(0, Complex64::new(1.0, 0.0)), (1, Complex64::new(0.0, 1.0))] {
                // ∂(G v) = e_row·v[col]·unit, so ∂(W G v) is W's column
                // `row` times v[col]·unit.
                let wdy = w_col * (v[col] * unit);
                let d_alpha = (wh.dotc(&wdy) * c_inv).im;
                let idx = 2 * (3 * row + col) + part;
                for i in 0..3 {
                    let dr = wdy[i] * e - Complex64::new(0.0, d_alpha) * wye[i];
                    jg[(i, idx)] = dr.re;
                    jg[(i + 3, idx)] = dr.im;
                }
            }
        }
    }
    Projected {
        f,
        jg,
        c_inv,
        wy,
        wye,
    }
}

/// `∂f/∂θ` for a model column `dh = ∂h/∂θ` (the phase follows).
pub(super) fn model_column(p: &Projected, w: &CMatrix3, dh: &CVector3) -> Vector6<f64> {
    let wdh = w * dh;
    let d_alpha = (wdh.dotc(&p.wy) * p.c_inv).im;
    let mut out = Vector6::zeros();
    for i in 0..3 {
        let dr = Complex64::new(0.0, -d_alpha) * p.wye[i] - wdh[i];
        out[i] = dr.re;
        out[i + 3] = dr.im;
    }
    out
}

/// The whitening of a field estimate `z = G·V`: `W = L⁻¹` with
/// `L·Lᴴ = σ²I + G·diag(s²)·Gᴴ`, `s` the ADC floors of the coils in volts of
/// `V_RX` (`localize::noise`); `I/σ` without floors.
pub fn whitening(g: &CMatrix3, sigma_a_per_m: f64, floor_v: &Vector3<f64>) -> CMatrix3 {
    if *floor_v == Vector3::zeros() {
        CMatrix3::identity() * Complex64::new(sigma_a_per_m.recip(), 0.0)
    } else {
        localize::noise::whitening(g, sigma_a_per_m, floor_v)
    }
}

/// The whitening of every reading at the state's G.
pub(super) fn whitenings(problem: &JointProblem, g: &[CMatrix3]) -> Vec<Vec<CMatrix3>> {
    problem
        .points
        .iter()
        .map(|p| {
            p.readings
                .iter()
                .map(|r| whitening(&g[r.sensor], problem.sigma_a_per_m, &r.floor_v))
                .collect()
        })
        .collect()
}

/// `∂H/∂(r, δ)` of a sensor for a pose with rotation `R`: the position
/// columns, then `∂n/∂δ = R·(δ × e_z)`, i.e. `−R e_y` for δ_x, `R e_x` for
/// δ_y and nothing for the roll δ_z.
pub(super) fn field_and_pose_jacobian(
    sensor_m: &Vector3<f64>,
    state: &PoseState,
    moment_am2: f64,
) -> (Vector3<f64>, SMatrix<f64, 3, 6>) {
    let pose = state.pose();
    let fj = field_with_jacobian(sensor_m, &pose, moment_am2);
    let rx = state.rotation * Vector3::x();
    let ry = state.rotation * Vector3::y();
    let mut dh = SMatrix::<f64, 3, 6>::zeros();
    dh.fixed_columns_mut::<3>(0).copy_from(&fj.d_position);
    dh.set_column(3, &(-(fj.d_normal * ry)));
    dh.set_column(4, &(fj.d_normal * rx));
    (fj.h, dh)
}

/// The whitened prism residuals `q` (9) and `∂q/∂(r, δ)` (9×6).
pub(super) fn prism_block(
    state: &PoseState,
    offsets: &[Vector3<f64>; 3],
    measured: &[Vector3<f64>; 3],
    inv_sigma: f64,
) -> (SVector<f64, 9>, SMatrix<f64, 9, 6>) {
    let r = state.rotation.to_rotation_matrix().into_inner();
    let mut q = SVector::<f64, 9>::zeros();
    let mut j = SMatrix::<f64, 9, 6>::zeros();
    for i in 0..3 {
        let rb = r * offsets[i];
        let d = (state.position_m + rb - measured[i]) * inv_sigma;
        q.fixed_rows_mut::<3>(3 * i).copy_from(&d);
        j.fixed_view_mut::<3, 3>(3 * i, 0)
            .copy_from(&(Matrix3::identity() * inv_sigma));
        // ∂(R exp([δ]×) b)/∂δ = −R [b]×.
        j.fixed_view_mut::<3, 3>(3 * i, 3)
            .copy_from(&(-(r * offsets[i].cross_matrix()) * inv_sigma));
    }
    (q, j)
}

/// Per-block squared norms at a state: what the tests of the calibration
/// look at.
#[derive(Debug, Clone, PartialEq)]
pub struct BlockResiduals {
    /// Per point, per reading (in the point's order): `‖f_ηk‖²`, the cost of
    /// model.md for that sensor and point (whitened by the ADC floors where
    /// the readings have them).
    pub field: Vec<Vec<f64>>,
    /// Per point: `‖q_k‖² = Σ ‖r + R b_i − p_i‖²/σ_p²` (χ² with up to 9
    /// degrees of freedom), `None` without prisms.
    pub prisms: Vec<Option<f64>>,
    /// Per point, per prism: the distance between the measured and the
    /// fitted prism, m.
    pub prism_distance_m: Vec<Option<[f64; 3]>>,
    /// The χ² of the room's priors (`super::room`), 0 without a room.
    pub prior: f64,
}

/// The residual norms of every block at `state`.
pub fn block_residuals(problem: &JointProblem, state: &JointState) -> BlockResiduals {
    let ws = whitenings(problem, &state.g);
    let inv_sigma_p = problem.prism_sigma_m.recip();
    let mut out = BlockResiduals {
        field: Vec::with_capacity(problem.points.len()),
        prisms: Vec::with_capacity(problem.points.len()),
        prism_distance_m: Vec::with_capacity(problem.points.len()),
        prior: super::room::prior_cost(problem, state),
    };
    let room_costs = problem
        .room
        .is_some()
        .then(|| super::room::field_costs(problem, state));
    for (k, ((point, ps), w)) in problem.points.iter().zip(&state.poses).zip(&ws).enumerate() {
        if let Some(costs) = &room_costs {
            out.field.push(costs[k].clone());
        } else {
            out.field.push(
                point
                    .readings
                    .iter()
                    .zip(w)
                    .map(|(r, w)| {
                        let (h, dh) = field_and_pose_jacobian(
                            &problem.sensors_m[r.sensor],
                            ps,
                            problem.moment_am2,
                        );
                        field_block(&state.g[r.sensor], &r.v_rx, &h, &dh, w)
                            .0
                            .norm_squared()
                    })
                    .collect(),
            );
        }
        match &point.prisms_m {
            Some(measured) => {
                let (q, _) = prism_block(ps, &problem.prism_offsets_m, measured, inv_sigma_p);
                out.prisms.push(Some(q.norm_squared()));
                out.prism_distance_m.push(Some(std::array::from_fn(|i| {
                    q.fixed_rows::<3>(3 * i).norm() * problem.prism_sigma_m
                })));
            }
            None => {
                out.prisms.push(None);
                out.prism_distance_m.push(None);
            }
        }
    }
    out
}

/// The χ² test of a least-squares solution: the statistic
/// `2·Σ‖f‖² + Σ‖q‖²` (each complex field component has `E|w|² = σ²`, so
/// `2‖f‖²` is χ² distributed per real component; the prisms are real) against
/// its degrees of freedom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsistencyTest {
    pub statistic: f64,
    pub dof: f64,
    pub p_value: f64,
}

/// The degrees of freedom of `problem`'s χ²: 6 real field residuals per
/// reading and 9 per point with prisms, less 17 per sensor (18 in G, one
/// phase gauge), 6 per pose with prisms or 5 without (the roll unseen), and
/// one phase per reading (eq. 42). With the room, each sensor's 12
/// geometry unknowns come with 12 prior observations (no net change), and
/// each conductor takes 2.
pub fn degrees_of_freedom(problem: &JointProblem) -> f64 {
    let blocks: usize = problem.points.iter().map(|p| p.readings.len()).sum();
    let prism_points = problem
        .points
        .iter()
        .filter(|p| p.prisms_m.is_some())
        .count();
    (6 * blocks + 9 * prism_points) as f64
        - (17 * problem.sensors_m.len()
            + 6 * prism_points
            + 5 * (problem.points.len() - prism_points)
            + blocks) as f64
        - problem.room.as_ref().map_or(0.0, |t| {
            (super::room::CONDUCTOR_PARAMS * t.model.conductors.len()) as f64
        })
}

/// The χ² test at `state` from its block residuals.
pub fn consistency(problem: &JointProblem, residuals: &BlockResiduals) -> ConsistencyTest {
    let field: f64 = residuals.field.iter().flatten().sum();
    let prisms: f64 = residuals.prisms.iter().flatten().sum();
    let statistic = 2.0 * field + prisms + residuals.prior;
    let dof = degrees_of_freedom(problem);
    ConsistencyTest {
        statistic,
        dof,
        p_value: super::chi2::survival(statistic, dof),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joint::problem::{g_to_params, params_to_g};
    use nalgebra::UnitQuaternion;

    fn pose_state() -> PoseState {
        PoseState {
            position_m: Vector3::new(2.0, 1.5, 1.2),
            rotation: UnitQuaternion::from_rotation_matrix(&localize::rotation::tx_body_rotation(
                1.1, -0.7, 0.4,
            )),
        }
    }

    #[test]
    fn field_block_matches_finite_differences() {
        let g = CMatrix3::from_fn(|r, c| {
            Complex64::new(
                if r == c {
                    5e-3
                } else {
                    1e-3 * (r as f64 - c as f64)
                },
                1e-3 * ((r + 2 * c) as f64).sin(),
            )
        });
        let sensor = Vector3::new(0.3, 0.3, 0.3);
        let ps = pose_state();
        let m = fixtures::testkit::office_moment_am2();
        let (h, dh) = field_and_pose_jacobian(&sensor, &ps, m);
        // A measurement a little off the model, so the residual is not zero.
        let v = g.try_inverse().unwrap()
            * (h.map(|x| Complex64::new(x, 0.0))
                + CVector3::from_fn(|i, _| Complex64::new(1e-5 * i as f64, -2e-5)))
            * Complex64::from_polar(1.0, 0.8);
        // A whitening with ADC floors, so its general form is checked.
        let w = whitening(&g, 1e-3, &Vector3::new(0.5, 0.1, 0.3));
        assert!((w - CMatrix3::identity() * Complex64::new(1e3, 0.0)).norm() > 100.0);
        let (f, jg, jp) = field_block(&g, &v, &h, &dh, &w);
        let eps_g = 1e-9;
        for i in 0..18 {
            let mut p = g_to_params(&g);
            p[i] += eps_g;
            let (fp, _, _) = field_block(&params_to_g(&p), &v, &h, &dh, &w);
            p[i] -= 2.0 * eps_g;
            let (fm, _, _) = field_block(&params_to_g(&p), &v, &h, &dh, &w);
            let fd = (fp - fm) / (2.0 * eps_g);
            assert!(
                (fd - jg.column(i)).norm() < 1e-5 * jg.column(i).norm().max(1.0),
                "G {i}"
            );
        }
        let eps = 1e-7;
        for i in 0..6 {
            let mut d = Vector6::zeros();
            d[i] = eps;
            let (hp, dhp) = field_and_pose_jacobian(&sensor, &ps.retract(&d), m);
            let (fp, _, _) = field_block(&g, &v, &hp, &dhp, &w);
            let (hm, dhm) = field_and_pose_jacobian(&sensor, &ps.retract(&-d), m);
            let (fm, _, _) = field_block(&g, &v, &hm, &dhm, &w);
            let fd = (fp - fm) / (2.0 * eps);
            assert!(
                (fd - jp.column(i)).norm() < 1e-5 * jp.column(i).norm().max(1.0),
                "pose {i}: {fd} vs {}",
                jp.column(i)
            );
        }
        assert!(f.norm() > 0.0);
    }

    #[test]
    fn prism_block_matches_finite_differences() {
        let ps = pose_state();
        let offsets = [
            Vector3::new(0.12, 0.0, 0.08),
            Vector3::new(-0.06, 0.104, 0.08),
            Vector3::new(-0.06, -0.104, 0.08),
        ];
        let measured =
            offsets.map(|b| ps.position_m + ps.rotation * b + Vector3::new(0.01, -0.02, 0.005));
        let (_, j) = prism_block(&ps, &offsets, &measured, 100.0);
        let eps = 1e-7;
        for i in 0..6 {
            let mut d = Vector6::zeros();
            d[i] = eps;
            let (qp, _) = prism_block(&ps.retract(&d), &offsets, &measured, 100.0);
            let (qm, _) = prism_block(&ps.retract(&-d), &offsets, &measured, 100.0);
            let fd = (qp - qm) / (2.0 * eps);
            assert!((fd - j.column(i)).norm() < 1e-6, "pose {i}");
        }
    }
}
