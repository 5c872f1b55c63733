//! The Cramér-Rao bound of a pose.
//!
//! The measurement `z = H·e^{jα} + w`, `w ~ CN(0, σ²I)`, has the Fisher
//! information `(2/σ²)·Re(∂μᴴ∂μ)`. The cross terms between a pose parameter
//! and a phase are `Re(j·Hᵀ∂H) = 0` because the field of a real moment is
//! real, so the unknown phases cost no information and the pose block is
//! `(2/σ²)·Σ_η J_ηᵀ J_η` with `J_η = ∂H_η/∂(x, y, z, a, b)` (model.md).

use crate::dipole::field_with_jacobian;
use crate::pose::tangent_basis;
use crate::solver::{FieldModel, FitProblem, ModelField, Observation};
use crate::{CMatrix3, Complex64, Pose};
use nalgebra::{Matrix3, Matrix5, SMatrix, Vector3};
use std::borrow::Borrow;

/// The bound of one pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseBound {
    /// Covariance bound in `(x, y, z, a, b)`, the normal in its tangent plane.
    pub covariance: Matrix5<f64>,
    /// `sqrt(tr)` of the position block, m: the RMS position error bound.
    pub position_m: f64,
    /// `sqrt(tr)` of the normal block, rad: the RMS angle error bound.
    pub angle_rad: f64,
}

impl PoseBound {
    /// The bound of the Fisher information `info`, or `None` where it is
    /// singular or its inverse has a negative (or NaN) trace in a block.
    pub(crate) fn of_information(info: Matrix5<f64>) -> Option<Self> {
        let covariance = info.try_inverse()?;
        let position = covariance[(0, 0)] + covariance[(1, 1)] + covariance[(2, 2)];
        let angle = covariance[(3, 3)] + covariance[(4, 4)];
        (position >= 0.0 && angle >= 0.0).then(|| Self {
            covariance,
            position_m: position.sqrt(),
            angle_rad: angle.sqrt(),
        })
    }
}

/// The Fisher information of the pose from sensors at `sensors_m`.
pub fn fisher_information(
    sensors_m: &[Vector3<f64>],
    pose: &Pose,
    moment_am2: f64,
    sigma_a_per_m: f64,
) -> Matrix5<f64> {
    let (u, v) = tangent_basis(&pose.normal);
    let mut info = Matrix5::zeros();
    for s in sensors_m {
        let fj = field_with_jacobian(s, pose, moment_am2);
        let mut j = SMatrix::<f64, 3, 5>::zeros();
        j.fixed_columns_mut::<3>(0).copy_from(&fj.d_position);
        j.set_column(3, &(fj.d_normal * u));
        j.set_column(4, &(fj.d_normal * v));
        info += j.tr_mul(&j);
    }
    info * (2.0 / (sigma_a_per_m * sigma_a_per_m))
}

/// The bound at `pose`, or `None` when the information is singular (fewer
/// sensors than the pose needs).
pub fn pose_bound(
    sensors_m: &[Vector3<f64>],
    pose: &Pose,
    moment_am2: f64,
    sigma_a_per_m: f64,
) -> Option<PoseBound> {
    let covariance =
        fisher_information(sensors_m, pose, moment_am2, sigma_a_per_m).try_inverse()?;
    let position = covariance[(0, 0)] + covariance[(1, 1)] + covariance[(2, 2)];
    let angle = covariance[(3, 3)] + covariance[(4, 4)];
    if position < 0.0 || angle < 0.0 {
        return None;
    }
    Some(PoseBound {
        covariance,
        position_m: position.sqrt(),
        angle_rad: angle.sqrt(),
    })
}

