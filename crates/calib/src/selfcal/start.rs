//! The start of the self-calibration: the capture read into the joint
//! problem (without prisms, or with the anchors' prisms), and G started
//! from the anchors (the paper's eq. 36 at their poses), from the realness
//! of the field, or from the nominal G of eq. (28), with one common scale
//! fitted before the loop (the parent module's doc says why each).

use super::rounds::{MIN_POINTS, fit_problem, observations, points_seen_by, relocalize};
use super::{MIN_ANCHORS, SelfCalError, SelfCalOptions, Start};
use crate::joint::{
    JointProblem, JointState, Loss, PointData, PoseState, SolveOptions, field_readings,
};
use crate::paper::{CalibrationPoint, PaperOptions, SensorStart, calibrate_sensor};
use localize::capture::{Capture, CaptureRecord};
use localize::prisms::fit_reference;
use localize::solver::{SolverOptions, fit_pose};
use localize::{CMatrix3, CVector3, Complex64, Pose};
use nalgebra::{Matrix3, Vector3};

/// What the loop starts from.
pub(super) struct Begun {
    pub problem: JointProblem,
    pub state: JointState,
    /// Where the multi-start localization searches.
    pub box_m: (Vector3<f64>, Vector3<f64>),
    /// The joint solves, the poses held in the room.
    pub solver: SolveOptions,
    /// The first localization's poses, where G did not start from anchors.
    pub first_poses: Option<Vec<PoseState>>,
    pub started_from_anchors: bool,
    /// Per sensor, the points left out for a saturated coil.
    pub saturated: Vec<usize>,
    /// Points left out: fewer than two sensors without a saturated coil.
    pub skipped: Vec<u32>,
}

/// The inputs a self-calibration cannot work with.
pub(super) fn check_inputs(
    moment_am2: f64,
    sigma_a_per_m: f64,
    options: &SelfCalOptions,
) -> Result<(), SelfCalError> {
    let good = |x: f64| x.is_finite() && x > 0.0;
    if !good(sigma_a_per_m) {
        return Err(SelfCalError::BadSigma(sigma_a_per_m));
    }
    if !good(moment_am2) {
        return Err(SelfCalError::BadMoment(moment_am2));
    }
    if let Some(t) = &options.tachymeter {
        if !good(t.sigma_m) {
            return Err(SelfCalError::BadPrismSigma(t.sigma_m));
        }
        let o = t.prism_offsets_m.map(Vector3::from);
        if fit_reference(&o, &o).is_none() {
            return Err(SelfCalError::CollinearPrisms(t.prism_offsets_m));
        }
    }
    Ok(())
}

/// Read `capture` and start G and the poses as `how` says.
pub(super) fn begin(
    capture: &Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    options: &SelfCalOptions,
    how: Start,
) -> Result<Begun, SelfCalError> {
    check_inputs(moment_am2, sigma_a_per_m, options)?;
    let Points {
        problem,
        anchors,
        saturated,
        skipped,
    } = read_points(capture, sensors, moment_am2, sigma_a_per_m, options)?;
    let box_m = options.search_box_m.unwrap_or_else(|| {
        let first = sensors[0].position_m;
        sensors.iter().fold((first, first), |(lo, hi), s| {
            (lo.inf(&s.position_m), hi.sup(&s.position_m))
        })
    });

    // The poses stay in the room (with a margin for points near a wall):
    // see `SolveOptions::position_bounds_m`.
    let margin = Vector3::repeat(0.5);
    let solver = SolveOptions {
        position_bounds_m: options
            .solver
            .position_bounds_m
            .or(Some((box_m.0 - margin, box_m.1 + margin))),
        ..options.solver
    };
    // Four anchors or more seen by every sensor start G by the paper's
    // calibration at their poses (module doc). Else the realness start,
    // which needs no reference.
    let anchor_g = (options.anchors && how == Start::Preferred)
        .then(|| g_from_anchors(&problem, &anchors, sensors))
        .flatten();
    let started_from_anchors = anchor_g.is_some();
    let start: Vec<PoseState> = anchors
        .iter()
        .map(|a| a.unwrap_or(PoseState::from_pose(&Pose::new(box_m.0, Vector3::z()), 0.0)))
        .collect();
    let mut state = JointState {
        room: None,
        g: anchor_g.unwrap_or_else(|| {
            if options.realness_start && how == Start::Preferred {
                realness_g(&problem, &start, sensors, &box_m, &options.localize)
            } else {
                sensors.iter().map(|s| s.g_start).collect()
            }
        }),
        poses: start,
    };
    let mut first_poses: Option<Vec<PoseState>> = None;
    if !started_from_anchors {
        relocalize(
            &problem,
            &state.g,
            &mut state.poses,
            None,
            &box_m,
            &options.localize,
        );
        let c = common_scale(&problem, &state.g, &state.poses, &options.localize);
        for g in &mut state.g {
            *g *= Complex64::new(c, 0.0);
        }
        first_poses = Some(state.poses.clone());
    }
    Ok(Begun {
        problem,
        state,
        box_m,
        solver,
        first_poses,
        started_from_anchors,
        saturated,
        skipped,
    })
}

