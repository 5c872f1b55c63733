//! The Cramér-Rao bound of a trajectory pose that includes the
//! calibration's own uncertainty.
//!
//! The pose fit of eq. (38) uses an estimated Ĝ. To first order an error
//! `ΔG` moves the fitted pose by `Δx = −(J_pᵀJ_p)⁻¹ J_pᵀ J_G ΔG =: −A·ΔG`,
//! with `J_p`, `J_G` the Jacobians of the projected localization residuals
//! with respect to the pose `(x, y, z, a, b)` (the tangent coordinates of
//! `localize::bound`) and to every G, at the true pose. The calibration's
//! error is independent of the trajectory's noise, so
//! `Cov(x̂) ≥ CRB(x | G known) + A·Cov_G·Aᵀ`. `Cov_G` is the full covariance
//! over all sensors: the joint fit correlates the sensors through the
//! shared calibration poses.

use super::problem::{G_PARAMS, Mat18};
use super::residuals::field_block;
use crate::file::{CalibrationFile, CovarianceRecord};
use localize::bound::PoseBound;
use localize::dipole::field_with_jacobian;
use localize::{CMatrix3, Complex64, Pose, Sensor, SensorAddress};
use nalgebra::{DMatrix, Matrix5, SMatrix, Vector3};

/// What the bound needs of a sensor: where it is, its calibrated G, and
/// the whitening of its field estimate at the pose in question.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundSensor {
    pub address: SensorAddress,
    pub position_m: Vector3<f64>,
    pub g: CMatrix3,
    /// `W` with `W·C·Wᴴ = I`, `C` the covariance of `G·V` (with the ADC
    /// floors of the paths the coils would be read through,
    /// [`super::residuals::whitening`]); `None` is `I/σ`, model.md's bound.
    pub whitening: Option<CMatrix3>,
}

impl From<&Sensor> for BoundSensor {
    fn from(s: &Sensor) -> Self {
        Self {
            address: s.address,
            position_m: s.position_m,
            g: s.g,
            whitening: None,
        }
    }
}

/// The covariance of every sensor's G: 18 real parameters per sensor
/// (`Re, Im` of `G[r][c]`, row-major), sensor after sensor in the order of
/// `addresses`, in the gauge `Im tr(G_startᴴ G) = 0`.
#[derive(Debug, Clone, PartialEq)]
pub struct GCovariance {
    pub addresses: Vec<SensorAddress>,
    pub matrix: DMatrix<f64>,
}

impl GCovariance {
    /// As the file keeps it (`[g_covariance]`).
    pub fn record(&self) -> CovarianceRecord {
        CovarianceRecord::new(self.addresses.clone(), &self.matrix)
    }

    /// The position of a sensor's block.
    pub fn index_of(&self, address: SensorAddress) -> Option<usize> {
        self.addresses.iter().position(|a| *a == address)
    }

    /// The 18×18 block of sensors `i` and `j` (by index).
    pub fn block(&self, i: usize, j: usize) -> Mat18 {
        self.matrix
            .fixed_view::<18, 18>(G_PARAMS * i, G_PARAMS * j)
            .into_owned()
    }
}

impl CalibrationFile {
    /// The G covariance, when the file has one (a joint calibration).
    pub fn covariance(&self) -> Option<GCovariance> {
        let record = self.g_covariance.as_ref()?;
        // `parse` has checked it.
        Some(GCovariance {
            addresses: record.sensors.clone(),
            matrix: record.matrix().ok()?,
        })
    }
}

/// A bound with and without the calibration's uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibratedBound {
    /// `CRB(x | G known)`, as `localize::bound::pose_bound`.
    pub known_g: PoseBound,
    /// `A·Cov_G·Aᵀ`, the calibration's share.
    pub calibration: Matrix5<f64>,
    /// Their sum.
    pub total: PoseBound,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoundError {
    #[error("sensor {0} has no block in the calibration's G covariance")]
    NotInCovariance(SensorAddress),
    #[error("the pose is not determined by the sensors (singular Fisher information)")]
    Singular,
    #[error("sensor {0}: G is singular")]
    SingularG(SensorAddress),
}

fn pose_bound(covariance: Matrix5<f64>) -> PoseBound {
    let position = covariance[(0, 0)] + covariance[(1, 1)] + covariance[(2, 2)];
    let angle = covariance[(3, 3)] + covariance[(4, 4)];
    PoseBound {
        covariance,
        position_m: position.max(0.0).sqrt(),
        angle_rad: angle.max(0.0).sqrt(),
    }
}

/// The bound at `pose` for the localization with `sensors` (their G the
/// calibrated ones), including the uncertainty `covariance` of those G.
pub fn bound_with_calibration(
    sensors: &[BoundSensor],
    covariance: &GCovariance,
    pose: &Pose,
    moment_am2: f64,
    sigma_a_per_m: f64,
) -> Result<CalibratedBound, BoundError> {
    let (u, v) = pose.tangent_basis();
    let inv_sigma = sigma_a_per_m.recip();
    let mut jtj = Matrix5::<f64>::zeros();
    // J_pᵀ J_G, 5 × 18 per sensor, placed at the sensor's covariance block.
    let n = covariance.matrix.nrows();
    let mut jpg = DMatrix::<f64>::zeros(5, n);
    for s in sensors {
        let idx = covariance
            .index_of(s.address)
            .ok_or(BoundError::NotInCovariance(s.address))?;
        let fj = field_with_jacobian(&s.position_m, pose, moment_am2);
        let mut dh = SMatrix::<f64, 3, 5>::zeros();
        dh.fixed_columns_mut::<3>(0).copy_from(&fj.d_position);
        dh.set_column(3, &(fj.d_normal * u));
        dh.set_column(4, &(fj.d_normal * v));
        // The noise-free voltages at the true pose; the phase is immaterial.
        let v_rx = s.g.try_inverse().ok_or(BoundError::SingularG(s.address))?
            * fj.h.map(|x| Complex64::new(x, 0.0));
        let w = s
            .whitening
            .unwrap_or_else(|| CMatrix3::identity() * Complex64::new(inv_sigma, 0.0));
        let (_, jg, jp) = field_block(&s.g, &v_rx, &fj.h, &dh, &w);
        jtj += jp.tr_mul(&jp);
        let block = jp.tr_mul(&jg);
        jpg.fixed_view_mut::<5, 18>(0, G_PARAMS * idx)
            .copy_from(&block);
    }
    // Residuals are whitened (E|w|² = 1 per complex component): the Fisher
    // information is 2·J_pᵀJ_p.
    let jtj_inv = jtj.try_inverse().ok_or(BoundError::Singular)?;
    let known = jtj_inv * 0.5;
    let a = DMatrix::from_fn(5, 5, |i, j| jtj_inv[(i, j)]) * &jpg;
    let cal = &a * &covariance.matrix * a.transpose();
    let calibration = Matrix5::from_fn(|i, j| 0.5 * (cal[(i, j)] + cal[(j, i)]));
    Ok(CalibratedBound {
        known_g: pose_bound(known),
        calibration,
        total: pose_bound(known + calibration),
    })
}
