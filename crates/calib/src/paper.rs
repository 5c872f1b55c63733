//! The per-sensor calibration of eq. (36):
//! `min_G Σ_k min_α ‖G·V[k] − H[k]·e^{jα}‖²`, the fields `H[k]` computed from
//! the reference poses (taken as exact, as the paper does), the phases
//! removed analytically by eq. (42).
//!
//! G is only determined up to a common phase (eq. 37). The paper fixes it by
//! `Im G[1,1] = 0`, which is ill-conditioned where `|G[1,1]|` is small (a
//! sensor turned by ±90° in yaw has almost no x coil response along nav-x).
//! We fix instead `Im tr(G_startᴴ·G) = 0` with `Re > 0`: the phase of G
//! relative to the start. `tr(G_startᴴ·G) ≈ ‖G‖²` is large for every sensor
//! rotation, so the gauge is equally well conditioned for all of them, and it
//! also picks the sign of G that the paper gets from `G_start[1,1] > 0`.
//!
//! The search: a few alternating steps (given the phases, G is a linear least
//! squares problem; given G, the phases are eq. 42), which bring a start that
//! is tens of per cent off into the basin, then Levenberg-Marquardt on the 18
//! real unknowns with the exact Jacobian of the projected residual.
//!
//! The paper weighs every coil by the field noise σ alone, and so does this
//! module where the sensors carry no ADC floors (`SensorStart::adc` is
//! `None`): that is how the rig runs "the paper's method". With floors, each
//! residual is whitened by them instead ([`calibrate_sensor`]), which is how
//! the joint calibration starts.

use localize::phase::correlation;
use localize::{CMatrix3, CVector3, Complex64};
use nalgebra::{SMatrix, SVector, Vector3};

type Mat18 = SMatrix<f64, 18, 18>;
type Vec18 = SVector<f64, 18>;

/// One calibration point of one sensor: the modelled field at the sensor for
/// the reference pose, and the measured coil voltages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationPoint {
    pub k: u32,
    pub h: Vector3<f64>,
    pub v_rx: CVector3,
    /// The ADC floor of each coil in volts of `V_RX` (localize::noise);
    /// zeros weigh by the field noise alone.
    pub floor_v: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperOptions {
    pub alternating_steps: u32,
    pub max_iterations: u32,
    pub cost_tolerance: f64,
}

impl Default for PaperOptions {
    fn default() -> Self {
        Self {
            alternating_steps: 30,
            max_iterations: 200,
            cost_tolerance: 1e-13,
        }
    }
}

/// The calibration of one sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFit {
    pub g: CMatrix3,
    /// `Σ_k min_α ‖G V − H e^{jα}‖² / σ²` (model.md).
    pub cost: f64,
    pub points: usize,
    pub iterations: u32,
    pub converged: bool,
}

fn g_to_params(g: &CMatrix3) -> Vec18 {
    let mut p = Vec18::zeros();
    for r in 0..3 {
        for c in 0..3 {
            p[2 * (3 * r + c)] = g[(r, c)].re;
            p[2 * (3 * r + c) + 1] = g[(r, c)].im;
        }
    }
    p
}

fn params_to_g(p: &Vec18) -> CMatrix3 {
    CMatrix3::from_fn(|r, c| Complex64::new(p[2 * (3 * r + c)], p[2 * (3 * r + c) + 1]))
}

/// Turn G into the gauge of this module: `tr(G_startᴴ G)` real and positive.
pub fn fix_gauge(g: &CMatrix3, g_start: &CMatrix3) -> CMatrix3 {
    let tr = (g_start.adjoint() * g).trace();
    if tr.norm() == 0.0 {
        *g
    } else {
        g * (tr.conj() / tr.norm())
    }
}

/// Given the phases, G is linear: `G = (Σ H e^{jα} Vᴴ)(Σ V Vᴴ)⁻¹`.
fn alternating_step(g: &CMatrix3, points: &[CalibrationPoint]) -> Option<CMatrix3> {
    let mut a = CMatrix3::zeros();
    let mut b = CMatrix3::zeros();
    for p in points {
        let alpha = correlation(&p.h, &(g * p.v_rx)).arg();
        let target = p.h.map(|x| Complex64::from_polar(x, alpha));
        a += target * p.v_rx.adjoint();
        b += p.v_rx * p.v_rx.adjoint();
    }
    Some(a * b.try_inverse()?)
}

