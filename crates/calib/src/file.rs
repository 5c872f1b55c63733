//! The calibration file of model.md: TOML with `format = "mlps-calibration"`,
//! `version = 1` and one `[[sensor]]` table per sensor holding `address`,
//! `g` (rows of G as `[re, im]`), `residual` (the cost) and `points`.
//! `adc_noise_floor = false` says that the calibration weighed each coil by
//! the field noise σ alone (the paper's method, eq. 36) and that a
//! localization with it does the same (eq. 38); without the key, both
//! follow rig.toml's `[node] adc_noise_floor`.
//!
//! A joint calibration (`method = "joint"`, [`crate::joint`]) adds, in
//! tables of their own so that the keys of model.md keep their meaning and a
//! reader that knows only them still reads the file:
//! - `[[pose]]`: each refined calibration pose (`k`, `position_m`,
//!   `elevation_rad`, `azimuth_rad`, `roll_rad`), how far it `moved_m` and
//!   `turned_rad` from its tachymeter pose, `prisms_used` and `prism_chi2`;
//! - `[[flagged]]`: each point whose prisms were dropped (`k`, `prism_chi2`,
//!   `prism_residual_m` per prism, `reason`);
//! - `[g_covariance]`: the covariance of all G, `sensors` (the addresses in
//!   block order), `parameters = "re_im_row_major"` (18 per sensor: `Re, Im`
//!   of `G[r][c]`, row-major) and one `[[g_covariance.upper]]` table per row
//!   of its upper triangle, whose `values` are the entries `(i, i)`,
//!   `(i, i+1)`, … of row i (a table per row keeps the lines short).
//!
//! A self-calibration (`method = "self"`, [`crate::selfcal`]) writes the
//! same `[[pose]]` and `[g_covariance]` tables (its `moved_m` and
//! `turned_rad` from the first localization, as there is no tachymeter pose;
//! `prisms_used` marks the anchors) and `[consistency]`: the χ² `statistic`
//! of the fit, its `dof`, `p_value` and the `rounds` of its loop. The joint
//! calibration writes `[consistency]` too, without `rounds`, and where its
//! test fails a `verdict`: the diagnosis of where the residual sits and
//! what it suggests (`crate::joint::diagnosis`).
//!
//! A room-aware calibration adds to each `[[sensor]]` its estimated
//! `position_m` and `coil_offsets_m` with their σ (each left out where the
//! calibration held it), one `[[conductor]]` per conductor with its depth,
//! and `[room_covariance]`: the covariance of every unknown together
//! ([`RoomCovarianceRecord`]), from which `rig bound` computes the bound
//! with the room's field and every estimate's uncertainty.

use localize::truth::{ComplexRows, matrix_to_rows, rows_to_matrix};
use localize::{CMatrix3, SensorAddress};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use vocab::{CoilModelKey, Side, TomlDocument, TomlError, TxModelKey};

pub const CALIBRATION_FORMAT: &str = "mlps-calibration";

/// One sensor's calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorCalibration {
    pub address: SensorAddress,
    pub g: ComplexRows,
    /// The cost `Σ min_α ‖G V − H e^{jα}‖² / σ²` over the points used.
    pub residual: f64,
    pub points: usize,
    /// Where the sensor is, m, where the calibration estimated it (room.md);
    /// absent: rig.toml's surveyed position.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_m: Option<[f64; 3]>,
    /// The standard deviation of each coordinate of `position_m`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_sigma_m: Option<[f64; 3]>,
    /// The x, y and z coil's centre in the body frame relative to the
    /// position, m (room.md); absent: all at the position.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coil_offsets_m: Option<[[f64; 3]; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coil_offsets_sigma_m: Option<[[f64; 3]; 3]>,
}

