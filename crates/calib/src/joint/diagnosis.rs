//! Why a calibration's χ² test fails: where the residual of the fit sits,
//! against what the noise leaves there, and what that pattern points at.
//!
//! The χ² of [`super::residuals::consistency`] is a sum over blocks: per
//! sensor η and point k the whitened field residual of eq. (36)/(38),
//! `2‖f_ηk‖²` (model.md's cost at the fitted pose and G). Its share per
//! sensor and per pose is held against that share's degrees of freedom:
//! each reading has 6 real residuals less its phase (eq. 42), each sensor
//! gives back 17 (its G, less the common phase of eq. 37) and each pose 5,
//! spread evenly over the readings that fix them. A share near 1× is noise;
//! one far above the rest says where the model is wrong.
//!
//! The patterns, in the order they are tested ([`Diagnosis::suspect`]):
//! - a conductor that rig.toml names but the model leaves out (room.md's
//!   complex image): the image's field grows as the TX nears the plane, and
//!   G, constant per sensor, absorbs only its mean, so the poses' shares
//!   fall with their distance from the plane (a rank correlation of −0.5
//!   or below names it; in office-real, −0.69, every sensor alike);
//! - one or two sensors far above the others: their surveyed position,
//!   their coils' centres or their rotation;
//! - every sensor alike at every height: what scales every residual, the
//!   TX moment (with σ right, the moment that fits is found as in the
//!   self-calibration's verdict), or the TX and coil loops' finite size
//!   where rig.toml names them.
//!
//! The self-calibration's verdict (`crate::selfcal`) uses the same shares
//! and moment factor.

use super::problem::{JointProblem, JointState};
use super::residuals::{self, BlockResiduals, ConsistencyTest};
use localize::SensorAddress;
use localize::room::Side;
use nalgebra::Vector3;
use std::fmt::Write as _;

/// The χ² test fails where either tail's p-value is below this (the
/// self-calibration's default significance).
pub const SIGNIFICANCE: f64 = 1e-3;

/// A share is said to stand out above this many times the median share
/// (or 1×, whichever is larger).
pub const STANDOUT: f64 = 3.0;

/// How strongly the poses' shares must fall with their distance from a
/// conductor's plane (rank correlation at or below minus this) for the
/// conductor to be named.
pub const CONDUCTOR_CORRELATION: f64 = 0.5;

/// The two-sided χ² test: neither tail below `significance`.
pub fn passes(test: &ConsistencyTest, significance: f64) -> bool {
    test.p_value >= significance && 1.0 - test.p_value >= significance
}

/// A part of the χ² and what the noise alone would leave there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Share {
    pub chi2: f64,
    pub dof: f64,
}

impl Share {
    /// χ² over its expectation.
    pub fn ratio(&self) -> f64 {
        self.chi2 / self.dof.max(1.0)
    }
}

/// Each sensor's share of the field χ²: `2·Σ_k ‖f_ηk‖²` against its
/// degrees of freedom, the pose's five spread over the readings of its
/// point.
pub fn sensor_shares(problem: &JointProblem, residuals: &BlockResiduals) -> Vec<Share> {
    let mut out = vec![
        Share {
            chi2: 0.0,
            dof: -17.0,
        };
        problem.sensors_m.len()
    ];
    for (point, costs) in problem.points.iter().zip(&residuals.field) {
        let n = point.readings.len() as f64;
        for (r, c) in point.readings.iter().zip(costs) {
            out[r.sensor].chi2 += 2.0 * c;
            out[r.sensor].dof += 5.0 - 5.0 / n;
        }
    }
    out
}

/// Each point's share of the field χ²: `2·Σ_η ‖f_ηk‖²` against its degrees
/// of freedom, each sensor's 17 spread over the points it was read at.
/// Summed over the points it is the sum of [`sensor_shares`].
pub fn pose_shares(problem: &JointProblem, residuals: &BlockResiduals) -> Vec<Share> {
    let mut reads = vec![0usize; problem.sensors_m.len()];
    for point in &problem.points {
        for r in &point.readings {
            reads[r.sensor] += 1;
        }
    }
    problem
        .points
        .iter()
        .zip(&residuals.field)
        .map(|(point, costs)| Share {
            chi2: 2.0 * costs.iter().sum::<f64>(),
            dof: point
                .readings
                .iter()
                .map(|r| 5.0 - 17.0 / reads[r.sensor] as f64)
                .sum::<f64>()
                - 5.0,
        })
        .collect()
}

