//! A field sensor as the localization sees it: its address, where it is, how
//! it is turned, and its calibration matrix `G = (M·R_bn)⁻¹` of eq. (32).

use crate::CMatrix3;
use nalgebra::{Rotation3, Vector3};

pub use vocab::SensorAddress;

/// A sensor with the matrix that turns its coil voltages into the field in
/// the navigation frame: `G·V_RX = (H + w)·e^{jα}`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensor {
    pub address: SensorAddress,
    pub position_m: Vector3<f64>,
    /// `R_nb`, body to navigation frame.
    pub rotation: Rotation3<f64>,
    pub g: CMatrix3,
    /// The node's ADC floor per coil; `None` weighs by the field noise alone.
    pub adc: Option<crate::noise::CoilFloors>,
}

/// Best common phase between two G (model.md): `β = arg tr(G_aᴴ G_b)`, and
/// the relative difference `‖G_a e^{jβ} − G_b‖_F / ‖G_b‖_F`.
pub fn g_relative_error(g_a: &CMatrix3, g_b: &CMatrix3) -> f64 {
    let tr = (g_a.adjoint() * g_b).trace();
    let phase = if tr.norm() > 0.0 {
        tr / tr.norm()
    } else {
        num_complex::Complex64::new(1.0, 0.0)
    };
    (g_a * phase - g_b).norm() / g_b.norm()
}
