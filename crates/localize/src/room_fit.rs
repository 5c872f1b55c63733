//! The room's field model (crate::room) as the field model of the one pose
//! fit and bound of crate::solver and crate::bound: complex (a conductor's
//! image is), so the phases no longer decouple from the pose in the bound.
//! Its field costs up to a hundred point-dipole evaluations per sensor, so
//! its fit runs on an anchored surrogate ([`fit_anchored`]).

pub use crate::solver::{fit_pose, fit_pose_global};

use crate::pose::tangent_basis;
use crate::room::{FieldColumns, Quadrature, RoomModel, SensorGeometry};
use crate::solver::{
    Basis, FieldModel, Fit, FitProblem, ModelField, SolverOptions, add_normal, fit_lm,
    mirror_upper, retract,
};
use crate::{CVector3, Complex64, Pose, SensorAddress};
use nalgebra::{Matrix5, Vector3, Vector5};
use std::collections::BTreeMap;

/// What the host knows of the room beyond the sensors' positions and
/// rotations: the field model and each sensor's coil centres (body frame,
/// relative to its position; zero where a sensor has none).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RoomSetup {
    pub model: RoomModel,
    pub coil_offsets_m: BTreeMap<SensorAddress, [Vector3<f64>; 3]>,
}

impl RoomSetup {
    /// The geometry of a sensor at `position_m` turned by `rotation`.
    pub fn geometry(
        &self,
        address: SensorAddress,
        position_m: Vector3<f64>,
        rotation: nalgebra::Rotation3<f64>,
    ) -> SensorGeometry {
        SensorGeometry {
            position_m,
            rotation,
            coil_offsets_m: self
                .coil_offsets_m
                .get(&address)
                .copied()
                .unwrap_or([Vector3::zeros(); 3]),
        }
    }

    /// Whether this is model.md's point dipole for every sensor (then the
    /// plain fit of crate::solver is the same fit, bit for bit).
    pub fn is_point_dipole(&self) -> bool {
        self.model.is_free_space_dipole()
            && self
                .coil_offsets_m
                .values()
                .all(|o| o.iter().all(|v| *v == Vector3::zeros()))
    }
}

/// A pose fit in the room: the observations with each one's sensor geometry
/// (same order).
#[derive(Debug, Clone, Copy)]
pub struct RoomFitProblem<'a> {
    pub base: FitProblem<'a>,
    pub model: &'a RoomModel,
    pub geometry: &'a [SensorGeometry],
}

/// The room's field with the full disc rules of its model: the field model
/// of a fit ([`FieldModel::fit`] is the anchored search of [`fit_anchored`])
/// and of its bound.
impl FieldModel for RoomFitProblem<'_> {
    type Field = CVector3;
    fn problem(&self) -> &FitProblem<'_> {
        &self.base
    }
    fn field(&self, i: usize, pose: &Pose) -> CVector3 {
        ByRules(self, None).field(i, pose)
    }
    fn field_with_pose_columns(&self, i: usize, pose: &Pose, b: &Basis) -> FieldColumns {
        ByRules(self, None).field_with_pose_columns(i, pose, b)
    }
    fn fit(&self, start: &Pose, options: &SolverOptions) -> Fit {
        fit_anchored(self, start, options)
    }
    /// The point dipole's coarse search of the box (the room's field differs
    /// from it by centimetres, well inside its basin), then the room's fit
    /// from there.
    fn fit_global(&self, min_m: &Vector3<f64>, max_m: &Vector3<f64>, o: &SolverOptions) -> Fit {
        self.fit(&self.base.fit_global(min_m, max_m, o).pose, o)
    }
}

/// The room's field with each sensor's disc rules (the model's own where
/// `None`); [`fit_lm`] on it is the reference the anchored fit is held
/// against (the same minimum, at several times the cost).
#[derive(Debug, Clone, Copy)]
pub struct ByRules<'a>(pub &'a RoomFitProblem<'a>, pub Option<&'a [Quadrature]>);

impl ByRules<'_> {
    fn rule(&self, i: usize) -> Quadrature {
        self.1.map_or(self.0.model.quadrature, |r| r[i])
    }
}