impl SensorCalibration {
    pub fn new(address: SensorAddress, g: &CMatrix3, residual: f64, points: usize) -> Self {
        Self {
            address,
            g: matrix_to_rows(g),
            residual,
            points,
            position_m: None,
            position_sigma_m: None,
            coil_offsets_m: None,
            coil_offsets_sigma_m: None,
        }
    }

    pub fn g(&self) -> CMatrix3 {
        rows_to_matrix(&self.g)
    }
}

/// A conductor as a calibration knows it (room.md): the plane and side
/// rig.toml names, and its complex depth `p = 1/sqrt(jωμ0σ)` as `[re, im]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConductorCalibration {
    pub plane_z_m: f64,
    pub side: localize::room::Side,
    pub p_m: [f64; 2],
    /// The standard deviations of `Re p` and `Im p`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_sigma_m: Option<[f64; 2]>,
}

impl ConductorCalibration {
    pub fn p(&self) -> localize::Complex64 {
        localize::Complex64::new(self.p_m[0], self.p_m[1])
    }
}

/// A calibration pose as a joint calibration refined it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseCalibration {
    pub k: u32,
    pub position_m: [f64; 3],
    pub elevation_rad: f64,
    pub azimuth_rad: f64,
    /// ρ of `R_TX = Rz(φ)·Ry(θ)·Rz(ρ)`.
    pub roll_rad: f64,
    /// Distance from the tachymeter's pose, m.
    pub moved_m: f64,
    /// Rotation angle between the tachymeter's `R_TX` and the refined one.
    pub turned_rad: f64,
    pub prisms_used: bool,
    /// `Σ ‖r + R b_i − p_i‖² / σ_p²` at the refined pose.
    pub prism_chi2: f64,
}

/// A calibration point whose prisms were dropped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlaggedCalibrationPoint {
    pub k: u32,
    pub prism_chi2: f64,
    /// Each prism's distance from where the fitted pose puts it, m.
    pub prism_residual_m: [f64; 3],
    pub reason: String,
}

/// The parameter order of [`CovarianceRecord`].
pub const COVARIANCE_PARAMETERS: &str = "re_im_row_major";

/// One row of the upper triangle of [`CovarianceRecord`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CovarianceRow {
    pub values: Vec<f64>,
}

/// The covariance of all G as the file keeps it: the upper triangle by rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CovarianceRecord {
    pub parameters: String,
    pub sensors: Vec<SensorAddress>,
    pub upper: Vec<CovarianceRow>,
}

/// The rows of the upper triangle of a symmetric `m`.
fn upper_rows(m: &DMatrix<f64>) -> Vec<CovarianceRow> {
    let n = m.nrows();
    (0..n)
        .map(|i| CovarianceRow {
            values: (i..n).map(|j| m[(i, j)]).collect(),
        })
        .collect()
}

/// The symmetric `n × n` matrix of the upper-triangle rows of table `name`,
/// or what is wrong with them.
fn from_upper_rows(name: &str, rows: &[CovarianceRow], n: usize) -> Result<DMatrix<f64>, String> {
    if rows.len() != n {
        return Err(format!(
            "{name}.upper has {} rows, expected {n}",
            rows.len()
        ));
    }
    let mut m = DMatrix::<f64>::zeros(n, n);
    for (i, row) in rows.iter().map(|r| &r.values).enumerate() {
        if row.len() != n - i {
            return Err(format!(
                "{name}.upper[{i}] has {} entries, expected {}",
                row.len(),
                n - i
            ));
        }
        for (o, &v) in row.iter().enumerate() {
            if !v.is_finite() {
                return Err(format!("{name}.upper[{i}][{o}] is not finite"));
            }
            m[(i, i + o)] = v;
            m[(i + o, i)] = v;
        }
    }
    Ok(m)
}

impl CovarianceRecord {
    /// Of the covariance `matrix` of the G of `sensors`, in their order.
    pub fn new(sensors: Vec<SensorAddress>, matrix: &DMatrix<f64>) -> Self {
        Self {
            parameters: COVARIANCE_PARAMETERS.into(),
            sensors,
            upper: upper_rows(matrix),
        }
    }

