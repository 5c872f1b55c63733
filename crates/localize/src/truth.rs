//! Truth files (model.md, "Data files"): what the virtual lab knows and a
//! capture from real devices never does. `g·v_rx = (H + w)·e^{jα}` for the
//! `g` of each sensor and the `alpha_rad` of each point.

use crate::capture::CaptureKind;
use crate::{CMatrix3, Complex64, Pose};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub const TRUTH_FORMAT: &str = "mlps-truth";

/// A complex 3×3 matrix as rows of `[re, im]`.
pub type ComplexRows = [[[f64; 2]; 3]; 3];

pub fn matrix_to_rows(m: &CMatrix3) -> ComplexRows {
    std::array::from_fn(|r| std::array::from_fn(|c| [m[(r, c)].re, m[(r, c)].im]))
}

pub fn rows_to_matrix(rows: &ComplexRows) -> CMatrix3 {
    CMatrix3::from_fn(|r, c| Complex64::new(rows[r][c][0], rows[r][c][1]))
}

/// The true pose and phases of one point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthPoint {
    pub k: u32,
    pub position_m: [f64; 3],
    pub elevation_rad: f64,
    pub azimuth_rad: f64,
    pub roll_rad: f64,
    pub alpha_rad: BTreeMap<String, f64>,
}

impl TruthPoint {
    pub fn pose(&self) -> Pose {
        Pose::from_angles(
            Vector3::from(self.position_m),
            self.elevation_rad,
            self.azimuth_rad,
        )
    }
}

/// A truth file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub format: String,
    pub version: u32,
    pub kind: CaptureKind,
    pub sigma_h_a_per_m: f64,
    pub moment_am2: f64,
    /// G of each sensor, keyed by its address in decimal.
    pub g: BTreeMap<String, ComplexRows>,
    pub points: Vec<TruthPoint>,
}

#[derive(Debug, thiserror::Error)]
pub enum TruthError {
    #[error("{file}", file = .file.display())]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}", file = .file.display())]
    Json {
        file: PathBuf,
        source: serde_json::Error,
    },
    #[error("{file}: format is {found:?}, expected {TRUTH_FORMAT:?}", file = .file.display())]
    Format { file: PathBuf, found: String },
}

impl Truth {
    pub fn new(kind: CaptureKind, sigma_h_a_per_m: f64, moment_am2: f64) -> Self {
        Self {
            format: TRUTH_FORMAT.into(),
            version: 1,
            kind,
            sigma_h_a_per_m,
            moment_am2,
            g: BTreeMap::new(),
            points: Vec::new(),
        }
    }

    pub fn read(path: &Path) -> Result<Self, TruthError> {
        let text = std::fs::read_to_string(path).map_err(|source| TruthError::Io {
            file: path.into(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parse a truth file's text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, TruthError> {
        let t: Truth = serde_json::from_str(text).map_err(|source| TruthError::Json {
            file: path.into(),
            source,
        })?;
        if t.format != TRUTH_FORMAT {
            return Err(TruthError::Format {
                file: path.into(),
                found: t.format,
            });
        }
        Ok(t)
    }

    /// Write atomically (temporary file, then rename), so that a reader
    /// never sees half a file while the virtual lab keeps it current.
    pub fn write(&self, path: &Path) -> Result<(), TruthError> {
        let io = |source| TruthError::Io {
            file: path.into(),
            source,
        };
        let text = serde_json::to_string_pretty(self).map_err(|source| TruthError::Json {
            file: path.into(),
            source,
        })?;
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, text).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    pub fn point(&self, k: u32) -> Option<&TruthPoint> {
        self.points.iter().find(|p| p.k == k)
    }
}
