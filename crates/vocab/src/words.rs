//! The shared value types: node address, signal path, path mode, capture
//! kind, and the room's keys (room.md: the TX and coil models, a
//! conductor's side). Their spelling in files (serde, `as_str`) is the one of model.md's
//! data files and of rig.toml; the wire codes of the sensor network belong
//! to its codec in `drivers::sensornet`.

use serde::{Deserialize, Serialize};
use std::fmt;

/// The coding-switch address of a sensor node (1 to 254; 0 is the gateway,
/// 255 a broadcast).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct SensorAddress(pub u8);

impl From<u8> for SensorAddress {
    fn from(address: u8) -> Self {
        SensorAddress(address)
    }
}

impl From<SensorAddress> for u8 {
    fn from(address: SensorAddress) -> Self {
        address.0
    }
}

impl fmt::Display for SensorAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// The signal path a coil was read through (Section V).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SignalPath {
    /// The amplifier, gain 10.
    Amp,
    /// The divider, gain 0.1.
    At,
}

impl SignalPath {
    /// The name in capture files.
    pub fn as_str(self) -> &'static str {
        match self {
            SignalPath::Amp => "amp",
            SignalPath::At => "at",
        }
    }
}

/// How a node chooses the signal path of each coil.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PathMode {
    /// A trial acquisition picks amp or at per coil by the MUX threshold
    /// (the node's normal operation).
    #[default]
    Auto,
    /// Every coil through the amplifier.
    Amp,
    /// Every coil through the divider.
    At,
}

impl PathMode {
    /// The name in rig.toml and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            PathMode::Auto => "auto",
            PathMode::Amp => "amp",
            PathMode::At => "at",
        }
    }
}

/// What a capture was taken for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CaptureKind {
    Calibration,
    Trajectory,
}

impl CaptureKind {
    /// The name in capture headers.
    pub fn as_str(self) -> &'static str {
        match self {
            CaptureKind::Calibration => "calibration",
            CaptureKind::Trajectory => "trajectory",
        }
    }
}

/// These words display as they are spelled in files.
macro_rules! display_as_str {
    ($($t:ty),*) => {$(
        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }
    )*};
}

display_as_str!(SignalPath, PathMode, CaptureKind);

/// `[tx] model` of a scenario and of rig.toml.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TxModelKey {
    /// model.md's point dipole.
    #[default]
    Dipole,
    /// A loop of the TX coil's radius (room.md, effect 1).
    Loop,
}

/// `[node] coil_model` of a scenario and of rig.toml.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CoilModelKey {
    /// The field at the coil's centre (model.md).
    #[default]
    Point,
    /// Discs of the coil's radius (room.md, effect 2).
    Loop,
}

/// Which side of its plane a conducting half-space fills (`side` of a
/// `[[conductor]]`, room.md effect 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Below,
    Above,
}

impl Side {
    /// `"below"` or `"above"`, as the files write it.
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Below => "below",
            Side::Above => "above",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_spelling_is_the_display() {
        for p in [SignalPath::Amp, SignalPath::At] {
            assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{p}\""));
        }
        for m in [PathMode::Auto, PathMode::Amp, PathMode::At] {
            assert_eq!(serde_json::to_string(&m).unwrap(), format!("\"{m}\""));
        }
        for k in [CaptureKind::Calibration, CaptureKind::Trajectory] {
            assert_eq!(serde_json::to_string(&k).unwrap(), format!("\"{k}\""));
        }
        assert_eq!(serde_json::to_string(&SensorAddress(7)).unwrap(), "7");
        for s in [Side::Below, Side::Above] {
            assert_eq!(
                serde_json::to_string(&s).unwrap(),
                format!("\"{}\"", s.as_str())
            );
        }
    }
}