    /// The symmetric matrix back, or what is wrong with the record.
    pub fn matrix(&self) -> Result<DMatrix<f64>, String> {
        if self.parameters != COVARIANCE_PARAMETERS {
            return Err(format!(
                "g_covariance.parameters is {:?}, expected {COVARIANCE_PARAMETERS:?}",
                self.parameters
            ));
        }
        from_upper_rows("g_covariance", &self.upper, 18 * self.sensors.len())
    }
}

/// The text of the file at `path`.
fn text_of(path: &Path) -> Result<String, CalibrationFileError> {
    std::fs::read_to_string(path).map_err(|source| CalibrationFileError::Io {
        file: path.into(),
        source,
    })
}

/// `text` with the lines of the covariance tables blank (see
/// [`CalibrationFile::read_without_covariances`]). A table starts at a line
/// whose first character is `[` outside a multi-line string.
fn without_covariances(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut skipping = false;
    let mut in_string = false;
    for line in text.split_inclusive('\n') {
        let t = line.trim_start();
        if !in_string && t.starts_with('[') {
            let name = t.trim_start_matches('[').trim_start();
            skipping = ["g_covariance", "room_covariance"].iter().any(|c| {
                name.strip_prefix(c)
                    .is_some_and(|rest| rest.trim_start().starts_with([']', '.']))
            });
        }
        if (line.matches("\"\"\"").count() + line.matches("'''").count()) % 2 == 1 {
            in_string = !in_string;
        }
        if skipping {
            if line.ends_with('\n') {
                out.push('\n');
            }
        } else {
            out.push_str(line);
        }
    }
    out
}

/// The parameter order of [`RoomCovarianceRecord`].
pub const ROOM_COVARIANCE_PARAMETERS: &str = "per sensor: g re_im_row_major, position correction xyz, x y z coil centre xyz; per conductor: ln|p|, arg p";

/// The rows of one sensor and of one conductor in [`RoomCovarianceRecord`].
pub const ROOM_SENSOR_PARAMETERS: usize = 30;
pub const ROOM_CONDUCTOR_PARAMETERS: usize = 2;

/// The covariance of every unknown of a room-aware calibration as the file
/// keeps it (`[room_covariance]`): per sensor in `sensors`' order its G (18,
/// as [`CovarianceRecord`]), its position correction (3, m) and its three
/// coil centres in the body frame (9, m); then per conductor, in the file's
/// `[[conductor]]` order, `ln|p|` and `arg p`. Rows and columns of what the
/// calibration held are zero. The upper triangle by rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomCovarianceRecord {
    pub parameters: String,
    pub sensors: Vec<SensorAddress>,
    pub conductors: usize,
    pub upper: Vec<CovarianceRow>,
}

impl RoomCovarianceRecord {
    pub fn new(sensors: Vec<SensorAddress>, conductors: usize, matrix: &DMatrix<f64>) -> Self {
        Self {
            parameters: ROOM_COVARIANCE_PARAMETERS.into(),
            sensors,
            conductors,
            upper: upper_rows(matrix),
        }
    }

    /// The symmetric matrix back, or what is wrong with the record.
    pub fn matrix(&self) -> Result<DMatrix<f64>, String> {
        if self.parameters != ROOM_COVARIANCE_PARAMETERS {
            return Err(format!(
                "room_covariance.parameters is {:?}, expected {ROOM_COVARIANCE_PARAMETERS:?}",
                self.parameters
            ));
        }
        let n = ROOM_SENSOR_PARAMETERS * self.sensors.len()
            + ROOM_CONDUCTOR_PARAMETERS * self.conductors;
        from_upper_rows("room_covariance", &self.upper, n)
    }
}