impl FieldModel for ByRules<'_> {
    type Field = CVector3;
    fn problem(&self) -> &FitProblem<'_> {
        &self.0.base
    }
    fn field(&self, i: usize, pose: &Pose) -> CVector3 {
        let p = self.0;
        p.model
            .sensor_field_by(self.rule(i), &p.geometry[i], pose, p.base.moment_am2)
    }
    fn field_with_pose_columns(&self, i: usize, pose: &Pose, b: &Basis) -> FieldColumns {
        let p = self.0;
        let (g, m) = (&p.geometry[i], p.base.moment_am2);
        p.model
            .sensor_field_with_pose_columns_by(self.rule(i), g, pose, m, &b.0, &b.1)
    }
}

/// Each sensor's disc rules for a fit from `start`: the smallest whose error
/// stays below a hundredth of σ ([`RoomModel::rule_for_noise`]), chosen
/// once so that every step of a fit sees the same model.
pub fn fit_rules(problem: &RoomFitProblem<'_>, start: &Pose) -> Vec<Quadrature> {
    problem
        .geometry
        .iter()
        .map(|g| {
            problem.model.rule_for_noise(
                g,
                start,
                problem.base.moment_am2,
                problem.base.sigma_a_per_m,
            )
        })
        .collect()
}

/// How far apart two poses are: position, m, and normal, rad.
fn moved(a: &Pose, b: &Pose) -> (f64, f64) {
    (
        (a.position_m - b.position_m).norm(),
        a.normal.dot(&b.normal).clamp(-1.0, 1.0).acos(),
    )
}

/// What the room adds to the point dipole at one pose, per sensor: the
/// difference of the field and of its pose columns (in the anchor's
/// tangent basis).
struct Correction {
    anchor: Pose,
    basis: (Vector3<f64>, Vector3<f64>),
    terms: Vec<(CVector3, [CVector3; 5])>,
}

fn to_c(x: &Vector3<f64>) -> CVector3 {
    x.map(|r| Complex64::new(r, 0.0))
}

impl Correction {
    /// The room's field at `anchor` (the expensive part) with each sensor's
    /// disc rules `rules`, and the cost there.
    /// Also the room's own normal equations there.
    fn at(
        problem: &RoomFitProblem<'_>,
        anchor: &Pose,
        rules: &[Quadrature],
    ) -> (Self, f64, (Matrix5<f64>, Vector5<f64>)) {
        let basis = tangent_basis(&anchor.normal);
        let inv_sigma = problem.base.sigma_a_per_m.recip();
        let m = problem.base.moment_am2;
        let mut cost = 0.0;
        let mut jtj = Matrix5::zeros();
        let mut jtr = Vector5::zeros();
        let terms = problem
            .base
            .observations
            .iter()
            .zip(problem.geometry)
            .zip(rules)
            .map(|((o, g), rule)| {
                let (h, cols) = problem
                    .model
                    .sensor_field_with_pose_columns_by(*rule, g, anchor, m, &basis.0, &basis.1);
                cost += CVector3::cost(o, &h, inv_sigma);
                let (r, j) = CVector3::terms(o, &h, &cols, inv_sigma);
                add_normal(&mut jtj, &mut jtr, &r, &j);
                let (hd, cd) = crate::dipole::field_with_pose_columns(
                    &g.position_m,
                    anchor,
                    m,
                    &basis.0,
                    &basis.1,
                );
                (
                    h - to_c(&hd),
                    std::array::from_fn(|j| cols[j] - to_c(&cd[j])),
                )
            })
            .collect();
        mirror_upper(&mut jtj);
        (
            Self {
                anchor: *anchor,
                basis,
                terms,
            },
            cost,
            (jtj, jtr),
        )
    }
}

/// The surrogate of [`fit_anchored`]: the point dipole at a pose plus the
/// room's difference at the anchor, carried to first order.
struct Surrogate<'a>(&'a RoomFitProblem<'a>, Correction);