/// What the loop works on, read from the capture.
pub(super) struct Points {
    pub problem: JointProblem,
    /// Per point, the anchor's start (its reference), where it has one and
    /// anchors are on.
    anchors: Vec<Option<PoseState>>,
    saturated: Vec<usize>,
    skipped: Vec<u32>,
}

pub(super) fn read_points(
    capture: &Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    options: &SelfCalOptions,
) -> Result<Points, SelfCalError> {
    let offsets = options
        .tachymeter
        .map(|t| t.prism_offsets_m.map(Vector3::from));
    let mut points = Vec::new();
    let mut anchors = Vec::new();
    let mut saturated = vec![0usize; sensors.len()];
    let mut skipped = Vec::new();
    for record in &capture.records {
        if let Some(r) = record
            .sensors
            .iter()
            .find(|r| !sensors.iter().any(|s| s.address == r.address))
        {
            return Err(SelfCalError::UnknownSensor {
                k: record.k,
                address: r.address,
            });
        }
        let readings = field_readings(record, sensors, &mut saturated);
        let (anchor, prisms) = anchor_of(record, options, offsets.as_ref());
        if prisms.is_none() && readings.len() < 2 {
            // Two sensors give 12 real equations for 5 + 2 unknowns; fewer
            // and no prisms leave the pose undetermined.
            skipped.push(record.k);
            continue;
        }
        points.push(PointData {
            k: record.k,
            readings,
            prisms_m: prisms,
        });
        anchors.push(anchor);
    }
    for (i, s) in sensors.iter().enumerate() {
        let n = points_seen_by(&points, i);
        if n < MIN_POINTS {
            return Err(SelfCalError::TooFewPoints {
                address: s.address,
                points: n,
            });
        }
    }
    let problem = JointProblem {
        room: None,
        sensors_m: sensors.iter().map(|s| s.position_m).collect(),
        gauge: sensors.iter().map(|s| s.g_start).collect(),
        points,
        moment_am2,
        sigma_a_per_m,
        prism_offsets_m: offsets.unwrap_or([Vector3::zeros(); 3]),
        prism_sigma_m: options.tachymeter.map_or(1.0, |t| t.sigma_m),
        field_loss: Loss::Squared,
        prism_loss: Loss::Squared,
        scale_pin: None,
    };
    Ok(Points {
        problem,
        anchors,
        saturated,
        skipped,
    })
}

/// A record's anchor: its reference pose (the prisms' rigid fit, with the
/// roll, where the tachymeter's geometry is known) and the prisms to fit.
fn anchor_of(
    record: &CaptureRecord,
    options: &SelfCalOptions,
    offsets: Option<&[Vector3<f64>; 3]>,
) -> (Option<PoseState>, Option<[Vector3<f64>; 3]>) {
    let Some(reference) = record.reference.as_ref().filter(|_| options.anchors) else {
        return (None, None);
    };
    let prisms = reference.prisms_m.map(Vector3::from);
    if let Some(fit) = offsets.and_then(|o| fit_reference(o, &prisms)) {
        return (
            Some(PoseState::at(fit.pose.position_m, &fit.rotation)),
            Some(prisms),
        );
    }
    (Some(PoseState::from_pose(&reference.pose(), 0.0)), None)
}

/// The realness start of one sensor: `X` real with `G_nom·(I + jX)·V_k`
/// real up to a phase at every point, by alternating between each point's
/// phase (given X, the α that makes `(I + jX)V e^{−jα}` most nearly real)
/// and X (given the phases, linear least squares), each point's voltages
/// normalised so that every point counts alike. `None` when the points do
/// not determine X.
pub fn realness_start(v_rx: &[CVector3], steps: u32) -> Option<Matrix3<f64>> {
    let units: Vec<CVector3> = v_rx
        .iter()
        .filter(|v| v.norm() > 0.0)
        .map(|v| v / Complex64::new(v.norm(), 0.0))
        .collect();
    if units.len() < 4 {
        return None;
    }
    let j = Complex64::new(0.0, 1.0);
    let mut x = Matrix3::<f64>::zeros();
    for _ in 0..steps {
        let d = CMatrix3::identity() + x.map(|e| j * e);
        let (mut qp, mut pp) = (Matrix3::<f64>::zeros(), Matrix3::<f64>::zeros());
        for v in &units {
            let w = d * v;
            let a = w.map(|z| z.im);
            let b = w.map(|z| z.re);
            // min over α of ‖a cos α − b sin α‖²: the smaller eigenvector of
            // [[a·a, −a·b], [−a·b, b·b]].
            let (aa, ab, bb) = (a.dot(&a), a.dot(&b), b.dot(&b));
            let alpha = 0.5 * (-2.0 * ab).atan2(aa - bb) + std::f64::consts::FRAC_PI_2;
            let u = v * Complex64::from_polar(1.0, -alpha);
            let (p, q) = (u.map(|z| z.re), u.map(|z| z.im));
            qp += q * p.transpose();
            pp += p * p.transpose();
        }
        let next = -(qp * pp.try_inverse()?);
        let change = (next - x).norm();
        x = next;
        if change < 1e-10 {
            break;
        }
    }
    x.iter().all(|e| e.is_finite()).then_some(x)
}