/// The χ² test a self-calibration passed (`[consistency]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConsistencyRecord {
    /// `2·Σ min_α ‖W(G V − H e^{jα})‖²` over every sensor and point.
    pub statistic: f64,
    pub dof: f64,
    /// `P(χ²_dof > statistic)`.
    pub p_value: f64,
    /// Rounds of the self-calibration's loop; absent (0) for the joint
    /// calibration, which has none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub rounds: u32,
    /// What a failed test suggests: where the residual sits and why
    /// (`crate::joint::diagnosis`); absent where the test passes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verdict: Option<String>,
}

fn is_zero(n: &u32) -> bool {
    *n == 0
}

/// A calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFile {
    pub format: String,
    pub version: u32,
    /// How it was obtained (`paper`, `joint`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<String>,
    /// How the calibration weighed each coil, and so how a localization
    /// with it weighs them: `false` is the field noise σ alone, as the
    /// paper's eq. (36) and (38) do; absent, as rig.toml's
    /// `[node] adc_noise_floor` says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adc_noise_floor: Option<bool>,
    #[serde(rename = "sensor")]
    pub sensors: Vec<SensorCalibration>,
    /// The refined calibration poses (joint calibration).
    #[serde(default, rename = "pose", skip_serializing_if = "Vec::is_empty")]
    pub poses: Vec<PoseCalibration>,
    /// The points whose prisms were dropped (joint calibration).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub flagged: Vec<FlaggedCalibrationPoint>,
    /// The covariance of all G (joint calibration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub g_covariance: Option<CovarianceRecord>,
    /// The χ² test of the fit (self and joint calibration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub consistency: Option<ConsistencyRecord>,
    /// The conductors' estimated depths (room.md), in rig.toml's order.
    #[serde(default, rename = "conductor", skip_serializing_if = "Vec::is_empty")]
    pub conductors: Vec<ConductorCalibration>,
    /// The covariance of every room-aware unknown (room-aware calibrations).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub room_covariance: Option<RoomCovarianceRecord>,
    /// The lab the file was made for (absent in files written before it was
    /// recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibrated_for: Option<CalibratedFor>,
}

/// `[calibrated_for]`: the lab a calibration was made for, as its rig.toml
/// described it then: the room's field model and every sensor's surveyed
/// place. A G is only right for the sensor positions and the field model
/// it was fitted with, so a file used with another lab's rig.toml is
/// refused rather than giving poses that are quietly wrong.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibratedFor {
    pub tx_model: TxModelKey,
    pub coil_model: CoilModelKey,
    #[serde(default, rename = "conductor", skip_serializing_if = "Vec::is_empty")]
    pub conductors: Vec<ConductorPlane>,
    #[serde(rename = "sensor")]
    pub sensors: Vec<SensorPlace>,
}

/// A conductor's plane in `[calibrated_for]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConductorPlane {
    pub plane_z_m: f64,
    pub side: Side,
}

/// A sensor's surveyed place in `[calibrated_for]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorPlace {
    pub address: SensorAddress,
    pub position_m: [f64; 3],
    /// `[yaw, pitch, roll]`, as rig.toml's.
    pub rotation_deg: [f64; 3],
}

#[derive(Debug, thiserror::Error)]
pub enum CalibrationFileError {
    #[error("{file}", file = .file.display())]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Invalid(#[from] TomlError),
}