impl FieldModel for Surrogate<'_> {
    type Field = CVector3;
    fn problem(&self) -> &FitProblem<'_> {
        &self.0.base
    }
    fn field(&self, i: usize, pose: &Pose) -> CVector3 {
        self.field_with_pose_columns(i, pose, &tangent_basis(&pose.normal))
            .0
    }
    #[inline]
    fn field_with_pose_columns(&self, i: usize, pose: &Pose, (u, v): &Basis) -> FieldColumns {
        let Self(problem, c) = self;
        let (ua, va) = c.basis;
        let dn = pose.normal.into_inner() - c.anchor.normal.into_inner();
        let dp = pose.position_m - c.anchor.position_m;
        let delta = [dp.x, dp.y, dp.z, dn.dot(&ua), dn.dot(&va)];
        let (dh, dcols) = &c.terms[i];
        let (hd, cd) = crate::dipole::field_with_pose_columns(
            &problem.geometry[i].position_m,
            pose,
            problem.base.moment_am2,
            u,
            v,
        );
        let mut h = to_c(&hd) + dh;
        for (c, d) in dcols.iter().zip(delta) {
            h += c * Complex64::new(d, 0.0);
        }
        let turn = |w: &Vector3<f64>| {
            dcols[3] * Complex64::new(w.dot(&ua), 0.0) + dcols[4] * Complex64::new(w.dot(&va), 0.0)
        };
        let cols = [
            to_c(&cd[0]) + dcols[0],
            to_c(&cd[1]) + dcols[1],
            to_c(&cd[2]) + dcols[2],
            to_c(&cd[3]) + turn(u),
            to_c(&cd[4]) + turn(v),
        ];
        (h, cols)
    }
}

