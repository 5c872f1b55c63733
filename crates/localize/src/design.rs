//! Experiment design from the Cramér-Rao bound: where to mount the sensors
//! and how strong a TX to drive, before anything is mounted.
//!
//! The bound is model.md's (field noise σ alone, [`crate::bound`]): the
//! Fisher information of a pose is a sum over sensors,
//! `F_p(S) = Σ_{s∈S} F_{s,p}` with `F_{s,p} = (2/σ²)·J_{s,p}ᵀJ_{s,p}`, so
//! each candidate sensor's contribution at each target pose is computed once.
//! A sensor's rotation does not enter this bound (its coils see the whole
//! field vector and σ is isotropic), so a plan chooses positions; the
//! rotation it writes only turns the sensor to face the target.
//!
//! The placement objective is the RMS position bound over the targets,
//! `sqrt(mean_p tr₃ F_p(S)⁻¹)`, the figure `rig bound` prints. It is found
//! in two stages:
//!
//! 1. **Greedy log-det** on the surrogate `f(S) = Σ_p log det(εI + F_p(S))`.
//!    `log det(εI + ·)` of a sum of positive semidefinite terms is monotone
//!    and submodular in the set of terms, so the greedy set is within
//!    `(1 − 1/e)` of the best `N`-set for `f(S) − f(∅)` (Nemhauser, Wolsey
//!    and Fisher, 1978). This is D-optimality: it shrinks the volume of the
//!    error ellipsoid, not its trace.
//! 2. **Exchange** (Fedorov) on the objective itself: swap a chosen sensor
//!    for a candidate while that lowers the RMS bound. Each accepted swap
//!    lowers it, so the result is never worse than the greedy one and ends
//!    at a set no single swap improves; the A-criterion has no
//!    approximation guarantee of its own. The exchange also runs from a
//!    second start, greedy on the A-criterion, and the lower of the two
//!    local optima is kept (still never worse than stage 1's set).
//!
//! The calibration poses that lower the bound including the calibration's
//! own uncertainty are chosen by [`calibration`].
//!
//! The bound scales with the TX moment: `F ∝ (m/σ)²`, so at fixed σ every
//! bound is `∝ 1/m ∝ 1/(I·N)` ([`moment_scale_for_target`]).

pub mod calibration;

use crate::Pose;
use crate::dipole::field_with_jacobian;
use crate::pose::tangent_basis;
use nalgebra::{Matrix5, SMatrix, Vector3};

/// The surfaces of a box room a sensor can be mounted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Surface {
    /// `z = 0`.
    Floor,
    /// `z = room z`.
    Ceiling,
    /// `x = 0`.
    WallXLow,
    /// `x = room x`.
    WallXHigh,
    /// `y = 0`.
    WallYLow,
    /// `y = room y`.
    WallYHigh,
}

impl std::fmt::Display for Surface {
    /// As a person in the room says it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Surface::Floor => "on the floor",
            Surface::Ceiling => "on the ceiling",
            Surface::WallXLow => "on the wall x = 0",
            Surface::WallXHigh => "on the wall x = room x",
            Surface::WallYLow => "on the wall y = 0",
            Surface::WallYHigh => "on the wall y = room y",
        })
    }
}

impl Surface {
    /// The four walls.
    pub const WALLS: [Surface; 4] = [
        Surface::WallXLow,
        Surface::WallXHigh,
        Surface::WallYLow,
        Surface::WallYHigh,
    ];
}

/// A place a sensor may go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub position_m: Vector3<f64>,
    pub surface: Surface,
}

