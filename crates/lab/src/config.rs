//! `rig.toml`, the lab configuration: what the host knows of the lab before
//! any calibration. Frequency, TX moment, field noise σ, and per sensor its
//! address, position and rotation (measured when it was mounted), its
//! nominal electronics (for the uncalibrated `G = (M_ideal·R_bn)⁻¹` of
//! eq. 28) and its complex path gains (eq. 25); the tachymeter's prisms.
//!
//! Every error names the file, the line, the key and what was expected.

use localize::sensor_model::{Coil, SensorElectronics, g_from_model};
use localize::{CMatrix3, Complex64, SensorAddress};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
pub use vocab::PathMode;
use vocab::{CoilModelKey, Side, TomlDocument, TomlError, TxModelKey};

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    /// TX frequency, Hz.
    pub frequency_hz: f64,
    /// TX moment amplitude `I·N·π·a²`, A·m².
    pub moment_am2: f64,
    pub noise: NoiseConfig,
    pub room: RoomConfig,
    pub node: NodeConfig,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tachymeter: Option<TachymeterConfig>,
    /// The serial ports of the instruments, for capturing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub devices: Option<DevicesConfig>,
    /// How a capture talks to the instruments: timeouts, retries, recovery.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture: Option<CaptureConfig>,
    #[serde(rename = "sensor")]
    pub sensors: Vec<SensorConfig>,
    /// The TX coil as a loop of finite size (room.md); absent: model.md's
    /// point dipole.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tx: Option<TxConfig>,
    /// Where the conducting floor and ceiling are (room.md): their planes
    /// and sides only; what they conduct is what a calibration finds.
    #[serde(default, rename = "conductor", skip_serializing_if = "Vec::is_empty")]
    pub conductors: Vec<ConductorConfig>,
}

/// `[tx]`: the host's own TX hardware.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TxConfig {
    pub model: TxModelKey,
    pub coil_radius_m: f64,
}

/// `[[conductor]]`: a conducting half-space on `side` of `z = plane_z_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConductorConfig {
    pub plane_z_m: f64,
    pub side: Side,
}

/// A serial port of an instrument.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PortConfig {
    pub path: PathBuf,
    pub baud: u32,
}

/// `[devices]`: where the instruments are plugged in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DevicesConfig {
    /// The 433 MHz radio gateway of the sensor network.
    pub gateway: PortConfig,
    /// The TX board (SCPI).
    pub tx: PortConfig,
    /// The total station (GeoCOM).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tachymeter: Option<PortConfig>,
    /// A motion stage that moves the TX (the virtual lab has one; in the
    /// lab a person moves the TX and presses Enter).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub positioner: Option<PortConfig>,
}

impl DevicesConfig {
    /// Every port it names.
    pub fn ports_mut(&mut self) -> impl Iterator<Item = &mut PortConfig> {
        [Some(&mut self.gateway), Some(&mut self.tx)]
            .into_iter()
            .chain([self.tachymeter.as_mut(), self.positioner.as_mut()])
            .flatten()
    }
}

/// `[capture]`: timeouts, retries and what a capture may recover from
/// (docs/reliability.md). Every key is optional; the defaults suit the lab's radio.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaptureConfig {
    /// Wait for one sensor-network reply, ms.
    pub reply_timeout_ms: u64,
    /// How long one sensor-network request keeps trying (reply timeouts and
    /// the pauses between attempts together) before the node counts as
    /// silent, ms: a budget in time holds at any loss rate, where a count of
    /// tries suits one.
    pub radio_budget_ms: u64,
    /// The first pause after a failed radio attempt, ms; it doubles up to
    /// `reply_timeout_ms`.
    pub radio_backoff_ms: u64,
    /// Times a broadcast trigger is sent (it cannot be acknowledged).
    pub broadcast_repeats: u32,
    /// `read result` polls of one node while it answers "not ready". A count,
    /// not a deadline, so that a replayed session takes the same path.
    pub result_polls: u32,
    /// Pause between two "not ready" polls, ms.
    pub poll_interval_ms: u64,
    /// Rounds of re-reading (and re-triggering) the sensors still missing
    /// from a point before the point fails.
    pub point_attempts: u32,
    /// A point with a sensor missing after `point_attempts` is written,
    /// marked with `"missing": [addresses]`, instead of stopping the capture.
    pub allow_missing_sensors: bool,
    /// How long a port that vanished (a pulled USB adapter) may take to come
    /// back at the same path, s.
    pub port_grace_s: f64,
    /// TX board and positioner query timeout, ms.
    pub tx_timeout_ms: u64,
    /// Tachymeter query timeout, ms.
    pub tachymeter_timeout_ms: u64,
    /// Tachymeter motion and measurement timeout, s.
    pub motion_timeout_s: f64,
    /// Positioner move timeout, s.
    pub move_timeout_s: f64,
    /// Below this coil current, A, the TX is not driving the coil.
    pub min_tx_current_a: f64,
    /// After an over-current the TX is switched on again and the point
    /// measured again at most this often; then the capture stops.
    pub tx_fault_retries: u32,
    /// Aim-and-search attempts per prism before it counts as not found.
    pub prism_attempts: u32,
    /// Half-width of the AUT_FineAdjust window, rad.
    pub fine_adjust_rad: f64,
    /// Half-width of the first AUT_Search window, rad (doubled per retry).
    pub search_rad: f64,
    /// Read every node's status before each point, to find a node that
    /// rebooted (its settings are back to defaults) before it is triggered.
    pub check_status: bool,
    /// Where the TX moves in small steps (under a metre from the last
    /// reference), measure the prisms while the nodes acquire, aimed from the
    /// last reference; off, they are measured after the nodes, as before.
    pub early_prisms: bool,
}