impl CalibrationFile {
    pub fn new(method: &str, sensors: Vec<SensorCalibration>) -> Self {
        Self {
            format: CALIBRATION_FORMAT.into(),
            version: 1,
            method: Some(method.into()),
            adc_noise_floor: None,
            sensors,
            poses: Vec::new(),
            flagged: Vec::new(),
            g_covariance: None,
            consistency: None,
            conductors: Vec::new(),
            room_covariance: None,
            calibrated_for: None,
        }
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    pub fn write(&self, path: &Path) -> Result<(), CalibrationFileError> {
        std::fs::write(path, self.to_toml()).map_err(|source| CalibrationFileError::Io {
            file: path.into(),
            source,
        })
    }

    pub fn read(path: &Path) -> Result<Self, CalibrationFileError> {
        Self::parse(&text_of(path)?, path)
    }

    /// [`Self::read`] for a localization, which needs neither covariance:
    /// the lines of `[g_covariance]` and `[room_covariance]` (and their row
    /// tables) are left blank before the file is parsed, so that every other
    /// line keeps its number in an error. Those tables are then absent.
    pub fn read_without_covariances(path: &Path) -> Result<Self, CalibrationFileError> {
        Self::parse(&without_covariances(&text_of(path)?), path)
    }

    /// Whether the file holds a room-aware calibration's estimates: a
    /// conductor's depth, or a sensor's position or coil offsets.
    pub fn holds_room_estimates(&self) -> bool {
        !self.conductors.is_empty()
            || self
                .sensors
                .iter()
                .any(|s| s.position_m.is_some() || s.coil_offsets_m.is_some())
    }

    pub fn parse(text: &str, path: &Path) -> Result<Self, CalibrationFileError> {
        // Indexed only where an error needs a place: the covariance's ten
        // thousand numbers took as long to index as to read.
        let doc = TomlDocument::lazily(text, path);
        let parsed: CalibrationFile = doc.deserialize()?;
        let invalid =
            |key: &str, message: String| CalibrationFileError::from(doc.error_at(key, message));
        if parsed.format != CALIBRATION_FORMAT {
            return Err(invalid(
                "format",
                format!("{:?} is not {CALIBRATION_FORMAT:?}", parsed.format),
            ));
        }
        if parsed.version != 1 {
            return Err(invalid(
                "version",
                format!("version {} is not supported (expected 1)", parsed.version),
            ));
        }
        let mut seen = std::collections::BTreeMap::new();
        for (i, s) in parsed.sensors.iter().enumerate() {
            if let Some(first) = seen.insert(s.address, i) {
                return Err(invalid(
                    &format!("sensor[{i}].address"),
                    format!(
                        "sensor {} is calibrated twice (also sensor[{first}])",
                        s.address
                    ),
                ));
            }
            if s.g.iter().flatten().flatten().any(|v| !v.is_finite()) {
                return Err(invalid(
                    &format!("sensor[{i}].g"),
                    format!("sensor {}: g has a non-finite entry", s.address),
                ));
            }
            let room_values: [(&str, Vec<f64>); 4] = [
                ("position_m", s.position_m.map_or(vec![], |v| v.to_vec())),
                (
                    "position_sigma_m",
                    s.position_sigma_m.map_or(vec![], |v| v.to_vec()),
                ),
                (
                    "coil_offsets_m",
                    s.coil_offsets_m.map_or(vec![], |v| v.concat()),
                ),
                (
                    "coil_offsets_sigma_m",
                    s.coil_offsets_sigma_m.map_or(vec![], |v| v.concat()),
                ),
            ];
            for (key, values) in room_values {
                if values.iter().any(|v| !v.is_finite()) {
                    return Err(invalid(
                        &format!("sensor[{i}].{key}"),
                        format!("sensor {}: {key} has a non-finite entry", s.address),
                    ));
                }
            }
        }
        for (i, c) in parsed.conductors.iter().enumerate() {
            let values = [c.plane_z_m, c.p_m[0], c.p_m[1]];
            if values.iter().any(|v| !v.is_finite()) || c.p_m[0] < 0.0 {
                return Err(invalid(
                    &format!("conductor[{i}].p_m"),
                    "expected a finite plane and a depth p with Re p >= 0".into(),
                ));
            }
        }
        if let Some(record) = &parsed.g_covariance {
            record.matrix().map_err(|m| invalid("g_covariance", m))?;
            for a in &record.sensors {
                if parsed.sensor(*a).is_none() {
                    return Err(invalid(
                        "g_covariance.sensors",
                        format!("names sensor {a}, which has no [[sensor]] table"),
                    ));
                }
            }
        }
        if let Some(record) = &parsed.room_covariance {
            record.matrix().map_err(|m| invalid("room_covariance", m))?;
            let addresses: Vec<SensorAddress> = parsed.sensors.iter().map(|s| s.address).collect();
            if record.sensors != addresses || record.conductors != parsed.conductors.len() {
                return Err(invalid(
                    "room_covariance.sensors",
                    format!(
                        "names sensors {:?} and {} conductors; the file has sensors {addresses:?} and {} conductors, in that order",
                        record.sensors.iter().map(|a| a.0).collect::<Vec<_>>(),
                        record.conductors,
                        parsed.conductors.len()
                    ),
                ));
            }
        }
        Ok(parsed)
    }

    /// The covariance of every room-aware unknown, when the file has one.
    pub fn room_covariance(&self) -> Option<DMatrix<f64>> {
        // `parse` has checked it.
        self.room_covariance.as_ref().and_then(|r| r.matrix().ok())
    }

    /// The calibration without what a room-aware calibration estimated
    /// (conductors, sensor positions, coil centres): as model.md's point
    /// dipole reads it.
    pub fn without_room(mut self) -> Self {
        self.conductors.clear();
        for s in &mut self.sensors {
            s.position_m = None;
            s.coil_offsets_m = None;
        }
        self
    }

    pub fn sensor(&self, address: SensorAddress) -> Option<&SensorCalibration> {
        self.sensors.iter().find(|s| s.address == address)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use localize::Complex64;

    #[test]
    fn round_trip() {
        let g = CMatrix3::from_fn(|r, c| Complex64::new(r as f64 + 0.5, c as f64 - 0.25));
        let f = CalibrationFile::new(
            "paper",
            vec![SensorCalibration::new(SensorAddress(3), &g, 17.25, 40)],
        );
        let back = CalibrationFile::parse(&f.to_toml(), Path::new("c.toml")).unwrap();
        assert_eq!(back, f);
        assert_eq!(back.sensors[0].g(), g);
    }

    #[test]
    fn duplicate_sensor_is_rejected() {
        let g = CMatrix3::identity();
        let s = SensorCalibration::new(SensorAddress(3), &g, 1.0, 4);
        let f = CalibrationFile::new("paper", vec![s.clone(), s]);
        let err = CalibrationFile::parse(&f.to_toml(), Path::new("c.toml"))
            .unwrap_err()
            .to_string();
        insta::assert_snapshot!(err, @"c.toml:12:1: sensor[1].address: sensor 3 is calibrated twice (also sensor[0])");
    }

    fn one_sensor() -> String {
        let g = CMatrix3::identity();
        CalibrationFile::new(
            "paper",
            vec![SensorCalibration::new(SensorAddress(3), &g, 1.0, 4)],
        )
        .to_toml()
    }

    fn error_of(text: &str) -> String {
        CalibrationFile::parse(text, Path::new("lab/calibration.toml"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_input_names_file_line_and_key() {
        let text = one_sensor();
        let errors = [
            error_of(&text.replacen("mlps-calibration", "mlps-capture", 1)),
            error_of(&text.replacen("version = 1", "version = 2", 1)),
            error_of(&text.replacen("points = 4", "points = -4", 1)),
            error_of(&text.replacen("residual = 1.0", "residual = 1.0\nresidu = 2", 1)),
            error_of(&text.replacen("[1.0, 0.0]", "[nan, 0.0]", 1)),
            error_of(&text.replacen("address = 3", "address = \"3\"", 1)),
        ];
        insta::assert_snapshot!(errors.join("\n"));
    }

    /// A `[room_covariance]` round-trips, and one whose shape is not the
    /// file's sensors and conductors is refused with its key named.
    #[test]
    fn room_covariance_round_trips_and_its_shape_is_checked() {
        let g = CMatrix3::identity();
        let mut f = CalibrationFile::new(
            "joint",
            vec![SensorCalibration::new(SensorAddress(3), &g, 1.0, 4)],
        );
        let m = DMatrix::from_fn(30, 30, |i, j| {
            if i == j {
                1e-6 * (i + 1) as f64
            } else {
                1e-9 * (i + j) as f64
            }
        });
        f.room_covariance = Some(RoomCovarianceRecord::new(vec![SensorAddress(3)], 0, &m));
        let back = CalibrationFile::parse(&f.to_toml(), Path::new("c.toml")).unwrap();
        assert_eq!(back.room_covariance(), Some(m.clone()));
        let mut wrong = f.clone();
        wrong.room_covariance = Some(RoomCovarianceRecord::new(vec![SensorAddress(3)], 1, &m));
        let e = CalibrationFile::parse(&wrong.to_toml(), Path::new("c.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("room_covariance") && e.contains("has 30 rows, expected 32"),
            "{e}"
        );
        let mut other = f;
        other.room_covariance = Some(RoomCovarianceRecord::new(vec![SensorAddress(4)], 0, &m));
        let e = CalibrationFile::parse(&other.to_toml(), Path::new("c.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("room_covariance.sensors") && e.contains("[4]"),
            "{e}"
        );
    }

    /// Without the covariance tables a file reads as with them, less the
    /// tables; an error after them names the line it names in the whole
    /// file.
    #[test]
    fn a_file_reads_without_its_covariances_and_keeps_its_line_numbers() {
        let g = CMatrix3::identity();
        let mut f = CalibrationFile::new(
            "joint",
            vec![SensorCalibration::new(SensorAddress(3), &g, 1.0, 4)],
        );
        let m = DMatrix::from_fn(30, 30, |i, j| if i == j { 1e-6 } else { 0.0 });
        f.room_covariance = Some(RoomCovarianceRecord::new(vec![SensorAddress(3)], 0, &m));
        f.g_covariance = Some(CovarianceRecord::new(
            vec![SensorAddress(3)],
            &DMatrix::identity(18, 18),
        ));
        f.consistency = Some(ConsistencyRecord {
            statistic: 1.0,
            dof: 2.0,
            p_value: 0.5,
            rounds: 0,
            verdict: Some("a verdict\n[g_covariance] inside a string".into()),
        });
        let text = f.to_toml();
        let lean = without_covariances(&text);
        assert_eq!(lean.lines().count(), text.lines().count());
        let back = CalibrationFile::parse(&lean, Path::new("c.toml")).unwrap();
        let mut expected = f.clone();
        expected.g_covariance = None;
        expected.room_covariance = None;
        assert_eq!(back, expected);
        // A bad value after the tables: the same place either way.
        let bad = text.replacen("p_value = 0.5", "p_value = \"half\"", 1);
        let whole = CalibrationFile::parse(&bad, Path::new("c.toml"))
            .unwrap_err()
            .to_string();
        let lean = CalibrationFile::parse(&without_covariances(&bad), Path::new("c.toml"))
            .unwrap_err()
            .to_string();
        assert_eq!(whole, lean);
    }

    /// Read without its index (only an error needs one), a file whose
    /// syntax fails is named as the indexed reading names it.
    #[test]
    fn a_syntax_error_is_named_as_the_indexed_reading_names_it() {
        let text = one_sensor().replacen("points = 4", "points = = 4", 1);
        let path = Path::new("lab/calibration.toml");
        let indexed = TomlDocument::parse(&text, path).unwrap_err().to_string();
        let e = error_of(&text);
        assert_eq!(e, indexed);
        assert!(
            e.starts_with("lab/calibration.toml:") && e.contains("not valid TOML"),
            "{e}"
        );
    }
}