/// The factor `c` by which the moment is off if σ is right: with the moment
/// divided by `c` (and every G with it, which the field cannot tell apart)
/// every residual shrinks by `c`, and `c` is where the χ² meets its degrees
/// of freedom. Where there are ADC floors, they do not scale, so `c` is
/// found by bisection on the whitened χ² rather than as `√(χ²/dof)`.
pub fn moment_factor(problem: &JointProblem, state: &JointState, dof: f64) -> Option<f64> {
    let (mut scaled, mut scaled_state) = (problem.clone(), state.clone());
    let mut chi2 = |c: f64| {
        scaled.moment_am2 = problem.moment_am2 / c;
        for (g, g0) in scaled_state.g.iter_mut().zip(&state.g) {
            *g = g0.unscale(c);
        }
        residuals::consistency(&scaled, &residuals::block_residuals(&scaled, &scaled_state))
            .statistic
    };
    // χ²(c) falls as c grows.
    let (mut lo, mut hi) = (0.25f64, 4.0f64);
    if !(chi2(lo) >= dof && chi2(hi) <= dof) {
        return None;
    }
    for _ in 0..50 {
        let mid = (lo * hi).sqrt();
        if chi2(mid) > dof {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some((lo * hi).sqrt())
}

/// A conductor's plane as rig.toml names it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConductorPlane {
    pub plane_z_m: f64,
    pub side: Side,
}

impl ConductorPlane {
    fn name(&self) -> String {
        let (what, side) = match self.side {
            Side::Below => ("the floor", "below"),
            Side::Above => ("the ceiling", "above"),
        };
        format!(
            "{what} (the conductor {side} z = {:.2} m that rig.toml names)",
            self.plane_z_m
        )
    }
}

/// What rig.toml says of the room that the calibrated model leaves out:
/// the conductors' planes and the loops' radii (room.md, "What the host
/// may know").
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LeftOut {
    pub conductors: Vec<ConductorPlane>,
    /// The TX loop's radius, m, where rig.toml's TX is a loop.
    pub tx_loop_radius_m: Option<f64>,
    /// The sensor coils' radius, m, where rig.toml's coils are loops.
    pub coil_loop_radius_m: Option<f64>,
}

/// What the pattern of the residual points at.
#[derive(Debug, Clone, PartialEq)]
pub enum Suspect {
    /// The test passes: nothing to explain.
    Nothing,
    /// The excess grows as the poses near a conductor's plane.
    Conductor {
        plane: ConductorPlane,
        /// Rank correlation of each pose's share with its distance from
        /// the plane (negative: the nearer, the worse).
        correlation: f64,
        /// The mean pose share (× its expectation) of the third of the
        /// poses nearest the plane, and of the third farthest from it.
        near_ratio: f64,
        far_ratio: f64,
    },
    /// A few sensors far above the rest.
    Sensors(Vec<SensorAddress>),
    /// Every sensor alike: what scales every residual.
    Everywhere {
        /// With σ right, the moment that fits the noise, A·m².
        fitting_moment_am2: Option<f64>,
    },
}

/// The diagnosis of a fit: its χ² test, each sensor's and each pose's share
/// of it, what stands out and what that suggests.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnosis {
    pub test: ConsistencyTest,
    pub passed: bool,
    /// Per sensor, in the problem's order.
    pub sensors: Vec<(SensorAddress, Share)>,
    /// Per point: its k, its share and its TX position.
    pub poses: Vec<(u32, Share, Vector3<f64>)>,
    /// Sensors whose share is above [`STANDOUT`] times the median's, worst
    /// first.
    pub standout_sensors: Vec<SensorAddress>,
    /// Likewise for the poses, worst first.
    pub standout_poses: Vec<u32>,
    pub suspect: Suspect,
    left_out: LeftOut,
    moment_am2: f64,
}

/// Ranks of `x` (0-based, ties in order of appearance).
fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    for (rank, i) in idx.into_iter().enumerate() {
        r[i] = rank as f64;
    }
    r
}

/// Spearman's rank correlation of `a` and `b`.
fn rank_correlation(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let mean = (n - 1.0) / 2.0;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - mean) * (y - mean);
        saa += (x - mean).powi(2);
        sbb += (y - mean).powi(2);
    }
    if saa == 0.0 || sbb == 0.0 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