/// The normal equations of the whitened, projected residuals
/// `W_k(G V_k e^{-jα} − H_k)` (`W_k = I/σ` where `whitening` is `None`),
/// plus the gauge row `Im tr(G_startᴴ G)`.
fn normal_equations(
    g: &CMatrix3,
    g_start: &CMatrix3,
    points: &[CalibrationPoint],
    whitening: Option<&[CMatrix3]>,
    inv_sigma: f64,
    gauge_weight: f64,
) -> (f64, Mat18, Vec18) {
    let mut jtj = Mat18::zeros();
    let mut jtr = Vec18::zeros();
    let mut cost = 0.0;
    let isotropic = CMatrix3::identity() * Complex64::new(inv_sigma, 0.0);
    for (k, p) in points.iter().enumerate() {
        let w = whitening.and_then(|ws| ws.get(k)).unwrap_or(&isotropic);
        let wy = w * (g * p.v_rx);
        let wh = w * p.h.map(|x| Complex64::new(x, 0.0));
        let c = wh.dotc(&wy);
        let c_abs = c.norm();
        let e = if c_abs > 0.0 {
            c.conj() / c_abs
        } else {
            Complex64::new(1.0, 0.0)
        };
        let wye = wy * e;
        let mut res = SVector::<f64, 6>::zeros();
        for i in 0..3 {
            let r = wye[i] - wh[i];
            res[i] = r.re;
            res[i + 3] = r.im;
        }
        let mut jac = SMatrix::<f64, 6, 18>::zeros();
        for row in 0..3 {
            for col in 0..3 {
                for (part, unit) in [(0, Complex64::new(1.0, 0.0)), (1, Complex64::new(0.0, 1.0))] {
                    // ∂y = e_row·V[col]·unit, so W∂y is W's column `row`
                    // times V[col]·unit; dα = Im((Wh)ᴴ W∂y / c).
                    let scale = p.v_rx[col] * unit;
                    let wdy = w.column(row) * scale;
                    let d_alpha = if c_abs > 0.0 {
                        (wh.dotc(&wdy) / c).im
                    } else {
                        0.0
                    };
                    let idx = 2 * (3 * row + col) + part;
                    for i in 0..3 {
                        let dr = wdy[i] * e - Complex64::new(0.0, d_alpha) * wye[i];
                        jac[(i, idx)] = dr.re;
                        jac[(i + 3, idx)] = dr.im;
                    }
                }
            }
        }
        cost += res.norm_squared();
        // The upper triangle only (JᵀJ is symmetric); mirrored below.
        for a in 0..18 {
            let ja = jac.column(a);
            jtr[a] += ja.dot(&res);
            for b in a..18 {
                jtj[(a, b)] += ja.dot(&jac.column(b));
            }
        }
    }
    for a in 0..18 {
        for b in 0..a {
            jtj[(a, b)] = jtj[(b, a)];
        }
    }
    // Gauge: Im tr(G_sᴴ G) = Σ Re(G_s)·Im(G) − Im(G_s)·Re(G).
    let mut gauge_row = Vec18::zeros();
    for r in 0..3 {
        for c in 0..3 {
            let s = g_start[(r, c)];
            gauge_row[2 * (3 * r + c)] = -s.im * gauge_weight;
            gauge_row[2 * (3 * r + c) + 1] = s.re * gauge_weight;
        }
    }
    let gauge_res = (g_start.adjoint() * g).trace().im * gauge_weight;
    jtj += gauge_row * gauge_row.transpose();
    jtr += gauge_row * gauge_res;
    (cost, jtj, jtr)
}