/// The member `φ` of the family that realness leaves (`t = tan φ`):
/// `I + jX_t` with `X_t = (I − tX)⁻¹(X + tI)`, as real up to a phase as
/// `I + jX` (it is `(I − tX)⁻¹·(1 + jt)·(I + jX)`: a real matrix on the left,
/// a complex scalar), but a different real distortion of the field, which
/// only the geometry tells apart.
pub fn realness_member(x: &Matrix3<f64>, phi: f64) -> Option<Matrix3<f64>> {
    let (s, c) = phi.sin_cos();
    (Matrix3::identity() * c - x * s)
        .try_inverse()
        .map(|m| m * (x * c + Matrix3::identity() * s))
}

/// Members of the family tried per sensor.
const MEMBERS: usize = 36;

/// `G_nom·(I + jX)`.
fn with_imaginary(g_nom: &CMatrix3, x: &Matrix3<f64>) -> CMatrix3 {
    g_nom * (CMatrix3::identity() + x.map(|e| Complex64::new(0.0, e)))
}

/// The start of G from the field alone (module doc): per sensor the
/// realness X, then the member of its family that fits the geometry best,
/// alternating with a localization of every point, a few times. Sensors
/// whose nominal G is not real, or whose points do not determine X, keep
/// the nominal G.
fn realness_g(
    problem: &JointProblem,
    start: &[PoseState],
    sensors: &[SensorStart],
    box_m: &(Vector3<f64>, Vector3<f64>),
    options: &SolverOptions,
) -> Vec<CMatrix3> {
    let xs: Vec<Option<Matrix3<f64>>> = sensors
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let g = s.g_start;
            let real = g.iter().all(|z| z.im.abs() <= 1e-9 * g.norm());
            let v: Vec<CVector3> = problem
                .points
                .iter()
                .filter_map(|p| p.readings.iter().find(|r| r.sensor == i).map(|r| r.v_rx))
                .collect();
            real.then(|| realness_start(&v, 200)).flatten()
        })
        .collect();
    // First the member closest to the nominal (the smallest ‖X_t‖).
    let mut phis: Vec<f64> = xs
        .iter()
        .map(|x| {
            let Some(x) = x else { return 0.0 };
            let grid = (0..4 * MEMBERS).map(|i| {
                -std::f64::consts::FRAC_PI_2
                    + std::f64::consts::PI * (i as f64 + 0.5) / (4 * MEMBERS) as f64
            });
            grid.min_by(|a, b| {
                let n = |p: f64| realness_member(x, p).map_or(f64::INFINITY, |m| m.norm());
                n(*a).total_cmp(&n(*b))
            })
            .unwrap_or(0.0)
        })
        .collect();
    let g_of = |phis: &[f64]| -> Vec<CMatrix3> {
        sensors
            .iter()
            .zip(&xs)
            .zip(phis)
            .map(
                |((s, x), &phi)| match x.and_then(|x| realness_member(&x, phi)) {
                    Some(xt) => with_imaginary(&s.g_start, &xt),
                    None => s.g_start,
                },
            )
            .collect()
    };
    // The anchors with prisms keep their start; the others are localized.
    let mut poses = start.to_vec();
    for _ in 0..4 {
        let g = g_of(&phis);
        relocalize(problem, &g, &mut poses, None, box_m, options);
        let mut changed = false;
        for (i, x) in xs.iter().enumerate() {
            let Some(x) = x else { continue };
            let fields: Vec<(Vector3<f64>, CVector3)> = problem
                .points
                .iter()
                .zip(&poses)
                .filter_map(|(p, ps)| {
                    let r = p.readings.iter().find(|r| r.sensor == i)?;
                    let h = localize::dipole::field(
                        &problem.sensors_m[i],
                        &ps.pose(),
                        problem.moment_am2,
                    );
                    Some((h, r.v_rx))
                })
                .collect();
            // The sensor's misfit at these poses with the best common real
            // scale (a member carries a scale of its own): Σ‖H‖² −
            // (Σ|Hᵀz|)²/Σ‖z‖², relative to Σ‖H‖².
            let misfit = |phi: f64| {
                let Some(xt) = realness_member(x, phi) else {
                    return f64::INFINITY;
                };
                let g = with_imaginary(&sensors[i].g_start, &xt);
                let (mut hh, mut hz, mut zz) = (0.0, 0.0, 0.0);
                for (h, v) in &fields {
                    let z = g * v;
                    hh += h.norm_squared();
                    hz += h.map(|e| Complex64::new(e, 0.0)).dotc(&z).norm();
                    zz += z.norm_squared();
                }
                1.0 - hz * hz / (zz * hh).max(f64::MIN_POSITIVE)
            };
            let best = (0..MEMBERS)
                .map(|m| {
                    -std::f64::consts::FRAC_PI_2
                        + std::f64::consts::PI * (m as f64 + 0.5) / MEMBERS as f64
                })
                .chain([phis[i]])
                .min_by(|a, b| misfit(*a).total_cmp(&misfit(*b)))
                .unwrap_or(phis[i]);
            if (best - phis[i]).abs() > 1e-12 {
                changed = true;
                phis[i] = best;
            }
        }
        if !changed {
            break;
        }
    }
    g_of(&phis)
}

