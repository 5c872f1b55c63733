//! The joint problem of the joint and the self-calibration: what is
//! observed, what is unknown, and how a solve is steered.
//!
//! Observations, per point k:
//! - per sensor η, the coil voltages `V_ηk` (with their ADC floors), whose
//!   projected field residual of eq. (36)/(38) is in [`super::residuals`];
//! - optionally the prisms `p_ik` the tachymeter measured.
//!
//! Unknowns ([`JointState`]): 18 real parameters per sensor (`Re, Im` of
//! `G[r][c]`, row-major; [`g_to_params`]) and 6 per pose (position, and a
//! local rotation vector δ, `R ← R·exp([δ]×)`; δ_z is the roll about the TX
//! axis, which only the prisms see; a point without prisms keeps its roll).
//! The common phase of each G is free (eq. 37) and fixed by the gauge of
//! `paper.rs`, `Im tr(G_refᴴ·G) = 0`.
//!
//! Robust losses ([`Loss`]) act on whole blocks of residuals, one per
//! (sensor, point) and one per point's prisms.

use localize::{CMatrix3, CVector3, Complex64, Pose};
use nalgebra::{Rotation3, SMatrix, SVector, Unit, UnitQuaternion, Vector3, Vector6};

/// Real parameters of one G.
pub const G_PARAMS: usize = 18;
/// Parameters of one pose: position, then the local rotation vector.
pub const POSE_PARAMS: usize = 6;

pub type Mat18 = SMatrix<f64, 18, 18>;
pub type Vec18 = SVector<f64, 18>;

/// `[Re G00, Im G00, Re G01, …, Im G22]`.
pub fn g_to_params(g: &CMatrix3) -> Vec18 {
    Vec18::from_fn(|i, _| {
        let z = g[(i / 6, (i / 2) % 3)];
        if i % 2 == 0 { z.re } else { z.im }
    })
}

/// Inverse of [`g_to_params`].
pub fn params_to_g(p: &Vec18) -> CMatrix3 {
    CMatrix3::from_fn(|r, c| Complex64::new(p[2 * (3 * r + c)], p[2 * (3 * r + c) + 1]))
}

/// A loss on the squared whitened norm `s` of one block of residuals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Loss {
    /// `ρ(s) = s`: plain least squares, the maximum-likelihood case.
    Squared,
    /// `ρ(s) = c²·ln(1 + s/c²)` (`scale` is c²): heavy-tailed, so a block far
    /// off the rest hardly pulls at all.
    Cauchy { scale: f64 },
}

impl Loss {
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            Self::Squared => s,
            Self::Cauchy { scale } => scale * (s / scale).ln_1p(),
        }
    }

    /// `ρ'(s)`, the weight of the block in the reweighted normal equations.
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            Self::Squared => 1.0,
            Self::Cauchy { scale } => 1.0 / (1.0 + s / scale),
        }
    }
}

/// One sensor's coil voltages at one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldReading {
    /// Index into [`JointProblem::sensors_m`].
    pub sensor: usize,
    pub v_rx: CVector3,
    /// The ADC floor of each coil in volts of `V_RX` for the paths it was
    /// read through (`localize::noise`); zeros weigh by σ alone.
    pub floor_v: Vector3<f64>,
}

/// One calibration point.
#[derive(Debug, Clone, PartialEq)]
pub struct PointData {
    pub k: u32,
    pub readings: Vec<FieldReading>,
    /// The measured prism coordinates, navigation frame; `None` when they are
    /// not used (no tachymeter, or dropped as inconsistent).
    pub prisms_m: Option<[Vector3<f64>; 3]>,
}