/// The fit of eq. (38) with the room's field, from `start`.
///
/// The room's field costs up to a hundred point-dipole evaluations per
/// sensor. Each sensor takes the smallest disc rules whose error stays below
/// a hundredth of its noise ([`RoomModel::rule_for_noise`]: a few nodes for
/// a sensor metres away, the full rule close by), and the field is not
/// evaluated at every step: Levenberg-Marquardt runs on
/// the point dipole plus the room's difference from it, taken with its
/// Jacobian at an anchor pose (a surrogate exact to first order there);
/// where it lands becomes the next anchor. At a fixed point the surrogate's
/// value and Jacobian are the room's, so the result is the room's own
/// maximum-likelihood pose; the difference is smooth and small (a few per
/// cent of the field), so two or three anchors suffice from a warm start.
/// The surrogate's error after the first anchor is of the order of the
/// correction's curvature times the start's error squared, well inside
/// Gauss-Newton's quadratic range, so from the second anchor on one step of
/// the room's own normal equations (which the anchor's columns give) takes
/// the place of a run on the surrogate while it descends.
/// The cost reported is the room's cost at the returned pose, by those
/// rules, to a thousandth of a unit of χ² (after a last step that lowers it
/// by less than a hundredth, its Gauss-Newton model's).
pub fn fit_anchored(problem: &RoomFitProblem<'_>, start: &Pose, options: &SolverOptions) -> Fit {
    const MAX_ANCHORS: u32 = 12;
    const PREDICTED_DECREASE: f64 = 0.01;
    // The first anchor's surrogate is itself a few micrometres off the
    // room's minimum, and the Gauss-Newton step after it converges
    // quadratically: a run on it to 1e-9 only chases the cost's rounding
    // (three of seven iterations in the benchmark), so it stops at 1e-7, a
    // thousandth of the smallest bound.
    let first = SolverOptions {
        step_tolerance_m: options.step_tolerance_m.max(1e-7),
        step_tolerance_rad: options.step_tolerance_rad.max(1e-7),
        ..*options
    };
    // The anchors stop when the surrogate's minimum is the anchor itself to
    // well below any error the noise allows (the bound is 1e-4 m and above).
    let (tol_m, tol_rad) = (
        options.step_tolerance_m.max(1e-8),
        options.step_tolerance_rad.max(1e-8),
    );
    // Chosen once, so that every anchor sees the same model and they settle.
    let rules = fit_rules(problem, start);
    let by_rules = ByRules(problem, Some(&rules));
    let mut anchor = *start;
    let mut iterations = 0;
    let mut converged = false;
    let mut cost = f64::INFINITY;
    let mut previous = None;
    // The anchors converge quadratically (the surrogate is exact to first
    // order), `e' ≈ C·e²` with `C` read from the last two moves: where the
    // next would move less than the tolerance, the landing is taken.
    let settled = |d: f64, before: f64, tol: f64| {
        d < tol || (before > 0.0 && d.powi(3) < tol * before * before)
    };
    for _ in 0..MAX_ANCHORS {
        let (correction, exact_cost, (jtj, jtr)) = Correction::at(problem, &anchor, &rules);
        cost = exact_cost;
        // From the second anchor on the fit is in Gauss-Newton's quadratic
        // range: one step of the room's own normal equations there lands
        // where a run on the surrogate would, at a fraction of the cost;
        // the room's field there (no columns) gives its cost.
        if let Some((pm, pa)) = previous {
            if let Some(step) = jtj.cholesky().map(|c| -c.solve(&jtr)) {
                let next = retract(&anchor, &step);
                let (dm, da) = moved(&anchor, &next);
                // The Gauss-Newton model of the cost at the landing,
                // `c + 2δᵀJᵀr + δᵀJᵀJδ = c + δᵀJᵀr`, leaves out only the
                // residuals' curvature, a few per cent of the decrease in a
                // fit at the noise: where the decrease is below a hundredth
                // of a unit of χ², the model's cost is taken (off by less
                // than a thousandth) and the room's field is not evaluated
                // there again.
                let decrease = -step.dot(&jtr);
                if settled(dm, pm, tol_m)
                    && settled(da, pa, tol_rad)
                    && (0.0..PREDICTED_DECREASE).contains(&decrease)
                {
                    iterations += 1;
                    anchor = next;
                    cost = (cost - decrease).max(0.0);
                    converged = true;
                    break;
                }
                let next_cost = crate::solver::cost(&by_rules, &next);
                if next_cost <= cost {
                    iterations += 1;
                    anchor = next;
                    cost = next_cost;
                    if settled(dm, pm, tol_m) && settled(da, pa, tol_rad) {
                        converged = true;
                        break;
                    }
                    previous = Some((dm, da));
                    continue;
                }
            }
        }
        // The surrogate's runs stop by the step and cost rules alone.
        let run = if previous.is_none() { first } else { *options };
        let run = SolverOptions {
            decrease_tolerance: 0.0,
            ..run
        };
        let out = fit_lm(&Surrogate(problem, correction), &anchor, &run);
        iterations += out.iterations;
        let (dm, da) = moved(&anchor, &out.pose);
        if !out.pose.position_m.iter().all(|x| x.is_finite()) {
            break;
        }
        if dm < tol_m && da < tol_rad {
            converged = out.converged;
            break;
        }
        if let Some((pm, pa)) = previous {
            if settled(dm, pm, tol_m) && settled(da, pa, tol_rad) {
                anchor = out.pose;
                cost = crate::solver::cost(&by_rules, &anchor);
                converged = out.converged;
                break;
            }
        }
        previous = Some((dm, da));
        anchor = out.pose;
    }
    Fit {
        pose: anchor,
        cost,
        iterations,
        converged,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bound::PoseBound;
    use crate::room::{CoilModel, Conductor, Side, TxModel};
    use crate::solver::Observation;
    use crate::testkit::{office_moment_am2, office_sensor_positions, office_sigma};
    use crate::{CMatrix3, CVector3};
    use nalgebra::Rotation3;

    fn fit_pose_direct(
        problem: &RoomFitProblem<'_>,
        rules: &[Quadrature],
        start: &Pose,
        options: &SolverOptions,
    ) -> Fit {
        fit_lm(&ByRules(problem, Some(rules)), start, options)
    }

    /// The room's bound from sensors of `geometry` with their whitenings.
    fn pose_bound(
        model: &RoomModel,
        sensors: &[(SensorGeometry, CMatrix3)],
        pose: &Pose,
        moment: f64,
    ) -> Option<PoseBound> {
        let geometry: Vec<_> = sensors.iter().map(|s| s.0).collect();
        let obs: Vec<_> = sensors
            .iter()
            .map(|(g, w)| Observation {
                whitening: Some(*w),
                ..Observation::new(g.position_m, CVector3::zeros())
            })
            .collect();
        let base = FitProblem {
            observations: &obs,
            moment_am2: moment,
            sigma_a_per_m: f64::NAN,
        };
        let problem = RoomFitProblem {
            base,
            model,
            geometry: &geometry,
        };
        crate::bound::pose_bound_of(&problem, pose)
    }

    fn room() -> RoomModel {
        RoomModel {
            tx: TxModel::Loop { radius_m: 0.1 },
            coil: CoilModel::Loop { radius_m: 0.15 },
            conductors: vec![Conductor::from_conductivity(-0.05, Side::Below, 4.0, 125e3)],
            quadrature: Default::default(),
        }
    }

    fn geometry() -> Vec<SensorGeometry> {
        office_sensor_positions()
            .into_iter()
            .enumerate()
            .map(|(i, p)| SensorGeometry {
                position_m: p,
                rotation: Rotation3::from_euler_angles(0.1 * i as f64, 0.2, -0.3),
                coil_offsets_m: [
                    Vector3::new(0.01, -0.004, 0.0),
                    Vector3::new(-0.012, 0.0, 0.006),
                    Vector3::new(0.0, 0.015, -0.01),
                ],
            })
            .collect()
    }

    fn observe(model: &RoomModel, geometry: &[SensorGeometry], pose: &Pose) -> Vec<Observation> {
        observe_by(
            model,
            &vec![model.quadrature; geometry.len()],
            geometry,
            pose,
        )
    }

    fn observe_by(
        model: &RoomModel,
        rules: &[Quadrature],
        geometry: &[SensorGeometry],
        pose: &Pose,
    ) -> Vec<Observation> {
        geometry
            .iter()
            .zip(rules)
            .enumerate()
            .map(|(i, (g, rule))| {
                let h = model.sensor_field_by(*rule, g, pose, office_moment_am2());
                Observation::new(
                    g.position_m,
                    h * Complex64::from_polar(1.0, 0.7 * i as f64 - 2.0),
                )
            })
            .collect()
    }

    #[test]
    fn noise_free_room_data_give_back_the_pose() {
        let model = room();
        let geometry = geometry();
        let truth = Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7);
        let start = retract(&truth, &Vector5::new(0.05, -0.03, 0.02, 0.04, -0.03));
        // The data by the rules the fit will take (a hundredth of σ from the
        // full rule's): the fit's own model, which it must then give back
        // exactly.
        let rules: Vec<_> = geometry
            .iter()
            .map(|g| model.rule_for_noise(g, &start, office_moment_am2(), office_sigma()))
            .collect();
        let obs = observe_by(&model, &rules, &geometry, &truth);
        let problem = RoomFitProblem {
            base: FitProblem {
                observations: &obs,
                moment_am2: office_moment_am2(),
                sigma_a_per_m: office_sigma(),
            },
            model: &model,
            geometry: &geometry,
        };
        assert_eq!(fit_rules(&problem, &start), rules);
        let fit = fit_pose(&problem, &start, &SolverOptions::default());
        assert!(fit.converged);
        assert!(
            (fit.pose.position_m - truth.position_m).norm() < 1e-7,
            "{:?}",
            fit.pose
        );
        assert!(fit.cost < 1e-6, "{}", fit.cost);
        // The point dipole's fit of the same data is centimetres off and its
        // cost is far beyond the noise: the room is not a dipole.
        let dipole = crate::solver::fit_pose(&problem.base, &start, &SolverOptions::default());
        assert!((dipole.pose.position_m - truth.position_m).norm() > 1e-3);
        assert!(dipole.cost > 1e3, "{}", dipole.cost);
    }

    #[test]
    fn the_cached_fit_finds_the_direct_fits_minimum_on_noisy_data() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let model = room();
        let geometry = geometry();
        let sigma = office_sigma();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let normal = Normal::new(0.0, sigma / std::f64::consts::SQRT_2).unwrap();
        for truth in [
            Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7),
            Pose::from_angles(Vector3::new(5.2, 1.0, 0.5), 0.3, -2.0),
            Pose::from_angles(Vector3::new(1.5, 3.8, 2.2), 2.6, 1.9),
        ] {
            let mut obs = observe(&model, &geometry, &truth);
            for o in &mut obs {
                for c in o.field.iter_mut() {
                    *c += Complex64::new(normal.sample(&mut rng), normal.sample(&mut rng));
                }
            }
            let problem = RoomFitProblem {
                base: FitProblem {
                    observations: &obs,
                    moment_am2: office_moment_am2(),
                    sigma_a_per_m: sigma,
                },
                model: &model,
                geometry: &geometry,
            };
            let options = SolverOptions::default();
            // A warm start, and one from a coarse search's distance.
            let far = retract(&truth, &Vector5::new(-0.12, 0.08, 0.1, -0.1, 0.15));
            let fits: Vec<_> = [
                retract(&truth, &Vector5::new(0.02, -0.01, 0.01, 0.015, -0.01)),
                far,
            ]
            .iter()
            .map(|start| {
                let cached = fit_pose(&problem, start, &options);
                let rules = fit_rules(&problem, start);
                let direct = fit_pose_direct(&problem, &rules, start, &options);
                assert!(cached.converged && direct.converged);
                let (dm, da) = moved(&cached.pose, &direct.pose);
                assert!(dm < 1e-7 && da < 1e-7, "{dm:e} m, {da:e} rad");
                // The last step's cost is its Gauss-Newton model's.
                assert!(
                    (cached.cost - direct.cost).abs() < 1e-3,
                    "{} vs {}",
                    cached.cost,
                    direct.cost
                );
                (cached, rules)
            })
            .collect();
            let (cached, rules) = fits[0].clone();
            let start = retract(&truth, &Vector5::new(0.02, -0.01, 0.01, 0.015, -0.01));
            // The rules a hundredth of σ allows move the minimum by a small
            // part of what the noise does: against the full rule's.
            let full = vec![model.quadrature; geometry.len()];
            let exact = fit_pose_direct(&problem, &full, &start, &options);
            let whitened: Vec<_> = geometry
                .iter()
                .map(|g| {
                    (
                        *g,
                        CMatrix3::identity() * Complex64::new(sigma.recip(), 0.0),
                    )
                })
                .collect();
            let bound =
                pose_bound(&model, &whitened, &exact.pose, office_moment_am2()).expect("bound");
            let (dm, da) = moved(&cached.pose, &exact.pose);
            assert!(
                dm < 0.03 * bound.position_m && da < 0.03 * bound.angle_rad,
                "{dm:e} m of {:e}, {da:e} rad of {:e}; rules {rules:?}",
                bound.position_m,
                bound.angle_rad
            );
            // The noise moved the pose, by about what the bound says.
            assert!((cached.pose.position_m - truth.position_m).norm() > 1e-7);
        }
    }

    #[test]
    fn the_room_bound_without_effects_is_the_dipole_bound() {
        let model = RoomModel::point_dipole();
        let pose = Pose::from_angles(Vector3::new(2.0, 3.0, 1.2), 0.9, -0.4);
        let sigma = office_sigma();
        let w = CMatrix3::identity() * Complex64::new(1.0 / sigma, 0.0);
        let sensors: Vec<_> = geometry()
            .into_iter()
            .map(|g| (SensorGeometry::concentric(g.position_m, g.rotation), w))
            .collect();
        let b = pose_bound(&model, &sensors, &pose, office_moment_am2()).unwrap();
        let plain = crate::bound::pose_bound(
            &office_sensor_positions(),
            &pose,
            office_moment_am2(),
            sigma,
        )
        .unwrap();
        assert!((b.position_m / plain.position_m - 1.0).abs() < 1e-9);
        assert!((b.angle_rad / plain.angle_rad - 1.0).abs() < 1e-9);
        // With the floor's complex image the phases couple to the pose and
        // the bound can only loosen or stay, never tighten beyond the
        // coherent bound of the same field.
        let room = room();
        let with_room = pose_bound(&room, &sensors, &pose, office_moment_am2()).unwrap();
        assert!(with_room.position_m.is_finite() && with_room.position_m > 0.5 * plain.position_m);
    }
}
