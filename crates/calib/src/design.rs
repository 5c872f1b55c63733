//! The calibration planner's information model: what a calibration pose
//! would tell the joint calibration ([`crate::joint`]) about every G, and
//! what the calibration's uncertainty adds to the bound over target poses.
//!
//! Per calibration point the field residuals of eq. (36) with the phase of
//! eq. (42) removed, whitened by σ and the ADC floors of the paths the node
//! would pick, and the prisms; the point's 6-DoF pose is a nuisance,
//! eliminated by the Schur complement (the same elimination the joint
//! solver makes). What is left is the point's information about every G.
//! At a target pose, the pose fit of eq. (38) with the calibrated G moves by
//! `A·ΔG` ([`crate::joint::bound`]), so the calibration adds `A·Cov_G·Aᵀ`
//! to the bound. `localize::design::calibration` chooses the points.

use crate::joint::problem::{G_PARAMS, g_to_params};
use crate::joint::residuals::{field_block, whitening};
use localize::capture::SignalPath;
use localize::design::calibration::criterion;
use localize::dipole::field_with_jacobian;
use localize::host::Host;
use localize::{CMatrix3, CVector3, Complex64, Pose};
use nalgebra::{DMatrix, Matrix3, Matrix5, SMatrix, Vector3};
use std::f64::consts::PI;

/// Why a plan's model cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    #[error("planning calibration poses needs the [tachymeter] table (the prisms and their σ)")]
    NoTachymeter,
    #[error("target pose {k} is not determined by the sensors")]
    TargetUndetermined { k: usize },
}

/// A sensor's reading at a pose as the plan predicts it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictedReading {
    /// The noise-free field, A/m.
    pub h: Vector3<f64>,
    /// The coil voltages `G⁻¹·H`.
    pub v_rx: CVector3,
    /// The path each coil would be read through.
    pub paths: [SignalPath; 3],
    /// Those paths' ADC floors, volts of `V_RX` (zero without the floor).
    pub floor_v: Vector3<f64>,
}

/// What the plan knows of the lab: each sensor's position, G and path
/// gains, the node's ADC, the prisms.
#[derive(Debug, Clone)]
pub struct CalibrationModel {
    pub sensors_m: Vec<Vector3<f64>>,
    pub g: Vec<CMatrix3>,
    /// `|a|` of the amplifier and the divider path of each coil, per sensor.
    pub amp_gain_abs: Vec<[f64; 3]>,
    pub at_gain_abs: Vec<[f64; 3]>,
    /// κ·LSB, V; `None` without the ADC floor (model.md's σ alone).
    pub dft_error_v: Option<f64>,
    pub full_scale_v: f64,
    pub mux_threshold: f64,
    pub moment_am2: f64,
    pub sigma_a_per_m: f64,
    pub prisms_m: [Vector3<f64>; 3],
    pub prism_sigma_m: f64,
}

impl CalibrationModel {
    /// From the host with the G to plan with (one per sensor of the host).
    pub fn new(host: &Host, g: Vec<CMatrix3>) -> Result<Self, DesignError> {
        let t = host.tachymeter.as_ref().ok_or(DesignError::NoTachymeter)?;
        Ok(Self {
            sensors_m: host.sensors.iter().map(|s| s.position_m).collect(),
            g,
            amp_gain_abs: host.sensors.iter().map(|s| s.floors.amp_gain_abs).collect(),
            at_gain_abs: host.sensors.iter().map(|s| s.floors.at_gain_abs).collect(),
            dft_error_v: host.dft_error_v(),
            full_scale_v: host.adc_full_scale_v,
            mux_threshold: host.mux_threshold,
            moment_am2: host.moment_am2,
            sigma_a_per_m: host.sigma_a_per_m,
            prisms_m: t.prisms_m.map(Vector3::from),
            prism_sigma_m: t.sigma_m,
        })
    }

    fn parameters(&self) -> usize {
        G_PARAMS * self.g.len()
    }

