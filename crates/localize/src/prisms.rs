//! The TX reference pose from the tachymeter's three prisms: a least-squares
//! rigid fit (Kabsch) of the prisms' offsets in the TX body frame to their
//! measured coordinates, `p_i ≈ r_D + R_TX·b_i` (model.md, "Scenario file").

use crate::Pose;
use crate::rotation::tx_body_angles;
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// `[tachymeter]` of a scenario and of rig.toml: where the instrument stands,
/// its noise per coordinate, and the three prisms' offsets on the TX. The lab
/// and the host read the same table, so it is one type.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TachymeterConfig {
    /// Where the instrument stands, navigation frame, m.
    pub station_m: [f64; 3],
    /// Standard deviation of each measured prism coordinate, m.
    pub sigma_m: f64,
    /// The prisms' offsets in the TX body frame, m.
    pub prisms_m: [[f64; 3]; 3],
}

/// A reference pose with the roll the prisms see and the field does not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrismFit {
    pub pose: Pose,
    pub roll_rad: f64,
    pub rotation: Rotation3<f64>,
    /// RMS distance between the measured prisms and the fitted ones, m.
    pub rms_residual_m: f64,
}

/// Fit `R_TX` and `r_D` to measured prism coordinates; `None` when the
/// prisms are collinear (the fit has no unique rotation).
pub fn fit_reference(
    body_offsets_m: &[Vector3<f64>],
    measured_m: &[Vector3<f64>],
) -> Option<PrismFit> {
    if body_offsets_m.len() != measured_m.len() || body_offsets_m.len() < 3 {
        return None;
    }
    let n = body_offsets_m.len() as f64;
    let b_mean = body_offsets_m.iter().sum::<Vector3<f64>>() / n;
    let p_mean = measured_m.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (b, p) in body_offsets_m.iter().zip(measured_m) {
        h += (b - b_mean) * (p - p_mean).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // Two prisms or a line of them leave a rotation about that line free.
    let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    sv.sort_by(f64::total_cmp);
    if sv[1] <= 1e-12 * sv[2].max(1e-300) {
        return None;
    }
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rotation = Rotation3::from_matrix_unchecked(r);
    let t = p_mean - r * b_mean;
    let rms = (body_offsets_m
        .iter()
        .zip(measured_m)
        .map(|(b, p)| (r * b + t - p).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();
    let (_, _, roll) = tx_body_angles(&rotation);
    Some(PrismFit {
        pose: Pose::new(t, r * Vector3::z()),
        roll_rad: roll,
        rotation,
        rms_residual_m: rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::tx_body_rotation;

    #[test]
    fn exact_prisms_give_the_pose_back() {
        let body = [
            Vector3::new(0.12, 0.0, 0.08),
            Vector3::new(-0.06, 0.104, 0.08),
            Vector3::new(-0.06, -0.104, 0.08),
        ];
        let r = tx_body_rotation(1.2, -0.4, 2.0);
        let t = Vector3::new(2.0, 3.0, 1.0);
        let measured: Vec<_> = body.iter().map(|b| r * b + t).collect();
        let fit = fit_reference(&body, &measured).unwrap();
        assert!((fit.pose.position_m - t).norm() < 1e-12);
        assert!((fit.pose.elevation_rad() - 1.2).abs() < 1e-12);
        assert!((fit.pose.azimuth_rad() + 0.4).abs() < 1e-12);
        assert!((fit.roll_rad - 2.0).abs() < 1e-12);
        assert!(fit.rms_residual_m < 1e-12);
    }
}