/// The Fisher information of the pose from the sensors of `model`'s
/// observations, each with its noise whitening `W` (crate::noise; `I/σ`
/// where it has none), in the field model's arithmetic. With a whitening
/// or a complex field a sensor's phase α and the pose are coupled; α is
/// eliminated per sensor by its Schur complement:
/// `F = Σ_η (F_pp − F_pα F_αp / F_αα)` with `F_pp = 2 Re((WJ)ᴴWJ)`,
/// `F_pα = −2 Im((WJ)ᴴWh)`, `F_αα = 2‖Wh‖²` ([`ModelField::information`]).
pub fn fisher_information_whitened<M: FieldModel>(model: &M, pose: &Pose) -> Matrix5<f64> {
    let basis = tangent_basis(&pose.normal);
    let problem = model.problem();
    let isotropic = CMatrix3::identity() * Complex64::new(problem.sigma_a_per_m.recip(), 0.0);
    let mut info = Matrix5::zeros();
    for (i, o) in problem.observations.iter().enumerate() {
        let (h, cols) = model.field_with_pose_columns(i, pose, &basis);
        let (f_aa, f_pa, f_pp) =
            M::Field::information(&o.whitening.unwrap_or(isotropic), &h, &cols);
        // The upper triangle only: the information is symmetric.
        for i in 0..5 {
            for j in i..5 {
                info[(i, j)] += f_pp[(i, j)]
                    - if f_aa > 0.0 {
                        f_pa[i] * f_pa[j] / f_aa
                    } else {
                        0.0
                    };
            }
        }
    }
    crate::solver::mirror_upper(&mut info);
    info
}

/// `WᴴW` as its real part (symmetric) and imaginary part (antisymmetric).
pub(crate) fn gram(w: &CMatrix3) -> (Matrix3<f64>, Matrix3<f64>) {
    let mut m = Matrix3::zeros();
    let mut n = Matrix3::zeros();
    for k in 0..3 {
        for l in k..3 {
            let (mut re, mut im) = (0.0, 0.0);
            for r in 0..3 {
                let (a, b) = (w[(r, k)], w[(r, l)]);
                re += a.re * b.re + a.im * b.im;
                im += a.re * b.im - a.im * b.re;
            }
            m[(k, l)] = re;
            m[(l, k)] = re;
            n[(k, l)] = im;
            n[(l, k)] = -im;
        }
    }
    (m, n)
}

/// The bound of [`fisher_information_whitened`]: the one bound of a fit with
/// any field model (the localizer's, at each estimate).
pub fn pose_bound_of<M: FieldModel>(model: &M, pose: &Pose) -> Option<PoseBound> {
    PoseBound::of_information(fisher_information_whitened(model, pose))
}