    /// Sensor `i`'s noise-free coil voltages at `pose`, the paths the node
    /// would read them through (model.md: the divider where the amplified
    /// peak exceeds `mux_threshold` × full scale) and the floors of those
    /// paths; `None` where a coil would clip, since the calibration then
    /// leaves the sensor out.
    pub fn reading(&self, i: usize, pose: &Pose) -> Option<PredictedReading> {
        let h = localize::dipole::field(&self.sensors_m[i], pose, self.moment_am2);
        let v = self.g[i].try_inverse()? * h.map(|x| Complex64::new(x, 0.0));
        let mut paths = [SignalPath::Amp; 3];
        for c in 0..3 {
            let a = v[c].norm();
            if a * self.amp_gain_abs[i][c] > self.mux_threshold * self.full_scale_v {
                paths[c] = SignalPath::At;
                if a * self.at_gain_abs[i][c] > self.full_scale_v {
                    return None;
                }
            }
        }
        let floor = self.dft_error_v.map_or_else(Vector3::zeros, |e| {
            Vector3::from_fn(|c, _| {
                let gain = match paths[c] {
                    SignalPath::Amp => self.amp_gain_abs[i][c],
                    SignalPath::At => self.at_gain_abs[i][c],
                };
                e / gain
            })
        });
        Some(PredictedReading {
            h,
            v_rx: v,
            paths,
            floor_v: floor,
        })
    }

    /// A calibration point's information about all G, as a factor `L`
    /// (`LᵀL`, in the joint solver's Gauss-Newton scale): its field and
    /// prism rows with the pose's six columns projected out. `roll_rad`
    /// turns the TX body, and with it the prisms, about its axis.
    pub fn point_factor(&self, pose: &Pose, roll_rad: f64) -> DMatrix<f64> {
        let n = self.parameters();
        let r = localize::rotation::tx_body_rotation(
            pose.elevation_rad(),
            pose.azimuth_rad(),
            roll_rad,
        )
        .into_inner();
        let p = *pose;
        let mut rows: Vec<(SMatrix<f64, 6, 6>, usize, SMatrix<f64, 6, 18>)> = Vec::new();
        for i in 0..self.g.len() {
            let Some(PredictedReading {
                h,
                v_rx: v,
                floor_v: floor,
                ..
            }) = self.reading(i, &p)
            else {
                continue;
            };
            let fj = field_with_jacobian(&self.sensors_m[i], &p, self.moment_am2);
            // The joint solver's pose chart: δ turns the body frame, so the
            // normal R·e_z moves by R·(δ × e_z).
            let mut dh = SMatrix::<f64, 3, 6>::zeros();
            dh.fixed_columns_mut::<3>(0).copy_from(&fj.d_position);
            dh.set_column(3, &(-(fj.d_normal * (r * Vector3::y()))));
            dh.set_column(4, &(fj.d_normal * (r * Vector3::x())));
            let w = whitening(&self.g[i], self.sigma_a_per_m, &floor);
            let (_, jg, jp) = field_block(&self.g[i], &v, &h, &dh, &w);
            rows.push((jp, i, jg));
        }
        let m = 6 * rows.len() + 9;
        let mut jpose = DMatrix::<f64>::zeros(m, 6);
        let mut jg = DMatrix::<f64>::zeros(m, n);
        for (k, (jp, i, g)) in rows.iter().enumerate() {
            jpose.view_mut((6 * k, 0), (6, 6)).copy_from(jp);
            jg.view_mut((6 * k, G_PARAMS * i), (6, G_PARAMS))
                .copy_from(g);
        }
        // The prisms' rows, weighted ½ as the joint solver weighs them (each
        // coordinate is real with variance σ_p²).
        let wp = (0.5f64).sqrt() / self.prism_sigma_m;
        let base = 6 * rows.len();
        for (j, b) in self.prisms_m.iter().enumerate() {
            jpose
                .view_mut((base + 3 * j, 0), (3, 3))
                .copy_from(&(Matrix3::identity() * wp));
            jpose
                .view_mut((base + 3 * j, 3), (3, 3))
                .copy_from(&(-(r * b.cross_matrix()) * wp));
        }
        // S_k = J_Gᵀ (I − Q Qᵀ) J_G with Q spanning the pose columns.
        let q = jpose.qr().q();
        &jg - &q * (q.transpose() * &jg)
    }