/// The common scale of every G that fits the field best, poses localized
/// (from `poses`) at each trial scale. The moment and the common scale of
/// the G are one unknown to the field (`G·V = H(m)` is linear in both), so
/// a start whose scale is off is a start off for every sensor at once, and
/// one the loop does not always recover from (a moment set 1.2× too large
/// led it to a false minimum): the scale is a one-dimensional fit, done
/// once, before the loop. Golden section on `ln c` over `[½, 2]`.
fn common_scale(
    problem: &JointProblem,
    g: &[CMatrix3],
    poses: &[PoseState],
    options: &SolverOptions,
) -> f64 {
    let cost = |ln_c: f64| -> f64 {
        let scaled: Vec<CMatrix3> = g
            .iter()
            .map(|g| g * Complex64::new(ln_c.exp(), 0.0))
            .collect();
        problem
            .points
            .iter()
            .zip(poses)
            .map(|(point, pose)| {
                let obs = observations(problem, point, &scaled, &problem.sensors_m);
                let fit_problem = fit_problem(problem, &obs);
                fit_pose(&fit_problem, &pose.pose(), options).cost
            })
            .sum::<f64>()
            // The residuals scale with G where the geometry lets the poses
            // follow (further off, the field weaker): per unit of scale,
            // what is left is the geometry's misfit, which a shrinking G
            // does not lower.
            / (2.0 * ln_c).exp()
    };
    let ratio = 0.5 * (5f64.sqrt() - 1.0);
    let (mut a, mut b) = (-std::f64::consts::LN_2, std::f64::consts::LN_2);
    let (mut x1, mut x2) = (b - ratio * (b - a), a + ratio * (b - a));
    let (mut f1, mut f2) = (cost(x1), cost(x2));
    for _ in 0..20 {
        if f1 <= f2 {
            b = x2;
            (x2, f2) = (x1, f1);
            x1 = b - ratio * (b - a);
            f1 = cost(x1);
        } else {
            a = x1;
            (x1, f1) = (x2, f2);
            x2 = a + ratio * (b - a);
            f2 = cost(x2);
        }
    }
    (0.5 * (a + b)).exp()
}

/// G from the paper's calibration (eq. 36) at the anchors' poses, for the
/// sensors that see at least [`MIN_ANCHORS`] of them; `None` otherwise.
fn g_from_anchors(
    problem: &JointProblem,
    anchors: &[Option<PoseState>],
    sensors: &[SensorStart],
) -> Option<Vec<CMatrix3>> {
    sensors
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let points: Vec<CalibrationPoint> = problem
                .points
                .iter()
                .zip(anchors)
                .filter_map(|(p, a)| {
                    let a = a.as_ref()?;
                    let r = p.readings.iter().find(|r| r.sensor == i)?;
                    Some(CalibrationPoint {
                        k: p.k,
                        h: localize::dipole::field(&s.position_m, &a.pose(), problem.moment_am2),
                        v_rx: r.v_rx,
                        floor_v: r.floor_v,
                    })
                })
                .collect();
            (points.len() >= MIN_ANCHORS).then(|| {
                calibrate_sensor(
                    &points,
                    &s.g_start,
                    problem.sigma_a_per_m,
                    &PaperOptions::default(),
                )
                .g
            })
        })
        .collect()
}