/// Everything the joint estimate needs besides its start.
#[derive(Debug, Clone, PartialEq)]
pub struct JointProblem {
    pub sensors_m: Vec<Vector3<f64>>,
    /// Per sensor, the `G_ref` of the phase gauge `Im tr(G_refᴴ G) = 0`.
    pub gauge: Vec<CMatrix3>,
    pub points: Vec<PointData>,
    pub moment_am2: f64,
    /// σ of each complex field component, A/m.
    pub sigma_a_per_m: f64,
    /// The prisms in the TX body frame, `b_i`.
    pub prism_offsets_m: [Vector3<f64>; 3],
    /// σ of each measured prism coordinate, m.
    pub prism_sigma_m: f64,
    /// Loss on each `‖f_ηk‖²`.
    pub field_loss: Loss,
    /// Loss on each `‖q_k‖²` (the nine coordinates of a point together).
    pub prism_loss: Loss,
    /// Hold the common scale of every G where it is (see [`ScalePin`]);
    /// `None` leaves it to the data.
    pub scale_pin: Option<ScalePin>,
    /// The room's field model and the priors of its unknowns
    /// ([`super::room`]); `None` is model.md's point dipole at
    /// `sensors_m`, with G and the poses the only unknowns.
    pub room: Option<super::room::RoomTerms>,
}

/// A penalty `w·(aᵀg − c)²` on the common scale of all G: `a` is the unit
/// direction of every G's parameters together at the pin, `c = aᵀg` there.
///
/// Without prisms the field-only problem has a way out that is no solution:
/// every G shrinking together while the poses move off to where the field
/// vanishes. In a room several metres across it lowers the cost from any
/// start some tens of per cent off, and a solve ends against the walls,
/// every G nearly zero. A robust solve with the common scale held must fit
/// the shape of the field instead; the plain polish then frees it (the
/// moment fixes it, see the self-calibration's module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct ScalePin {
    /// Per sensor, its part of the unit direction `a`.
    pub direction: Vec<Vec18>,
    pub at: f64,
    pub weight: f64,
}

impl ScalePin {
    /// The pin at `g`, weighted like `readings` field residuals at 1 m from
    /// the TX per unit of relative scale: a hard hold that leaves the rest
    /// of the normal matrix well conditioned.
    pub fn at(g: &[CMatrix3], moment_am2: f64, sigma_a_per_m: f64, readings: usize) -> Self {
        let params: Vec<Vec18> = g.iter().map(g_to_params).collect();
        let norm = params
            .iter()
            .map(|p| p.norm_squared())
            .sum::<f64>()
            .sqrt()
            .max(f64::MIN_POSITIVE);
        let h_scale = moment_am2 / (4.0 * std::f64::consts::PI);
        Self {
            direction: params.iter().map(|p| p / norm).collect(),
            at: norm,
            weight: (h_scale / sigma_a_per_m).powi(2) * readings.max(1) as f64 / (norm * norm),
        }
    }

    /// `aᵀg − c`.
    pub fn residual(&self, g: &[CMatrix3]) -> f64 {
        self.direction
            .iter()
            .zip(g)
            .map(|(a, g)| a.dot(&g_to_params(g)))
            .sum::<f64>()
            - self.at
    }
}

/// A TX pose with its full rotation `R_TX` (the normal is `R_TX·e_z`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseState {
    pub position_m: Vector3<f64>,
    pub rotation: UnitQuaternion<f64>,
}

impl PoseState {
    /// At `position_m`, turned by `rotation`.
    pub fn at(position_m: Vector3<f64>, rotation: &Rotation3<f64>) -> Self {
        Self {
            position_m,
            rotation: UnitQuaternion::from_rotation_matrix(rotation),
        }
    }

    /// `pose` with the roll `roll_rad` about the TX axis.
    pub fn from_pose(pose: &Pose, roll_rad: f64) -> Self {
        let rotation = localize::rotation::tx_body_rotation(
            pose.elevation_rad(),
            pose.azimuth_rad(),
            roll_rad,
        );
        Self::at(pose.position_m, &rotation)
    }

    /// The 5-DoF pose the field sees.
    pub fn pose(&self) -> Pose {
        Pose {
            position_m: self.position_m,
            normal: Unit::new_normalize(self.rotation * Vector3::z()),
        }
    }

    /// `(θ, φ, ρ)` of `R_TX = Rz(φ)·Ry(θ)·Rz(ρ)`.
    pub fn angles(&self) -> (f64, f64, f64) {
        localize::rotation::tx_body_angles(&self.rotation.to_rotation_matrix())
    }