fn median(x: &[f64]) -> f64 {
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    s.get(s.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Indices of the entries of `ratios` above [`STANDOUT`] × max(median, 1),
/// worst first.
fn standouts(ratios: &[f64]) -> Vec<usize> {
    let limit = STANDOUT * median(ratios).max(1.0);
    let mut out: Vec<usize> = (0..ratios.len()).filter(|&i| ratios[i] > limit).collect();
    out.sort_by(|&a, &b| ratios[b].total_cmp(&ratios[a]));
    out
}

/// Diagnose the fit `state` of `problem`; `addresses` name its sensors in
/// order, `left_out` what rig.toml names that the model leaves out.
pub fn diagnose(
    problem: &JointProblem,
    state: &JointState,
    addresses: &[SensorAddress],
    left_out: &LeftOut,
) -> Diagnosis {
    let blocks = residuals::block_residuals(problem, state);
    let test = residuals::consistency(problem, &blocks);
    let passed = passes(&test, SIGNIFICANCE);
    let sensor = sensor_shares(problem, &blocks);
    let pose = pose_shares(problem, &blocks);
    let sensor_ratios: Vec<f64> = sensor.iter().map(Share::ratio).collect();
    let pose_ratios: Vec<f64> = pose.iter().map(Share::ratio).collect();
    let standout_sensors: Vec<SensorAddress> = standouts(&sensor_ratios)
        .into_iter()
        .map(|i| addresses[i])
        .collect();
    let standout_poses: Vec<u32> = standouts(&pose_ratios)
        .into_iter()
        .map(|i| problem.points[i].k)
        .collect();
    let suspect = if passed {
        Suspect::Nothing
    } else {
        suspect(
            problem,
            state,
            &test,
            &pose_ratios,
            &standout_sensors,
            left_out,
        )
    };
    Diagnosis {
        test,
        passed,
        sensors: addresses.iter().copied().zip(sensor).collect(),
        poses: problem
            .points
            .iter()
            .zip(pose)
            .zip(&state.poses)
            .map(|((p, s), ps)| (p.k, s, ps.position_m))
            .collect(),
        standout_sensors,
        standout_poses,
        suspect,
        left_out: left_out.clone(),
        moment_am2: problem.moment_am2,
    }
}

fn suspect(
    problem: &JointProblem,
    state: &JointState,
    test: &ConsistencyTest,
    pose_ratios: &[f64],
    standout_sensors: &[SensorAddress],
    left_out: &LeftOut,
) -> Suspect {
    // Each conductor: how each pose's share follows its distance from the
    // plane (the image's field falls off with it).
    let distances = |plane: &ConductorPlane| -> Vec<f64> {
        state
            .poses
            .iter()
            .map(|ps| (ps.position_m.z - plane.plane_z_m).abs())
            .collect()
    };
    let best = left_out
        .conductors
        .iter()
        .map(|plane| (*plane, rank_correlation(pose_ratios, &distances(plane))))
        .min_by(|a, b| a.1.total_cmp(&b.1));
    if let Some((plane, correlation)) = best.filter(|b| b.1 <= -CONDUCTOR_CORRELATION) {
        let mut by_distance: Vec<(f64, f64)> = distances(&plane)
            .into_iter()
            .zip(pose_ratios.iter().copied())
            .collect();
        by_distance.sort_by(|a, b| a.0.total_cmp(&b.0));
        let third = (by_distance.len() / 3).max(1);
        let mean = |x: &[(f64, f64)]| x.iter().map(|p| p.1).sum::<f64>() / x.len().max(1) as f64;
        return Suspect::Conductor {
            plane,
            correlation,
            near_ratio: mean(&by_distance[..third]),
            far_ratio: mean(&by_distance[by_distance.len() - third..]),
        };
    }
    if (1..=2).contains(&standout_sensors.len()) {
        return Suspect::Sensors(standout_sensors.to_vec());
    }
    Suspect::Everywhere {
        fitting_moment_am2: moment_factor(problem, state, test.dof).map(|c| problem.moment_am2 / c),
    }
}

impl Diagnosis {
    /// `None` where the test passes; else the verdict, one finding a line.
    pub fn verdict(&self) -> Option<String> {
        (!self.passed).then(|| self.to_string())
    }

    /// The share of sensor `address`, if it took part.
    pub fn sensor(&self, address: SensorAddress) -> Option<Share> {
        self.sensors
            .iter()
            .find(|(a, _)| *a == address)
            .map(|(_, s)| *s)
    }
}

impl std::fmt::Display for Diagnosis {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = &self.test;
        let overall = t.statistic / t.dof.max(1.0);
        let mut s = String::new();
        let _ = write!(
            s,
            "χ² {:.1} for {:.0} degrees of freedom (p = {:.1e}, the nearer tail): ",
            t.statistic,
            t.dof,
            t.p_value.min(1.0 - t.p_value)
        );
        if self.passed {
            let _ = writeln!(s, "the model explains the data to the noise");
            return f.write_str(&s);
        }
        let _ = writeln!(
            s,
            "the model does not explain the data, the residual is {overall:.1}× what σ allows"
        );
        let _ = writeln!(
            s,
            "  sensors, χ² against its expectation: {}",
            self.sensors
                .iter()
                .map(|(a, sh)| format!("{a} {:.1}×", sh.ratio()))
                .collect::<Vec<_>>()
                .join(", ")
        );
        if self.standout_poses.is_empty() {
            let _ = writeln!(s, "  no pose stands out from the others");
        } else {
            let shown: Vec<String> = self
                .standout_poses
                .iter()
                .take(5)
                .filter_map(|k| self.poses.iter().find(|p| p.0 == *k))
                .map(|(k, sh, r)| format!("k={k} at z = {:.2} m {:.0}×", r.z, sh.ratio()))
                .collect();
            let _ = writeln!(
                s,
                "  {} of {} poses stand out (the worst: {})",
                self.standout_poses.len(),
                self.poses.len(),
                shown.join(", ")
            );
        }
        let _ = write!(s, "  this suggests ");
        match &self.suspect {
            Suspect::Nothing => {
                let _ = writeln!(s, "nothing");
            }
            Suspect::Conductor {
                plane,
                correlation,
                near_ratio,
                far_ratio,
            } => {
                let _ = writeln!(
                    s,
                    "a conductor the model leaves out, {}: the excess grows as the poses near its plane (rank correlation {correlation:.2} of each pose's share with its distance from the plane); the third of the poses nearest it are {near_ratio:.0}× their expectation, the farthest third {far_ratio:.0}×; calibrate with a model of the room that estimates the conductor",
                    plane.name()
                );
            }
            Suspect::Sensors(addresses) => {
                let named: Vec<String> = addresses
                    .iter()
                    .filter_map(|a| {
                        self.sensor(*a)
                            .map(|sh| format!("{a} ({:.1}×)", sh.ratio()))
                    })
                    .collect();
                let median = median(
                    &self
                        .sensors
                        .iter()
                        .map(|(_, sh)| sh.ratio())
                        .collect::<Vec<_>>(),
                );
                let _ = writeln!(
                    s,
                    "sensor{} {} far above the others (median {median:.1}×): check {} position_m and rotation_deg in rig.toml (a survey a few centimetres off, or coils whose centres are off the sensor's position, look like this) and {} node",
                    if named.len() == 1 { "" } else { "s" },
                    named.join(" and "),
                    if named.len() == 1 { "its" } else { "their" },
                    if named.len() == 1 { "its" } else { "their" }
                );
            }
            Suspect::Everywhere { fitting_moment_am2 } => {
                let loops: Vec<String> = [
                    self.left_out
                        .tx_loop_radius_m
                        .map(|a| format!("the TX is a loop of radius {:.0} mm", a * 1e3)),
                    self.left_out
                        .coil_loop_radius_m
                        .map(|a| format!("the sensor coils are loops of radius {:.0} mm", a * 1e3)),
                ]
                .into_iter()
                .flatten()
                .collect();
                let _ = write!(
                    s,
                    "what every sensor sees alike at every height: the TX moment (a wrong moment scales every residual while σ stays)"
                );
                if let Some(m) = fitting_moment_am2 {
                    let _ = write!(
                        s,
                        "; with σ right, the moment that fits is {m:.4} A·m² ({:.3}× the configured one)",
                        m / self.moment_am2
                    );
                }
                if loops.is_empty() {
                    let _ = writeln!(s, "; or the TX and coil size (finite loops)");
                } else {
                    let _ = writeln!(
                        s,
                        "; or the loops' finite size, which the point dipole leaves out (rig.toml: {})",
                        loops.join(", ")
                    );
                }
            }
        }
        f.write_str(&s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_correlation_of_monotone_and_reversed() {
        let a = [1.0, 2.0, 5.0, 9.0];
        assert!((rank_correlation(&a, &[0.1, 0.3, 0.4, 7.0]) - 1.0).abs() < 1e-12);
        assert!((rank_correlation(&a, &[7.0, 0.4, 0.3, 0.1]) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn standouts_are_far_above_the_median_worst_first() {
        assert_eq!(standouts(&[1.1, 0.9, 40.0, 1.0, 5.0, 1.2]), vec![2, 4]);
        assert!(standouts(&[30.0, 31.0, 29.0, 33.0]).is_empty());
    }
}