/// Candidate positions `offset_m` in front of each surface of a room of
/// `room_m`, on a grid of about `spacing_m` that keeps `offset_m` from the
/// other surfaces too (a sensor's housing needs the room). Edges shared by
/// two surfaces appear once, under the first surface listed.
pub fn surface_candidates(
    room_m: Vector3<f64>,
    surfaces: &[Surface],
    offset_m: f64,
    spacing_m: f64,
) -> Vec<Candidate> {
    let axis = |len: f64| -> Vec<f64> {
        let span = len - 2.0 * offset_m;
        if span <= 0.0 {
            return vec![len / 2.0];
        }
        let n = (span / spacing_m).round().max(1.0) as usize;
        (0..=n)
            .map(|i| offset_m + span * i as f64 / n as f64)
            .collect()
    };
    let grids = [axis(room_m.x), axis(room_m.y), axis(room_m.z)];
    let lo = offset_m;
    let hi = room_m - Vector3::repeat(offset_m);
    let mut out: Vec<Candidate> = Vec::new();
    for &surface in surfaces {
        // The surface's fixed axis and where it sits; the grid runs over
        // the other two, the lower axis outermost.
        let (fixed, at) = match surface {
            Surface::Floor => (2, lo),
            Surface::Ceiling => (2, hi.z),
            Surface::WallXLow => (0, lo),
            Surface::WallXHigh => (0, hi.x),
            Surface::WallYLow => (1, lo),
            Surface::WallYHigh => (1, hi.y),
        };
        let (outer, inner) = match fixed {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        for &a in &grids[outer] {
            for &b in &grids[inner] {
                let mut p = Vector3::repeat(at);
                p[outer] = a;
                p[inner] = b;
                if !out.iter().any(|c| (c.position_m - p).norm() < 1e-9) {
                    out.push(Candidate {
                        position_m: p,
                        surface,
                    });
                }
            }
        }
    }
    out
}

/// Target poses filling the box `lo..hi`: `n` points per axis, each with
/// the normals along x, y and z (the bound of a direction and its opposite
/// is the same).
pub fn volume_targets(lo: Vector3<f64>, hi: Vector3<f64>, n: usize) -> Vec<Pose> {
    let n = n.max(1);
    let at = |i: usize, a: f64, b: f64| {
        if n == 1 {
            (a + b) / 2.0
        } else {
            a + (b - a) * i as f64 / (n - 1) as f64
        }
    };
    let mut out = Vec::with_capacity(n * n * n * 3);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let p = Vector3::new(at(i, lo.x, hi.x), at(j, lo.y, hi.y), at(k, lo.z, hi.z));
                for normal in [Vector3::x(), Vector3::y(), Vector3::z()] {
                    out.push(Pose::new(p, normal));
                }
            }
        }
    }
    out
}

/// One sensor's Fisher information at one pose (σ-only, [`crate::bound`]).
fn sensor_information(
    sensor_m: &Vector3<f64>,
    pose: &Pose,
    moment_am2: f64,
    sigma_a_per_m: f64,
) -> Matrix5<f64> {
    let (u, v) = tangent_basis(&pose.normal);
    let fj = field_with_jacobian(sensor_m, pose, moment_am2);
    let mut j = SMatrix::<f64, 3, 5>::zeros();
    j.fixed_columns_mut::<3>(0).copy_from(&fj.d_position);
    j.set_column(3, &(fj.d_normal * u));
    j.set_column(4, &(fj.d_normal * v));
    j.tr_mul(&j) * (2.0 / (sigma_a_per_m * sigma_a_per_m))
}

/// `tr₃ F⁻¹`, the position part of the bound; infinite where `F` is singular.
fn position_variance(f: &Matrix5<f64>) -> f64 {
    match f.try_inverse() {
        Some(c) => {
            let t = c[(0, 0)] + c[(1, 1)] + c[(2, 2)];
            if t.is_finite() && t > 0.0 {
                t
            } else {
                f64::INFINITY
            }
        }
        None => f64::INFINITY,
    }
}

/// The RMS position bound over `targets` of sensors at `sensors_m`, m
/// (infinite where some pose is not determined).
pub fn rms_position_bound(
    sensors_m: &[Vector3<f64>],
    targets: &[Pose],
    moment_am2: f64,
    sigma_a_per_m: f64,
) -> f64 {
    if targets.is_empty() {
        return 0.0;
    }
    let sum: f64 = targets
        .iter()
        .map(|p| {
            let f = sensors_m
                .iter()
                .map(|s| sensor_information(s, p, moment_am2, sigma_a_per_m))
                .fold(Matrix5::zeros(), |a, b| a + b);
            position_variance(&f)
        })
        .sum();
    (sum / targets.len() as f64).sqrt()
}

/// One cell of a bound map: the RMS position bound at `(x, y)` of a
/// horizontal slice over the TX normals along x, y and z, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapCell {
    pub x_m: f64,
    pub y_m: f64,
    pub position_m: f64,
}