/// Calibrate one sensor from its points, starting from `g_start` (the
/// nominal `(M_ideal·R_bn)⁻¹` of eq. 28).
///
/// Where the points carry ADC floors, each residual is whitened by the
/// covariance `σ²I + G·diag(s²)·Gᴴ` of its field estimate (localize::noise);
/// that covariance depends on G, so it is recomputed from the current G and
/// the fit repeated a few times (it settles after one or two).
pub fn calibrate_sensor(
    points: &[CalibrationPoint],
    g_start: &CMatrix3,
    sigma_a_per_m: f64,
    options: &PaperOptions,
) -> SensorFit {
    let inv_sigma = sigma_a_per_m.recip();
    let mut g = *g_start;
    for _ in 0..options.alternating_steps {
        match alternating_step(&g, points) {
            Some(next) => g = fix_gauge(&next, g_start),
            None => break,
        }
    }
    // Weigh the gauge row like one well-measured residual, so that it pins
    // the phase without bending the fit.
    let gauge_weight = inv_sigma * points.iter().map(|p| p.h.norm()).fold(0.0, f64::max)
        / g_start.norm_squared().max(1e-300);
    let weighted = points.iter().any(|p| p.floor_v != Vector3::zeros());
    let rounds = if weighted { 3 } else { 1 };
    let mut total_iterations = 0;
    let mut converged = false;
    let mut whitening: Option<Vec<CMatrix3>> = None;
    for _ in 0..rounds {
        whitening = weighted.then(|| {
            points
                .iter()
                .map(|p| localize::noise::whitening(&g, sigma_a_per_m, &p.floor_v))
                .collect()
        });
        let (next, iterations, ok) = levenberg_marquardt(
            g,
            g_start,
            points,
            whitening.as_deref(),
            inv_sigma,
            gauge_weight,
            options,
        );
        g = next;
        total_iterations += iterations;
        converged = ok;
    }
    let g = fix_gauge(&g, g_start);
    let (cost, _, _) = normal_equations(&g, g_start, points, whitening.as_deref(), inv_sigma, 0.0);
    SensorFit {
        g,
        cost,
        points: points.len(),
        iterations: total_iterations,
        converged,
    }
}

fn levenberg_marquardt(
    g: CMatrix3,
    g_start: &CMatrix3,
    points: &[CalibrationPoint],
    whitening: Option<&[CMatrix3]>,
    inv_sigma: f64,
    gauge_weight: f64,
    options: &PaperOptions,
) -> (CMatrix3, u32, bool) {
    let settings = localize::lm::LmSettings {
        max_iterations: options.max_iterations,
        initial_lambda: 1e-4,
        min_lambda: 1e-15,
        diagonal_floor: 1e-300,
    };
    let out = localize::lm::minimize(
        g,
        &settings,
        |g| normal_equations(g, g_start, points, whitening, inv_sigma, gauge_weight),
        |g, step| params_to_g(&(g_to_params(g) + step)),
        |_, before, after| before - after <= options.cost_tolerance * after.max(1e-300),
    );
    (out.state, out.iterations, out.converged)
}

#[cfg(test)]
mod tests {
    use super::*;
    use fixtures::testkit;
    use localize::sensor::g_relative_error;

    #[test]
    fn recovers_g_from_a_start_70_percent_off() {
        let g_true = CMatrix3::from_fn(|r, c| {
            let base = if r == c { 1.0 } else { 0.0 };
            Complex64::new(
                base + 0.3 * ((r * 3 + c) as f64).sin(),
                0.4 * ((r + 2 * c) as f64).cos(),
            )
        }) * Complex64::new(5e-3, 0.0);
        let g_start = CMatrix3::identity() * Complex64::new(5e-3, 0.0);
        assert!(g_relative_error(&g_start, &g_true) > 0.5);
        let points = crate::joint::synthetic::noise_free_points(
            &Vector3::new(0.3, 0.3, 0.3),
            &g_true,
            40,
            testkit::office_moment_am2(),
        );
        let fit = calibrate_sensor(
            &points,
            &g_start,
            testkit::office_sigma(),
            &PaperOptions::default(),
        );
        let err = g_relative_error(&fit.g, &g_true);
        assert!(err < 1e-9, "relative error {err}");
        let tr = (g_start.adjoint() * fit.g).trace();
        assert!(
            tr.im.abs() < 1e-9 * tr.norm() && tr.re > 0.0,
            "gauge not fixed: {tr}"
        );
    }