impl Default for CaptureConfig {
    fn default() -> Self {
        CaptureConfig {
            reply_timeout_ms: 200,
            radio_budget_ms: 4000,
            radio_backoff_ms: 5,
            broadcast_repeats: 2,
            result_polls: 400,
            poll_interval_ms: 2,
            point_attempts: 3,
            allow_missing_sensors: false,
            port_grace_s: 10.0,
            tx_timeout_ms: 2000,
            tachymeter_timeout_ms: 3000,
            motion_timeout_s: 60.0,
            move_timeout_s: 120.0,
            min_tx_current_a: 0.01,
            tx_fault_retries: 1,
            prism_attempts: 5,
            fine_adjust_rad: 0.02,
            search_rad: 0.1,
            check_status: true,
            early_prisms: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    /// σ of each complex field component for a DFT of 1024 samples, A/m;
    /// a DFT of N samples has `σ·sqrt(1024/N)` (model.md).
    pub sigma_a_per_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomConfig {
    /// The room is the box `[0, size]`; searched when no start is known.
    pub size_m: [f64; 3],
    /// σ of each coordinate of the surveyed sensor positions, m: the prior
    /// of the room-aware calibration's position corrections (absent:
    /// `calib::joint::DEFAULT_SURVEY_SIGMA_M`, 5 mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub survey_sigma_m: Option<f64>,
    /// σ of each coordinate of a coil's centre relative to its sensor's
    /// position, m: the prior of the room-aware calibration's coil offsets
    /// (absent: `calib::joint::DEFAULT_OFFSET_SIGMA_M`, 2 cm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coil_offset_sigma_m: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeConfig {
    /// Samples per DFT: 1024, 2048, 4096 or 8192.
    pub dft_length: u32,
    /// The amp path's peak, as a fraction of full scale, above which a coil
    /// is read through the divider.
    pub mux_threshold: f64,
    #[serde(default)]
    pub path_mode: PathMode,
    /// ADC resolution, bits (the node's data sheet).
    pub adc_bits: u32,
    /// ADC input range ±full scale, V.
    pub adc_full_scale_v: f64,
    pub sample_rate_hz: f64,
    /// Weigh each coil by the ADC's quantisation floor of its path as well
    /// as by the field noise (localize::noise). `false` gives model.md's
    /// cost with the field noise alone.
    #[serde(default = "default_true")]
    pub adc_noise_floor: bool,
    /// `"point"` (model.md) or `"loop"`: the sensor coils as discs of
    /// `coil_radius_m` (room.md).
    #[serde(default, skip_serializing_if = "is_default")]
    pub coil_model: CoilModelKey,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coil_radius_m: Option<f64>,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

fn default_true() -> bool {
    true
}

impl NodeConfig {
    /// One LSB of the ADC, V.
    pub fn lsb_v(&self) -> f64 {
        2.0 * self.adc_full_scale_v / 2f64.powi(self.adc_bits as i32)
    }
}

pub use localize::prisms::TachymeterConfig;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoilConfig {
    pub area_m2: f64,
    pub inductance_h: f64,
    pub resistance_ohm: f64,
    pub capacitance_f: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    pub address: u8,
    pub position_m: [f64; 3],
    /// `[yaw, pitch, roll]`, `R_nb = Rz(yaw)·Ry(pitch)·Rx(roll)`.
    pub rotation_deg: [f64; 3],
    /// Nominal coils x, y, z.
    pub coils: [CoilConfig; 3],
    /// Complex gain of the amplifier path per coil, `[re, im]`.
    pub amp_gain: [[f64; 2]; 3],
    /// Complex gain of the divider path per coil, `[re, im]`.
    pub at_gain: [[f64; 2]; 3],
}

impl SensorConfig {
    pub fn sensor_address(&self) -> SensorAddress {
        SensorAddress(self.address)
    }

    pub fn position(&self) -> Vector3<f64> {
        Vector3::from(self.position_m)
    }

    pub fn nominal_electronics(&self) -> SensorElectronics {
        let c = |i: usize| Coil {
            area_m2: self.coils[i].area_m2,
            inductance_h: self.coils[i].inductance_h,
            resistance_ohm: self.coils[i].resistance_ohm,
            capacitance_f: self.coils[i].capacitance_f,
        };
        SensorElectronics {
            coils: [c(0), c(1), c(2)],
            mutual_h: [0.0; 3],
            misalignment_rad: [0.0; 6],
        }
    }

    /// The uncalibrated `G = (M_ideal·R_bn)⁻¹` (Section VI).
    pub fn nominal_g(&self) -> CMatrix3 {
        let r = localize::rotation::sensor_rotation_from_deg(self.rotation_deg);
        g_from_model(&self.nominal_electronics().ideal_model_matrix(), &r)
            .unwrap_or_else(CMatrix3::zeros)
    }

    pub(crate) fn path_gain(&self, path: localize::capture::SignalPath, coil: usize) -> Complex64 {
        let g = match path {
            localize::capture::SignalPath::Amp => self.amp_gain[coil],
            localize::capture::SignalPath::At => self.at_gain[coil],
        };
        Complex64::new(g[0], g[1])
    }
}

/// A configuration that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}", file = .file.display())]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Invalid(#[from] TomlError),
}

impl RigConfig {
    /// The file at `path`, with the ports of `[devices]` relative to its
    /// folder (docs/formats.md): the same file works from any folder.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            file: path.into(),
            source,
        })?;
        let mut config = Self::parse(&text, path)?;
        if let (Some(devices), Some(folder)) = (config.devices.as_mut(), path.parent()) {
            for port in devices.ports_mut() {
                port.path = folder.join(&port.path);
            }
        }
        Ok(config)
    }

    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let doc = TomlDocument::parse(text, path)?;
        let config: RigConfig = doc.deserialize()?;
        if let Some((key, message)) = config.problem() {
            return Err(doc.error_at(&key, message).into());
        }
        Ok(config)
    }

    /// The first value that parses but cannot be right, with its key.
    fn problem(&self) -> Option<(String, String)> {
        let key = |k: &str| k.to_owned();
        let sub = |a: &str, b: &str| format!("{a}.{b}");
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.frequency_hz) {
            return Some((
                key("frequency_hz"),
                "expected a positive frequency in Hz".into(),
            ));
        }
        if !positive(self.moment_am2) {
            return Some((
                key("moment_am2"),
                "expected a positive moment in A·m²".into(),
            ));
        }
        if !positive(self.noise.sigma_a_per_m) {
            return Some((
                sub("noise", "sigma_a_per_m"),
                "expected a positive σ in A/m".into(),
            ));
        }
        if let Some(tx) = &self.tx
            && !positive(tx.coil_radius_m)
        {
            return Some((
                sub("tx", "coil_radius_m"),
                "expected a positive radius in m".into(),
            ));
        }
        if self.node.coil_model != CoilModelKey::Point
            && !self.node.coil_radius_m.is_some_and(positive)
        {
            return Some((
                sub("node", "coil_radius_m"),
                "expected a positive radius in m (coil_model = \"loop\" needs it)".into(),
            ));
        }
        for (i, c) in self.conductors.iter().enumerate() {
            if !c.plane_z_m.is_finite() {
                return Some((
                    format!("conductor[{i}].plane_z_m"),
                    "expected a finite height in m".into(),
                ));
            }
        }
        for (key, v) in [
            ("survey_sigma_m", self.room.survey_sigma_m),
            ("coil_offset_sigma_m", self.room.coil_offset_sigma_m),
        ] {
            if v.is_some_and(|v| !positive(v)) {
                return Some((sub("room", key), "expected a positive σ in m".into()));
            }
        }
        if !self.room.size_m.iter().all(|&v| positive(v)) {
            return Some((
                sub("room", "size_m"),
                "expected three positive lengths in m".into(),
            ));
        }
        if ![1024, 2048, 4096, 8192].contains(&self.node.dft_length) {
            return Some((
                sub("node", "dft_length"),
                format!(
                    "expected 1024, 2048, 4096 or 8192, found {}",
                    self.node.dft_length
                ),
            ));
        }
        if !(1..=24).contains(&self.node.adc_bits) {
            return Some((
                sub("node", "adc_bits"),
                format!("expected 1 to 24 bits, found {}", self.node.adc_bits),
            ));
        }
        if !positive(self.node.adc_full_scale_v) {
            return Some((
                sub("node", "adc_full_scale_v"),
                "expected a positive voltage".into(),
            ));
        }
        if !positive(self.node.sample_rate_hz) {
            return Some((
                sub("node", "sample_rate_hz"),
                "expected a positive rate in Hz".into(),
            ));
        }
        if !(self.node.mux_threshold > 0.0 && self.node.mux_threshold <= 1.0) {
            return Some((
                sub("node", "mux_threshold"),
                "expected a fraction of full scale in (0, 1]".into(),
            ));
        }
        if let Some(t) = &self.tachymeter {
            if !positive(t.sigma_m) {
                return Some((
                    sub("tachymeter", "sigma_m"),
                    "expected a positive σ in m".into(),
                ));
            }
        }
        if let Some(c) = &self.capture {
            let checks: [(&str, bool, &str); 10] = [
                (
                    "reply_timeout_ms",
                    c.reply_timeout_ms > 0,
                    "expected a positive time in ms",
                ),
                (
                    "radio_budget_ms",
                    c.radio_budget_ms >= c.reply_timeout_ms,
                    "expected at least reply_timeout_ms (one attempt)",
                ),
                (
                    "result_polls",
                    c.result_polls > 0,
                    "expected at least one poll",
                ),
                (
                    "point_attempts",
                    c.point_attempts > 0,
                    "expected at least one attempt",
                ),
                (
                    "port_grace_s",
                    c.port_grace_s.is_finite() && c.port_grace_s >= 0.0,
                    "expected a time in s, 0 or more",
                ),
                (
                    "motion_timeout_s",
                    positive(c.motion_timeout_s),
                    "expected a positive time in s",
                ),
                (
                    "move_timeout_s",
                    positive(c.move_timeout_s),
                    "expected a positive time in s",
                ),
                (
                    "min_tx_current_a",
                    c.min_tx_current_a.is_finite() && c.min_tx_current_a >= 0.0,
                    "expected a current in A, 0 or more",
                ),
                (
                    "fine_adjust_rad",
                    positive(c.fine_adjust_rad) && c.fine_adjust_rad < 1.0,
                    "expected an angle in rad in (0, 1)",
                ),
                (
                    "search_rad",
                    positive(c.search_rad) && c.search_rad < 3.2,
                    "expected an angle in rad in (0, π]",
                ),
            ];
            if let Some((k, _, m)) = checks.iter().find(|(_, ok, _)| !ok) {
                return Some((sub("capture", k), (*m).to_owned()));
            }
            if c.prism_attempts == 0 {
                return Some((
                    sub("capture", "prism_attempts"),
                    "expected at least one attempt".into(),
                ));
            }
        }
        if self.sensors.is_empty() {
            return Some((key("sensor"), "expected at least one [[sensor]]".into()));
        }
        for (i, s) in self.sensors.iter().enumerate() {
            let at = |k: &str| format!("sensor[{i}].{k}");
            if s.address == 0 || s.address == 255 {
                return Some((
                    at("address"),
                    format!("expected a node address 1 to 254, found {}", s.address),
                ));
            }
            if let Some(j) = self.sensors[..i]
                .iter()
                .position(|o| o.address == s.address)
            {
                return Some((
                    at("address"),
                    format!("address {} is already used by sensor[{j}]", s.address),
                ));
            }
            if !s
                .position_m
                .iter()
                .chain(&s.rotation_deg)
                .all(|v| v.is_finite())
            {
                return Some((at("position_m"), "expected finite numbers".into()));
            }
            for (c, coil) in s.coils.iter().enumerate() {
                if ![
                    coil.area_m2,
                    coil.inductance_h,
                    coil.resistance_ohm,
                    coil.capacitance_f,
                ]
                .iter()
                .all(|&v| positive(v))
                {
                    return Some((
                        format!("sensor[{i}].coils[{c}]"),
                        "expected positive area_m2, inductance_h, resistance_ohm, capacitance_f"
                            .into(),
                    ));
                }
            }
            for (name, gains) in [("amp_gain", &s.amp_gain), ("at_gain", &s.at_gain)] {
                if gains.iter().any(|g| {
                    !(g[0].is_finite() && g[1].is_finite()) || (g[0] == 0.0 && g[1] == 0.0)
                }) {
                    return Some((
                        at(name),
                        "expected three finite, non-zero complex gains [re, im]".into(),
                    ));
                }
            }
        }
        None
    }

    /// σ at the configured DFT length.
    pub fn sigma_a_per_m(&self) -> f64 {
        self.noise.sigma_a_per_m * (1024.0 / f64::from(self.node.dft_length)).sqrt()
    }

    /// The `[capture]` table, or its defaults when the file has none.
    pub(crate) fn capture_settings(&self) -> CaptureConfig {
        self.capture.clone().unwrap_or_default()
    }

    pub fn sensor(&self, address: SensorAddress) -> Option<&SensorConfig> {
        self.sensors.iter().find(|s| s.address == address.0)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// The room's field model as far as the host knows it (room.md, "What
    /// the host may know"): its TX and coil models, and the conductors'
    /// planes with the complex depth `p` of each from `depths_m` (a
    /// calibration's estimate), in order.
    pub fn room_model(&self, depths_m: &[Complex64]) -> localize::room::RoomModel {
        use localize::room::{CoilModel, Conductor, RoomModel, TxModel};
        RoomModel {
            tx: self.tx.as_ref().map_or(TxModel::Dipole, |t| {
                TxModel::from_key(t.model, t.coil_radius_m)
            }),
            coil: (self.node.coil_radius_m).map_or(CoilModel::Point, |r| {
                CoilModel::from_key(self.node.coil_model, r)
            }),
            conductors: self
                .conductors
                .iter()
                .enumerate()
                .map(|(i, c)| Conductor {
                    plane_z_m: c.plane_z_m,
                    side: c.side,
                    p_m: depths_m.get(i).copied().unwrap_or_default(),
                })
                .collect(),
            quadrature: Default::default(),
        }
    }

    /// What the science needs of this configuration (`localize::host`):
    /// the one conversion of rig.toml into the libraries' terms.
    pub fn host(&self) -> localize::host::Host {
        localize::host::Host {
            moment_am2: self.moment_am2,
            sigma_a_per_m: self.sigma_a_per_m(),
            room_size_m: Vector3::from(self.room.size_m),
            sensors: self
                .sensors
                .iter()
                .map(|s| localize::host::HostSensor {
                    address: s.sensor_address(),
                    position_m: s.position(),
                    rotation: localize::rotation::sensor_rotation_from_deg(s.rotation_deg),
                    nominal_g: s.nominal_g(),
                    floors: coil_floors(s, quantization_v(self)),
                })
                .collect(),
            adc_noise_floor: self.node.adc_noise_floor,
            adc_full_scale_v: self.node.adc_full_scale_v,
            mux_threshold: self.node.mux_threshold,
            tachymeter: self.tachymeter.clone(),
            room: self.room_model(&[]),
            survey_sigma_m: self.room.survey_sigma_m,
            coil_offset_sigma_m: self.room.coil_offset_sigma_m,
        }
    }

    /// Whether the host knows of anything beyond model.md's point dipole.
    pub fn names_a_room(&self) -> bool {
        !self.room_model(&[]).is_free_space_dipole()
    }
}

/// κ·LSB, the RMS error of a node's DFT value from quantisation, V; `None`
/// where the configuration weighs by the field noise alone.
pub fn dft_error_v(config: &RigConfig) -> Option<f64> {
    config.node.adc_noise_floor.then(|| quantization_v(config))
}

fn quantization_v(config: &RigConfig) -> f64 {
    localize::noise::dft_quantization_rms_lsb(
        config.frequency_hz,
        config.node.sample_rate_hz,
        config.node.dft_length as usize,
    ) * config.node.lsb_v()
}

/// A sensor's ADC floors from its configured path gains.
pub fn coil_floors(s: &SensorConfig, dft_error_v: f64) -> localize::noise::CoilFloors {
    let abs = |g: &[[f64; 2]; 3]| g.map(|x| x[0].hypot(x[1]));
    localize::noise::CoilFloors {
        dft_error_v,
        amp_gain_abs: abs(&s.amp_gain),
        at_gain_abs: abs(&s.at_gain),
    }
}