/// The bound over the horizontal slice `z = z_m` of a room of `room_m`, on
/// cells of `step_m` (their centres), row after row of increasing y.
pub fn bound_map(
    sensors_m: &[Vector3<f64>],
    room_m: Vector3<f64>,
    z_m: f64,
    step_m: f64,
    moment_am2: f64,
    sigma_a_per_m: f64,
) -> Vec<MapCell> {
    let nx = (room_m.x / step_m).round().max(1.0) as usize;
    let ny = (room_m.y / step_m).round().max(1.0) as usize;
    let mut out = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let x = room_m.x * (i as f64 + 0.5) / nx as f64;
            let y = room_m.y * (j as f64 + 0.5) / ny as f64;
            let p = Vector3::new(x, y, z_m);
            let poses: Vec<Pose> = [Vector3::x(), Vector3::y(), Vector3::z()]
                .into_iter()
                .map(|n| Pose::new(p, n))
                .collect();
            out.push(MapCell {
                x_m: x,
                y_m: y,
                position_m: rms_position_bound(sensors_m, &poses, moment_am2, sigma_a_per_m),
            });
        }
    }
    out
}

/// What [`place_sensors`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// Indices into the candidates, in the order greedy chose them (swaps
    /// replace in place).
    pub chosen: Vec<usize>,
    /// The RMS position bound of the greedy set, m.
    pub greedy_rms_m: f64,
    /// The RMS position bound after the exchanges, m.
    pub rms_m: f64,
    /// Swaps the exchange accepted.
    pub swaps: usize,
}

/// Why no placement was made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    #[error("{count} sensors asked for but only {candidates} candidate places are allowed")]
    TooFewCandidates { count: usize, candidates: usize },
    #[error("at least 2 sensors are needed to determine a 5-DoF pose, {0} asked for")]
    TooFewSensors(usize),
    #[error("no target poses to plan for")]
    NoTargets,
    #[error("the chosen sensors do not determine every target pose")]
    Undetermined,
    #[error("the candidate calibration points do not determine every sensor's G")]
    GUndetermined,
    #[error("no calibration points asked for")]
    NoPoints,
    #[error("start {start} of the exchange: expected {count} distinct indices below {candidates}")]
    BadStart {
        start: usize,
        count: usize,
        candidates: usize,
    },
}

/// Choose `count` of `candidates` minimising the RMS position bound over
/// `targets`: greedy log-det, then exchange (module doc).
pub fn place_sensors(
    candidates: &[Vector3<f64>],
    targets: &[Pose],
    count: usize,
    moment_am2: f64,
    sigma_a_per_m: f64,
) -> Result<Placement, DesignError> {
    if count < 2 {
        return Err(DesignError::TooFewSensors(count));
    }
    if candidates.len() < count {
        return Err(DesignError::TooFewCandidates {
            count,
            candidates: candidates.len(),
        });
    }
    if targets.is_empty() {
        return Err(DesignError::NoTargets);
    }
    let np = targets.len();
    // info[c * np + p]: candidate c's information at target p.
    let info: Vec<Matrix5<f64>> = candidates
        .iter()
        .flat_map(|c| {
            targets
                .iter()
                .map(move |p| sensor_information(c, p, moment_am2, sigma_a_per_m))
        })
        .collect();
    // ε well below any one sensor's information, so that it regularises
    // only the directions no chosen sensor sees yet.
    let mean_trace = info.iter().map(|m| m.trace()).sum::<f64>() / info.len() as f64;
    let eps = Matrix5::identity() * (mean_trace * 1e-9).max(f64::MIN_POSITIVE);

    let logdet = |f: &Matrix5<f64>| -> f64 { -(eps + f).determinant().max(0.0).ln() };
    let a_crit = |f: &Matrix5<f64>| -> f64 { position_variance(&(eps + f)) };
    let (greedy_chosen, greedy_total) = greedy(&info, np, candidates.len(), count, &logdet);
    let greedy_var = mean_variance(&greedy_total);
    let (mut chosen, mut current, mut swaps) =
        exchange(&info, np, candidates.len(), greedy_chosen, greedy_total);
    // A second start, greedy on the objective itself: the exchange ends at
    // a local optimum, and from two starts the better one is kept.
    let (a_chosen, a_total) = greedy(&info, np, candidates.len(), count, &a_crit);
    let (a_chosen, a_var, a_swaps) = exchange(&info, np, candidates.len(), a_chosen, a_total);
    if a_var < current {
        chosen = a_chosen;
        current = a_var;
        swaps = a_swaps;
    }
    let greedy = greedy_var;
    if !current.is_finite() {
        return Err(DesignError::Undetermined);
    }
    Ok(Placement {
        chosen,
        greedy_rms_m: greedy.sqrt(),
        rms_m: current.sqrt(),
        swaps,
    })
}

