//! Localization of a one-axis magnetic dipole transmitter from the fields of
//! three-axis coil sensors, after Hehn et al., "High-Accuracy Localization and
//! Calibration for 5-DoF Indoor Magnetic Positioning Systems", IEEE TIM 2019.
//!
//! The crate holds the physics every other crate shares (the dipole field of
//! eq. 1 and the sensor model of eq. 3, 23, 27 and 28), the maximum-likelihood
//! pose fit of eq. (38) with the analytic phase of eq. (42), the error metrics
//! of eq. (39)-(41), the Cramér-Rao bound, and the data files of the project's
//! contract (captures, truth, poses). It knows nothing of serial ports.

pub mod batch;
pub mod bound;
pub mod capture;
pub mod chi2;
pub mod design;
pub mod dipole;
pub mod host;
pub mod lm;
pub mod localizer;
pub mod metrics;
pub mod noise;
pub mod phase;
pub mod pose;
pub mod poses_csv;
pub mod prisms;
mod record_line;
pub mod room;
pub mod room_fit;
pub mod rotation;
pub mod sensor;
pub mod sensor_model;
pub mod solver;
#[cfg(any(test, feature = "test-support"))]
pub mod testkit;
pub mod track;
pub mod truth;

pub use nalgebra::{Matrix3, Rotation3, Vector3};
pub use num_complex::Complex64;

/// A complex 3-vector: the phasors of one sensor's three coils.
pub type CVector3 = Vector3<Complex64>;
/// A complex 3×3 matrix, such as a sensor's G or M.
pub type CMatrix3 = Matrix3<Complex64>;

/// Vacuum permeability μ0 in H/m, as model.md fixes it.
pub const MU0: f64 = 1.256_637_062_12e-6;

pub use pose::Pose;
pub use sensor::{Sensor, SensorAddress};
