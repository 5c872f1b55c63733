//! The host's description of the lab, as the science needs it: what the
//! lab configuration (rig.toml) says before any calibration. Per sensor its
//! surveyed position and rotation, its nominal `G = (M_ideal·R_bn)⁻¹`
//! (eq. 28) and its node's ADC floors; the TX moment, the field σ, the
//! room's box, the tachymeter's prisms, and the room's field model as far
//! as the host knows it (room.md, "What the host may know") with the σ of
//! the priors a room-aware calibration puts on the survey.

use crate::noise::CoilFloors;
use crate::prisms::TachymeterConfig;
use crate::room::RoomModel;
use crate::{CMatrix3, SensorAddress};
use nalgebra::{Rotation3, Vector3};

/// One sensor as the host knows it before calibrating.
#[derive(Debug, Clone, PartialEq)]
pub struct HostSensor {
    pub address: SensorAddress,
    /// Surveyed when it was mounted, m.
    pub position_m: Vector3<f64>,
    /// `R_nb`, body to navigation frame.
    pub rotation: Rotation3<f64>,
    /// The uncalibrated G of its nominal electronics.
    pub nominal_g: CMatrix3,
    /// Its node's ADC floors per coil and path; weighed only where
    /// [`Host::adc_noise_floor`] says so.
    pub floors: CoilFloors,
}

/// The lab as the host knows it (module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct Host {
    /// TX moment amplitude `I·N·π·a²`, A·m².
    pub moment_am2: f64,
    /// σ of each complex field component at the configured DFT length, A/m.
    pub sigma_a_per_m: f64,
    /// The room is the box `[0, size]`, searched when no start is known.
    pub room_size_m: Vector3<f64>,
    pub sensors: Vec<HostSensor>,
    /// Weigh each coil by its ADC floor as well as by σ; `false` is
    /// model.md's cost with σ alone.
    pub adc_noise_floor: bool,
    /// The ADC's ±full scale, V, and the amplified peak (as a fraction of
    /// it) above which a coil is read through the divider.
    pub adc_full_scale_v: f64,
    pub mux_threshold: f64,
    /// The prisms and their σ, where the lab has a tachymeter.
    pub tachymeter: Option<TachymeterConfig>,
    /// TX and coil models and the conductors' planes; every conductor's
    /// depth is unknown (zero) until a calibration estimates it.
    pub room: RoomModel,
    /// σ of each surveyed coordinate and of each coil centre's offset, m:
    /// the room-aware calibration's priors (`None`: its defaults).
    pub survey_sigma_m: Option<f64>,
    pub coil_offset_sigma_m: Option<f64>,
}

impl Host {
    /// The room's box, as a search range.
    pub fn search_box_m(&self) -> (Vector3<f64>, Vector3<f64>) {
        (Vector3::zeros(), self.room_size_m)
    }

    pub fn sensor(&self, address: SensorAddress) -> Option<&HostSensor> {
        self.sensors.iter().find(|s| s.address == address)
    }

    /// `sensor`'s ADC floors where the host weighs by them.
    pub fn adc(&self, sensor: &HostSensor) -> Option<CoilFloors> {
        self.adc_noise_floor.then_some(sensor.floors)
    }

    /// κ·LSB, V, where the host weighs by the ADC floor.
    pub fn dft_error_v(&self) -> Option<f64> {
        let first = self.sensors.first()?;
        self.adc(first).map(|f| f.dft_error_v)
    }
}