    /// The pose moved by the local step `(δr, δ)`.
    pub fn retract(&self, step: &Vector6<f64>) -> Self {
        let mut rotation = self.rotation
            * UnitQuaternion::from_scaled_axis(Vector3::new(step[3], step[4], step[5]));
        rotation.renormalize();
        Self {
            position_m: self.position_m + Vector3::new(step[0], step[1], step[2]),
            rotation,
        }
    }
}

/// The angle of the rotation `aᵀ·b`, accurate also when it is tiny (an
/// `acos` of the trace loses half the digits there).
pub fn rotation_angle(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let d = a.inverse() * b;
    2.0 * d.imag().norm().atan2(d.scalar().abs())
}

/// The unknowns.
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    pub g: Vec<CMatrix3>,
    pub poses: Vec<PoseState>,
    /// The room's unknowns, where the problem has [`JointProblem::room`].
    pub room: Option<super::room::RoomState>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOptions {
    pub max_iterations: u32,
    /// Stop when an accepted step lowers the objective by less than this
    /// fraction.
    pub cost_tolerance: f64,
    /// Stop when a step changes every G by less than this fraction of its
    /// norm and every pose by less than this (m, rad).
    pub step_tolerance: f64,
    pub initial_lambda: f64,
    /// Searches at most, each with the whitening of the ADC floors
    /// recomputed from the G the last one found (one without floors).
    pub reweighting_rounds: u32,
    /// Where the poses may go, m (`(min, max)` corners): every step's
    /// positions are clamped into it. Without prisms the field-only problem
    /// has a degenerate way out, every G shrinking while the poses move off
    /// to where the field vanishes, which a far start can take; the room
    /// bars it. `None` leaves the poses free (the prisms pin them).
    pub position_bounds_m: Option<(Vector3<f64>, Vector3<f64>)>,
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            cost_tolerance: 1e-10,
            step_tolerance: 1e-11,
            initial_lambda: 1e-5,
            reweighting_rounds: 3,
            position_bounds_m: None,
        }
    }
}

/// How a solve went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    /// The (robust) objective `Σ ρ(‖f‖²) + ½ Σ ρ(‖q‖²)` at the end.
    pub objective: f64,
    pub iterations: u32,
    pub converged: bool,
}

/// Why a solve or a covariance failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    #[error(
        "the problem's sizes disagree: {sensors} sensor positions, {gauges} gauge matrices, {g} G and {poses} poses for {points} points"
    )]
    Shape {
        sensors: usize,
        gauges: usize,
        g: usize,
        poses: usize,
        points: usize,
    },
    #[error("point k={k}: sensor index {sensor} is out of range")]
    SensorIndex { k: u32, sensor: usize },
    #[error(
        "point k={k}: the pose is not determined (its 6×6 normal block is singular; fewer than two sensors and no prisms?)"
    )]
    SingularPose { k: u32 },
    #[error(
        "the reduced normal matrix in G is singular: some sensor has too few points to determine its G"
    )]
    SingularReduced,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_round_trip() {
        let g = CMatrix3::from_fn(|r, c| Complex64::new(r as f64 + 0.5, c as f64 - 2.0));
        assert_eq!(params_to_g(&g_to_params(&g)), g);
        assert_eq!(g_to_params(&g)[2 * (3 + 2) + 1], 0.0);
        assert_eq!(g_to_params(&g)[2 * (3 * 2 + 1)], 2.5);
    }

    #[test]
    fn losses_are_consistent() {
        for loss in [Loss::Squared, Loss::Cauchy { scale: 9.0 }] {
            for s in [0.5, 3.9, 4.1, 30.0, 800.0] {
                let eps = 1e-6 * s;
                let fd = (loss.rho(s + eps) - loss.rho(s - eps)) / (2.0 * eps);
                assert!((fd - loss.weight(s)).abs() < 1e-6, "{loss:?} at {s}");
            }
        }
    }
}