    /// The phase gauge of every G, weighed as the joint solver weighs it.
    /// The bound does not depend on it (a phase of G moves no pose), it
    /// only makes `S` invertible.
    pub fn gauge_base(&self) -> DMatrix<f64> {
        let n = self.parameters();
        let mut base = DMatrix::<f64>::zeros(n, n);
        let h_scale = self.moment_am2 / (4.0 * PI);
        for (i, g) in self.g.iter().enumerate() {
            let d = g_to_params(&(g * Complex64::new(0.0, 1.0)));
            // Any row not orthogonal to the phase direction pins it; this
            // one is the phase direction itself.
            let row = d.normalize() * (h_scale / self.sigma_a_per_m);
            base.view_mut((G_PARAMS * i, G_PARAMS * i), (G_PARAMS, G_PARAMS))
                .copy_from(&(row * row.transpose()));
        }
        base
    }

    /// Over `targets`: the weight `M = mean_p ½ A_pᵀ E A_p` of the
    /// calibration's share and the mean known-G position variance
    /// `mean_p tr₃ CRB`, m² (the bound of `calib::joint::bound`).
    pub fn target_terms(&self, targets: &[Pose]) -> Result<(DMatrix<f64>, f64), DesignError> {
        let n = self.parameters();
        let mut weight = DMatrix::<f64>::zeros(n, n);
        let mut known = 0.0;
        for (k, pose) in targets.iter().enumerate() {
            let (u, v) = pose.tangent_basis();
            let mut jtj = Matrix5::<f64>::zeros();
            let mut jpg = DMatrix::<f64>::zeros(5, n);
            for i in 0..self.g.len() {
                let Some(PredictedReading {
                    h,
                    v_rx: vr,
                    floor_v: floor,
                    ..
                }) = self.reading(i, pose)
                else {
                    continue;
                };
                let fj = field_with_jacobian(&self.sensors_m[i], pose, self.moment_am2);
                let mut dh = SMatrix::<f64, 3, 5>::zeros();
                dh.fixed_columns_mut::<3>(0).copy_from(&fj.d_position);
                dh.set_column(3, &(fj.d_normal * u));
                dh.set_column(4, &(fj.d_normal * v));
                let w = whitening(&self.g[i], self.sigma_a_per_m, &floor);
                let (_, jg, jp) = field_block(&self.g[i], &vr, &h, &dh, &w);
                jtj += jp.tr_mul(&jp);
                jpg.view_mut((0, G_PARAMS * i), (5, G_PARAMS))
                    .copy_from(&jp.tr_mul(&jg));
            }
            let inv = jtj
                .try_inverse()
                .ok_or(DesignError::TargetUndetermined { k })?;
            known += 0.5 * (inv[(0, 0)] + inv[(1, 1)] + inv[(2, 2)]);
            let a = DMatrix::from_fn(5, 5, |i, j| inv[(i, j)]) * jpg;
            let ap = a.rows(0, 3);
            weight += ap.transpose() * ap * 0.5;
        }
        let np = targets.len().max(1) as f64;
        Ok((weight / np, known / np))
    }
}

/// The terms of the predicted bound for one set of targets.
#[derive(Debug, Clone)]
pub struct Prediction {
    pub factors: Vec<DMatrix<f64>>,
    pub base: DMatrix<f64>,
    pub weight: DMatrix<f64>,
    pub known: f64,
}

impl Prediction {
    /// Of calibrating at `poses` (each with its roll) for `targets`.
    pub fn new(
        model: &CalibrationModel,
        poses: &[(Pose, f64)],
        targets: &[Pose],
    ) -> Result<Self, DesignError> {
        let (weight, known) = model.target_terms(targets)?;
        Ok(Self {
            factors: poses
                .iter()
                .map(|(p, roll)| model.point_factor(p, *roll))
                .collect(),
            base: model.gauge_base(),
            weight,
            known,
        })
    }

    /// The RMS position bound including the calibration's uncertainty, m,
    /// of calibrating with the poses `set` (indices).
    pub fn bound(&self, set: &[usize]) -> f64 {
        (self.known + criterion(&self.factors, &self.base, &self.weight, set)).sqrt()
    }
}

#[cfg(test)]
mod tests;