    /// The cost's expectation where the model holds, as `rig calibrate
    /// --method paper` tests it: `2·cost ~ χ²(5N − 17)`, six real residuals
    /// a point less its phase and G's 17 real unknowns.
    #[test]
    fn the_cost_of_a_fit_to_the_noise_is_half_a_chi2_of_5n_minus_17() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let g_true = CMatrix3::identity() * Complex64::new(5e-3, 1e-3);
        let inv = g_true.try_inverse().unwrap();
        let sigma = testkit::office_sigma();
        let n = 40u32;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let normal = Normal::new(0.0, sigma / 2f64.sqrt()).unwrap();
        let runs = 200;
        let mean = (0..runs)
            .map(|_| {
                let mut points = crate::joint::synthetic::noise_free_points(
                    &Vector3::new(0.3, 0.3, 0.3),
                    &g_true,
                    n,
                    testkit::office_moment_am2(),
                );
                // Field noise w ~ CN(0, σ²) on each component, through G⁻¹.
                for p in &mut points {
                    let w = CVector3::from_fn(|_, _| {
                        Complex64::new(normal.sample(&mut rng), normal.sample(&mut rng))
                    });
                    p.v_rx += inv * w;
                }
                calibrate_sensor(&points, &g_true, sigma, &PaperOptions::default()).cost
            })
            .sum::<f64>()
            / f64::from(runs);
        let expected = f64::from(5 * n - 17) / 2.0;
        // Each cost's variance is its mean (half of χ²'s 2·dof, halved
        // again): 200 of them are within 4 σ/√200 of it.
        assert!(
            (mean - expected).abs() < 4.0 * expected.sqrt() / f64::from(runs).sqrt(),
            "mean cost {mean:.2}, expected {expected:.1}"
        );
    }
}

/// A sensor as the calibration needs it: where it is and where G starts.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorStart {
    pub address: localize::SensorAddress,
    pub position_m: Vector3<f64>,
    /// The nominal `(M_ideal·R_bn)⁻¹`.
    pub g_start: CMatrix3,
    /// The node's ADC floors, to weigh each coil by (localize::noise).
    pub adc: Option<localize::noise::CoilFloors>,
}

/// Why a capture could not be calibrated.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrateError {
    #[error("point k={k}: sensor {address} is in the capture but not in the configuration")]
    UnknownSensor {
        k: u32,
        address: localize::SensorAddress,
    },
    #[error(
        "sensor {address}: only {points} usable calibration points (a reference pose and no saturated coil); G has 17 real unknowns and needs at least 6 points"
    )]
    TooFewPoints {
        address: localize::SensorAddress,
        points: usize,
    },
}

/// The calibration of one sensor within a capture, with the points left out.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureSensorFit {
    pub address: localize::SensorAddress,
    pub fit: SensorFit,
    /// Points where this sensor had a saturated coil.
    pub saturated_points: usize,
    /// Points without a reference pose.
    pub unreferenced_points: usize,
}

/// The calibration points of each sensor: `H` from each reference pose, the
/// sensor's `V_RX`; saturated readings and points without a reference left out.
pub fn calibration_points(
    capture: &localize::capture::Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
) -> Result<Vec<(Vec<CalibrationPoint>, usize, usize)>, CalibrateError> {
    let mut out: Vec<(Vec<CalibrationPoint>, usize, usize)> =
        sensors.iter().map(|_| (Vec::new(), 0, 0)).collect();
    for record in &capture.records {
        for reading in &record.sensors {
            if !sensors.iter().any(|s| s.address == reading.address) {
                return Err(CalibrateError::UnknownSensor {
                    k: record.k,
                    address: reading.address,
                });
            }
        }
        for (i, s) in sensors.iter().enumerate() {
            let Some(reading) = record.reading(s.address) else {
                continue;
            };
            let Some(reference) = &record.reference else {
                out[i].2 += 1;
                continue;
            };
            if reading.any_saturated() {
                out[i].1 += 1;
                continue;
            }
            let h = localize::dipole::field(&s.position_m, &reference.pose(), moment_am2);
            out[i].0.push(CalibrationPoint {
                k: record.k,
                h,
                v_rx: reading.v_rx(),
                floor_v: s
                    .adc
                    .map_or_else(Vector3::zeros, |a| a.floor_v(&reading.path)),
            });
        }
    }
    Ok(out)
}

/// Calibrate every sensor of a capture by eq. (36), each independently.
pub fn calibrate_capture(
    capture: &localize::capture::Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    options: &PaperOptions,
) -> Result<Vec<CaptureSensorFit>, CalibrateError> {
    let points = calibration_points(capture, sensors, moment_am2)?;
    sensors
        .iter()
        .zip(points)
        .map(|(s, (pts, saturated, unreferenced))| {
            if pts.len() < 6 {
                return Err(CalibrateError::TooFewPoints {
                    address: s.address,
                    points: pts.len(),
                });
            }
            Ok(CaptureSensorFit {
                address: s.address,
                fit: calibrate_sensor(&pts, &s.g_start, sigma_a_per_m, options),
                saturated_points: saturated,
                unreferenced_points: unreferenced,
            })
        })
        .collect()
}