fn mean_variance(total: &[Matrix5<f64>]) -> f64 {
    total.iter().map(position_variance).sum::<f64>() / total.len() as f64
}

/// Add, `count` times, the candidate whose information lowers
/// `Σ_p cost(F_p)` most. Returns the set and its `F_p`.
fn greedy(
    info: &[Matrix5<f64>],
    np: usize,
    ncand: usize,
    count: usize,
    cost: &dyn Fn(&Matrix5<f64>) -> f64,
) -> (Vec<usize>, Vec<Matrix5<f64>>) {
    let mut total: Vec<Matrix5<f64>> = vec![Matrix5::zeros(); np];
    let mut chosen: Vec<usize> = Vec::with_capacity(count);
    for _ in 0..count.min(ncand) {
        let mut best: Option<(usize, f64)> = None;
        for c in (0..ncand).filter(|c| !chosen.contains(c)) {
            let v: f64 = (0..np).map(|p| cost(&(total[p] + info[c * np + p]))).sum();
            if best.is_none_or(|(_, b)| v < b) {
                best = Some((c, v));
            }
        }
        if let Some((c, _)) = best {
            for p in 0..np {
                total[p] += info[c * np + p];
            }
            chosen.push(c);
        }
    }
    (chosen, total)
}

/// Fedorov's exchange on the mean position variance: for each chosen
/// sensor in turn, the best swap with an unchosen candidate, while any
/// swap lowers it. Returns the set, its mean variance and the swaps made.
fn exchange(
    info: &[Matrix5<f64>],
    np: usize,
    ncand: usize,
    mut chosen: Vec<usize>,
    mut total: Vec<Matrix5<f64>>,
) -> (Vec<usize>, f64, usize) {
    let mut current = mean_variance(&total);
    let mut swaps = 0;
    // Every accepted swap lowers `current` by a relative margin, so the loop
    // ends; the pass limit only bounds the time of a pathological case.
    for _pass in 0..50 {
        let mut improved = false;
        for slot in 0..chosen.len() {
            let out = chosen[slot];
            let without: Vec<Matrix5<f64>> =
                (0..np).map(|p| total[p] - info[out * np + p]).collect();
            let mut best: Option<(usize, f64)> = None;
            for c in (0..ncand).filter(|c| !chosen.contains(c)) {
                let v = (0..np)
                    .map(|p| position_variance(&(without[p] + info[c * np + p])))
                    .sum::<f64>()
                    / np as f64;
                if v < current * (1.0 - 1e-9) && best.is_none_or(|(_, b)| v < b) {
                    best = Some((c, v));
                }
            }
            if let Some((c, v)) = best {
                for p in 0..np {
                    total[p] = without[p] + info[c * np + p];
                }
                chosen[slot] = c;
                current = v;
                swaps += 1;
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    (chosen, current, swaps)
}

/// A sensor rotation `[yaw, pitch, roll]`, degrees (`R_nb = Rz·Ry·Rx`,
/// [`crate::rotation`]), that points the body x axis from `from_m` to
/// `to_m`. It does not change the bound; it keeps a planned sensor's coils
/// as a mounting person would turn them.
pub fn facing_rotation_deg(from_m: &Vector3<f64>, to_m: &Vector3<f64>) -> [f64; 3] {
    let d = to_m - from_m;
    let yaw = d.y.atan2(d.x);
    let pitch = (-d.z).atan2((d.x * d.x + d.y * d.y).sqrt());
    let round = |x: f64| (x.to_degrees() * 10.0).round() / 10.0;
    [round(yaw), round(pitch), 0.0]
}

/// The factor on the TX moment (current or turns) that moves an RMS bound
/// of `bound_m` to `target_m`: every σ-only bound is `∝ σ/m`.
pub fn moment_scale_for_target(bound_m: f64, target_m: f64) -> f64 {
    bound_m / target_m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testkit::{office_moment_am2, office_sensor_positions, office_sigma};

    fn office_room() -> Vector3<f64> {
        Vector3::new(7.0, 5.0, 3.0)
    }

    fn targets() -> Vec<Pose> {
        volume_targets(Vector3::new(2.0, 1.5, 1.0), Vector3::new(5.0, 3.5, 1.6), 2)
    }

    #[test]
    fn candidates_lie_on_the_asked_surfaces_without_repeats() {
        let c = surface_candidates(office_room(), &[Surface::Ceiling], 0.3, 1.0);
        assert!(c.iter().all(|c| (c.position_m.z - 2.7).abs() < 1e-12));
        // 6.4 m and 4.4 m at about 1 m: 7 × 5 points.
        assert_eq!(c.len(), 35);
        let all = surface_candidates(
            office_room(),
            &[Surface::Floor, Surface::Ceiling, Surface::WallXLow],
            0.3,
            1.0,
        );
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                assert!((a.position_m - b.position_m).norm() > 1e-9);
            }
        }
        // The x = 0.3 wall (5 × 3) shares its floor and ceiling rows with them.
        assert_eq!(all.len(), 35 * 2 + 5);
    }

    #[test]
    fn a_bound_scales_inversely_with_the_moment() {
        let s = office_sensor_positions();
        let t = targets();
        let a = rms_position_bound(&s, &t, office_moment_am2(), office_sigma());
        let b = rms_position_bound(&s, &t, 2.0 * office_moment_am2(), office_sigma());
        assert!((a / b - 2.0).abs() < 1e-9, "{a} {b}");
        let k = moment_scale_for_target(a, a / 3.0);
        let c = rms_position_bound(&s, &t, k * office_moment_am2(), office_sigma());
        assert!((c / (a / 3.0) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn the_objective_is_the_pose_bound_of_the_chosen_sensors() {
        let s = office_sensor_positions();
        let t = targets();
        let rms = rms_position_bound(&s, &t, office_moment_am2(), office_sigma());
        let direct = (t
            .iter()
            .map(|p| {
                crate::bound::pose_bound(&s, p, office_moment_am2(), office_sigma())
                    .unwrap()
                    .position_m
                    .powi(2)
            })
            .sum::<f64>()
            / t.len() as f64)
            .sqrt();
        assert!((rms / direct - 1.0).abs() < 1e-9);
    }

    #[test]
    fn placement_beats_the_edges_and_exchange_never_loses() {
        let cands: Vec<_> = surface_candidates(
            office_room(),
            &[
                Surface::WallXLow,
                Surface::WallXHigh,
                Surface::WallYLow,
                Surface::WallYHigh,
                Surface::Ceiling,
            ],
            0.3,
            1.2,
        )
        .iter()
        .map(|c| c.position_m)
        .collect();
        let t = targets();
        let plan = place_sensors(&cands, &t, 8, office_moment_am2(), office_sigma()).unwrap();
        assert!(plan.rms_m <= plan.greedy_rms_m);
        let chosen: Vec<_> = plan.chosen.iter().map(|&i| cands[i]).collect();
        let recomputed = rms_position_bound(&chosen, &t, office_moment_am2(), office_sigma());
        assert!((recomputed / plan.rms_m - 1.0).abs() < 1e-6);
        let edges = rms_position_bound(
            &office_sensor_positions(),
            &t,
            office_moment_am2(),
            office_sigma(),
        );
        assert!(plan.rms_m < 0.6 * edges, "{} vs {}", plan.rms_m, edges);
        // A 1-swap local optimum: no single swap lowers it.
        for slot in 0..chosen.len() {
            for c in &cands {
                if chosen.contains(c) {
                    continue;
                }
                let mut s = chosen.clone();
                s[slot] = *c;
                let v = rms_position_bound(&s, &t, office_moment_am2(), office_sigma());
                assert!(v >= plan.rms_m * (1.0 - 1e-6));
            }
        }
    }

    #[test]
    fn too_few_sensors_or_places_are_errors() {
        let t = targets();
        let c = office_sensor_positions();
        assert_eq!(
            place_sensors(&c, &t, 1, office_moment_am2(), office_sigma()),
            Err(DesignError::TooFewSensors(1))
        );
        assert_eq!(
            place_sensors(&c[..3], &t, 4, office_moment_am2(), office_sigma()),
            Err(DesignError::TooFewCandidates {
                count: 4,
                candidates: 3
            })
        );
    }

    #[test]
    fn facing_points_the_body_x_axis_at_the_target() {
        let from = Vector3::new(0.3, 0.3, 2.7);
        let to = Vector3::new(3.5, 2.5, 1.2);
        let r = crate::rotation::sensor_rotation_from_deg(facing_rotation_deg(&from, &to));
        let x = r * Vector3::x();
        let d = (to - from).normalize();
        assert!((x - d).norm() < 0.01, "{x} {d}");
    }
}
