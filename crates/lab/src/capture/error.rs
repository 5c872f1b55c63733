//! Why a capture (or `rig devices` / `rig configure`) stopped. Every error
//! names the device, and where it applies the node address and the point,
//! so that the operator knows what to fix before `--resume`.

use drivers::geocom::GeoComError;
use drivers::port::PortError;
use drivers::positioner::PositionerError;
use drivers::scpi::TxBoardError;
use drivers::sensornet::SensorNetError;
use drivers::transport::{ReplayError, TransportError};
use localize::capture::CaptureKind;
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error(transparent)]
    SensorNet(#[from] SensorNetError),
    #[error(transparent)]
    TxBoard(#[from] TxBoardError),
    #[error(transparent)]
    GeoCom(#[from] GeoComError),
    #[error(transparent)]
    Positioner(#[from] PositionerError),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Port(#[from] PortError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error(transparent)]
    File(#[from] localize::capture::CaptureError),

    #[error("{path}", path = .path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },

    /// A problem with rig.toml or the command line for capturing.
    #[error("{0}")]
    Setup(String),

    #[error("{device}: the port vanished and did not come back within {grace_s} s ({last})")]
    PortLost {
        device: String,
        grace_s: f64,
        last: String,
    },

    #[error(
        "{device}: a replayed session cannot reconnect: the recording has no second connection"
    )]
    ReplayReopen { device: String },

    #[error(
        "{device}: node {address}: {setting} is {got} after setting it to {wanted} (read back)"
    )]
    SettingMismatch {
        device: String,
        address: u8,
        setting: &'static str,
        wanted: String,
        got: String,
    },

    #[error(
        "{kind} point k={k}: {device}: node {address} gave no result: {reason}; \
         nothing of point {k} was written (rig.toml [capture] allow_missing_sensors = true \
         writes such a point marked instead)"
    )]
    MissingSensor {
        kind: CaptureKind,
        k: u32,
        device: String,
        address: u8,
        reason: String,
    },

    #[error("{kind} point k={k}: {device}: {message}")]
    TxFault {
        kind: CaptureKind,
        k: u32,
        device: String,
        message: String,
    },

    #[error("{kind} point k={k}: {device}: prism {prism} not found: {reason}")]
    PrismNotFound {
        kind: CaptureKind,
        k: u32,
        device: String,
        prism: usize,
        reason: String,
    },

    #[error(
        "{kind} point k={k}: {device}: the prisms {prisms:?} do not fit the TX's prism offsets: {reason}"
    )]
    BadPrisms {
        kind: CaptureKind,
        k: u32,
        device: String,
        prisms: [[f64; 3]; 3],
        reason: String,
    },

    /// Any other device error, with the point it happened at.
    #[error("{kind} point k={k}")]
    AtPoint {
        kind: CaptureKind,
        k: u32,
        #[source]
        source: Box<CaptureError>,
    },

    #[error("{path}: cannot resume: {reason}", path = .path.display())]
    Resume { path: PathBuf, reason: String },

    /// A track's capture file exists: a track never writes over one.
    #[error("{path} exists: a track does not write over a capture (move it away, or name another file)", path = .path.display())]
    Exists { path: PathBuf },

    #[error("stopped by the operator")]
    Interrupted,
}

impl CaptureError {
    /// Wraps an error with the point it happened at, unless it names one.
    pub fn at_point(self, kind: CaptureKind, k: u32) -> CaptureError {
        match self {
            e @ (CaptureError::MissingSensor { .. }
            | CaptureError::TxFault { .. }
            | CaptureError::PrismNotFound { .. }
            | CaptureError::BadPrisms { .. }
            | CaptureError::AtPoint { .. }
            | CaptureError::Interrupted) => e,
            e => CaptureError::AtPoint {
                kind,
                k,
                source: Box::new(e),
            },
        }
    }
}