/// [`pose_bound_of`] the point dipole at the sensors of `sensors` with
/// their whitenings.
pub fn pose_bound_whitened<S: Borrow<(Vector3<f64>, CMatrix3)>>(
    sensors: impl IntoIterator<Item = S>,
    pose: &Pose,
    moment_am2: f64,
) -> Option<PoseBound> {
    let observations: Vec<_> = sensors
        .into_iter()
        .map(|s| {
            let (p, w) = s.borrow();
            Observation {
                whitening: Some(*w),
                ..Observation::new(*p, Vector3::zeros())
            }
        })
        .collect();
    let problem = FitProblem {
        observations: &observations,
        moment_am2,
        sigma_a_per_m: f64::NAN,
    };
    pose_bound_of(&problem, pose)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dipole::field_with_pose_columns;
    use crate::testkit::{office_moment_am2, office_sensor_positions, office_sigma};

    /// The point dipole's information from sensors with their whitenings.
    fn information(sensors: &[(Vector3<f64>, CMatrix3)], pose: &Pose, moment: f64) -> Matrix5<f64> {
        let obs: Vec<_> = sensors
            .iter()
            .map(|(p, w)| Observation {
                whitening: Some(*w),
                ..Observation::new(*p, Vector3::zeros())
            })
            .collect();
        let problem = FitProblem {
            observations: &obs,
            moment_am2: moment,
            sigma_a_per_m: f64::NAN,
        };
        fisher_information_whitened(&problem, pose)
    }

    /// The real Gram form of the information against the complex products
    /// it stands for, `F_pp = 2 Re((WJ)ᴴWJ)` and the rest, on random
    /// whitenings.
    #[test]
    fn the_gram_form_is_the_complex_products() {
        let pose = Pose::from_angles(Vector3::new(2.1, 1.7, 1.2), 1.1, 0.4);
        let (u, v) = tangent_basis(&pose.normal);
        let mut x = 0.37f64;
        let mut next = || {
            x = (x * 997.0 + 0.123).fract();
            x - 0.5
        };
        let sensors: Vec<(Vector3<f64>, CMatrix3)> = office_sensor_positions()
            .into_iter()
            .map(|s| {
                (
                    s,
                    CMatrix3::from_fn(|_, _| Complex64::new(next(), next()) * 1e7),
                )
            })
            .collect();
        let mut expect = Matrix5::<f64>::zeros();
        for (s, w) in &sensors {
            let (h, cols) = field_with_pose_columns(s, &pose, office_moment_am2(), &u, &v);
            let wh = w * h.map(|x| Complex64::new(x, 0.0));
            let wc: Vec<_> = cols
                .iter()
                .map(|c| w * c.map(|x| Complex64::new(x, 0.0)))
                .collect();
            let f_aa = 2.0 * wh.norm_squared();
            for i in 0..5 {
                for j in 0..5 {
                    let f_pa_i = -2.0 * wc[i].dotc(&wh).im;
                    let f_pa_j = -2.0 * wc[j].dotc(&wh).im;
                    expect[(i, j)] += 2.0 * wc[i].dotc(&wc[j]).re - f_pa_i * f_pa_j / f_aa;
                }
            }
        }
        let got = information(&sensors, &pose, office_moment_am2());
        assert!(
            (got - expect).norm() <= 1e-12 * expect.norm(),
            "{got} against {expect}"
        );
        // The whitenings couple phase and pose: the test means something.
        let plain: Matrix5<f64> = {
            let mut f = Matrix5::zeros();
            for (s, w) in &sensors {
                let (_, cols) = field_with_pose_columns(s, &pose, office_moment_am2(), &u, &v);
                let wc: Vec<_> = cols
                    .iter()
                    .map(|c| w * c.map(|x| Complex64::new(x, 0.0)))
                    .collect();
                for i in 0..5 {
                    for j in 0..5 {
                        f[(i, j)] += 2.0 * wc[i].dotc(&wc[j]).re;
                    }
                }
            }
            f
        };
        assert!((plain - expect).norm() > 1e-6 * expect.norm());
    }

    #[test]
    fn whitened_bound_with_isotropic_weights_is_the_plain_bound() {
        let sensors = office_sensor_positions();
        let pose = Pose::from_angles(Vector3::new(2.0, 3.0, 1.2), 0.9, -0.4);
        let sigma = office_sigma();
        let plain = pose_bound(&sensors, &pose, office_moment_am2(), sigma).unwrap();
        let w = CMatrix3::identity() * Complex64::new(1.0 / sigma, 0.0);
        let weighted: Vec<_> = sensors.iter().map(|s| (*s, w)).collect();
        let b = pose_bound_whitened(&weighted, &pose, office_moment_am2()).unwrap();
        assert!((b.position_m / plain.position_m - 1.0).abs() < 1e-9);
        assert!((b.angle_rad / plain.angle_rad - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_noisier_coil_loosens_the_bound() {
        let sensors = office_sensor_positions();
        let pose = Pose::from_angles(Vector3::new(2.0, 3.0, 1.2), 0.9, -0.4);
        let sigma = office_sigma();
        let g = CMatrix3::identity() * Complex64::new(1.0, 0.0);
        let iso: Vec<_> = sensors
            .iter()
            .map(|s| (*s, crate::noise::whitening(&g, sigma, &Vector3::zeros())))
            .collect();
        let noisy: Vec<_> = sensors
            .iter()
            .map(|s| {
                (
                    *s,
                    crate::noise::whitening(&g, sigma, &Vector3::new(10.0 * sigma, 0.0, 0.0)),
                )
            })
            .collect();
        let a = pose_bound_whitened(&iso, &pose, office_moment_am2()).unwrap();
        let b = pose_bound_whitened(&noisy, &pose, office_moment_am2()).unwrap();
        assert!(b.position_m > a.position_m * 1.05);
    }
}
