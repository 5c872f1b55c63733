//! Captures, the JSON Lines files of model.md ("Data files"): a header line
//! that names the sensors, then one line per measurement point with each
//! sensor's coil voltages `V_RX` and, where a tachymeter measured it, the
//! reference pose and the prism coordinates it was fitted from.
//!
//! Readers accept a torn last line (power lost mid-write) with a warning that
//! names it, and reject damage anywhere else with an error naming the line.

use crate::{CVector3, Complex64, Pose, SensorAddress};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

/// The `format` of a capture header.
pub const CAPTURE_FORMAT: &str = "mlps-capture";
/// The `version` this crate reads and writes.
pub const CAPTURE_VERSION: u32 = 1;

pub use vocab::{CaptureKind, SignalPath};

/// A sensor as the capture header names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeaderSensor {
    pub address: SensorAddress,
    pub position_m: [f64; 3],
    pub rotation_deg: [f64; 3],
}

/// Line 1 of a capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureHeader {
    pub format: String,
    pub version: u32,
    pub kind: CaptureKind,
    pub frequency_hz: f64,
    pub sensors: Vec<HeaderSensor>,
    /// Keys a newer writer added; kept so that a rewrite loses nothing.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl CaptureHeader {
    pub fn new(kind: CaptureKind, frequency_hz: f64, sensors: Vec<HeaderSensor>) -> Self {
        Self {
            format: CAPTURE_FORMAT.to_owned(),
            version: CAPTURE_VERSION,
            kind,
            frequency_hz,
            sensors,
            extra: serde_json::Map::new(),
        }
    }
}

/// The tachymeter's reference pose of a point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    pub position_m: [f64; 3],
    pub elevation_rad: f64,
    pub azimuth_rad: f64,
    /// The three measured prism coordinates the pose was fitted from.
    pub prisms_m: [[f64; 3]; 3],
}

impl Reference {
    pub fn pose(&self) -> Pose {
        Pose::from_angles(
            Vector3::from(self.position_m),
            self.elevation_rad,
            self.azimuth_rad,
        )
    }
}

/// One sensor's reading at one point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorReading {
    pub address: SensorAddress,
    /// `V_RX` per coil as `[re, im]`, volts: the node's value divided by the
    /// configured complex path gain.
    pub v_rx: [[f64; 2]; 3],
    pub path: [SignalPath; 3],
    pub saturated: [bool; 3],
}

impl SensorReading {
    pub fn v_rx(&self) -> CVector3 {
        CVector3::from_fn(|i, _| Complex64::new(self.v_rx[i][0], self.v_rx[i][1]))
    }

    pub fn any_saturated(&self) -> bool {
        self.saturated.iter().any(|&s| s)
    }
}

/// One measurement point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureRecord {
    pub k: u32,
    pub reference: Option<Reference>,
    pub sensors: Vec<SensorReading>,
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// The record key holding the other labelling of the prisms where the
/// prism mount's symmetry leaves it open (three identical prisms in an
/// equilateral triangle fit a measurement two ways).
pub const MIRROR_KEY: &str = "prisms_mirror_m";

impl CaptureRecord {
    pub fn reading(&self, address: SensorAddress) -> Option<&SensorReading> {
        self.sensors.iter().find(|s| s.address == address)
    }

    /// The other labelling of this point's prisms, where it is open.
    pub fn mirror_prisms_m(&self) -> Option<[[f64; 3]; 3]> {
        self.extra
            .get(MIRROR_KEY)
            .and_then(|v| serde_json::from_value(v.clone()).ok())
    }

    /// Takes `other` as the point's reference and keeps the labelling it
    /// replaces as the open one.
    pub fn swap_labelling(&mut self, other: Reference) {
        if let Some(current) = self.reference.replace(other) {
            self.extra
                .insert(MIRROR_KEY.into(), serde_json::json!(current.prisms_m));
        }
    }
}

/// A whole capture in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    pub header: CaptureHeader,
    pub records: Vec<CaptureRecord>,
}

/// Something a reader noticed and accepted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CaptureWarning {
    /// The last line has no line end and does not parse: a write cut short.
    TornLastLine { file: PathBuf, line: usize },
}

impl std::fmt::Display for CaptureWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::TornLastLine { file, line } => {
                write!(
                    f,
                    "{}:{}: the last line is incomplete (a write cut short?) and was ignored",
                    file.display(),
                    line
                )
            }
        }
    }
}

/// Why a capture could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("{file}", file = .file.display())]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}: the file is empty; a capture starts with a header line", file = .file.display())]
    Empty { file: PathBuf },
    #[error("{file}:{line}: {message}", file = .file.display())]
    Line {
        file: PathBuf,
        line: usize,
        message: String,
    },
}

impl CaptureError {
    /// The I/O error of `file`, for `map_err`.
    pub(crate) fn io(file: &Path) -> impl Fn(std::io::Error) -> Self + Copy + '_ {
        |source| Self::Io {
            file: file.to_owned(),
            source,
        }
    }
}

impl Capture {
    /// Read a capture file, returning it with what was accepted but noticed.
    pub fn read(path: &Path) -> Result<(Capture, Vec<CaptureWarning>), CaptureError> {
        let file = File::open(path).map_err(CaptureError::io(path))?;
        Self::from_reader(BufReader::new(file), path)
    }

    /// Parse a capture from any reader; `name` is used in messages.
    pub fn from_reader<R: BufRead>(
        mut reader: R,
        name: &Path,
    ) -> Result<(Capture, Vec<CaptureWarning>), CaptureError> {
        let io = CaptureError::io(name);
        let line_err = |line: usize, message: String| CaptureError::Line {
            file: name.to_owned(),
            line,
            message,
        };
        let mut lines: Vec<(String, bool)> = Vec::new();
        loop {
            let mut buf = Vec::new();
            let n = reader.read_until(b'\n', &mut buf).map_err(io)?;
            if n == 0 {
                break;
            }
            let terminated = buf.last() == Some(&b'\n');
            if terminated {
                buf.pop();
                if buf.last() == Some(&b'\r') {
                    buf.pop();
                }
            }
            let text = String::from_utf8(buf)
                .map_err(|_| line_err(lines.len() + 1, "not valid UTF-8".into()))?;
            lines.push((text, terminated));
        }
        if lines.is_empty() {
            return Err(CaptureError::Empty {
                file: name.to_owned(),
            });
        }
        let mut warnings = Vec::new();
        let last = lines.len();
        let header: CaptureHeader = serde_json::from_str(&lines[0].0)
            .map_err(|e| line_err(1, format!("bad capture header: {e}")))?;
        if header.format != CAPTURE_FORMAT {
            return Err(line_err(
                1,
                format!("format is {:?}, expected {CAPTURE_FORMAT:?}", header.format),
            ));
        }
        if header.version != CAPTURE_VERSION {
            return Err(line_err(
                1,
                format!(
                    "version {} is not supported (this reader knows {CAPTURE_VERSION})",
                    header.version
                ),
            ));
        }
        let mut seen = std::collections::BTreeSet::new();
        for (a, s) in header.sensors.iter().enumerate() {
            if !seen.insert(s.address) {
                return Err(line_err(
                    1,
                    format!(
                        "sensor address {} is listed twice (entries {} and another)",
                        s.address,
                        a + 1
                    ),
                ));
            }
        }
        let mut records = Vec::with_capacity(lines.len().saturating_sub(1));
        for (i, (text, terminated)) in lines.iter().enumerate().skip(1) {
            let line_no = i + 1;
            if text.trim().is_empty() {
                if line_no == last {
                    continue;
                }
                return Err(line_err(line_no, "empty line inside the capture".into()));
            }
            match parse_record(text.as_bytes()) {
                Ok(record) => {
                    validate_record(&record, &header).map_err(|m| line_err(line_no, m))?;
                    records.push(record);
                }
                Err(e) if line_no == last && !terminated => {
                    let _ = e;
                    warnings.push(CaptureWarning::TornLastLine {
                        file: name.to_owned(),
                        line: line_no,
                    });
                }
                Err(e) => return Err(line_err(line_no, format!("bad record: {e}"))),
            }
        }
        Ok((Capture { header, records }, warnings))
    }
}

/// A record line that holds only the keys of this version, parsed without
/// the buffering of every value that `#[serde(flatten)]` costs; most lines
/// are like this.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PlainRecord {
    k: u32,
    reference: Option<Reference>,
    sensors: Vec<SensorReading>,
}

/// One record line: the written form read quickly where it is one
/// (`crate::record_line`), else the plain form, else the full one
/// (keys of a newer writer kept in `extra`), whose error is the one
/// reported, so a bad line reads the same either way.
pub(crate) fn parse_record(line: &[u8]) -> Result<CaptureRecord, serde_json::Error> {
    if let Some(record) = crate::record_line::parse(line) {
        return Ok(record);
    }
    match serde_json::from_slice::<PlainRecord>(line) {
        Ok(PlainRecord {
            k,
            reference,
            sensors,
        }) => Ok(CaptureRecord {
            k,
            reference,
            sensors,
            extra: serde_json::Map::new(),
        }),
        Err(_) => serde_json::from_slice::<CaptureRecord>(line),
    }
}

pub(crate) fn validate_record(
    record: &CaptureRecord,
    header: &CaptureHeader,
) -> Result<(), String> {
    let mut seen = std::collections::BTreeSet::new();
    for s in &record.sensors {
        if !header.sensors.iter().any(|h| h.address == s.address) {
            return Err(format!(
                "point k={}: sensor {} is not in the header",
                record.k, s.address
            ));
        }
        if !seen.insert(s.address) {
            return Err(format!(
                "point k={}: sensor {} appears twice",
                record.k, s.address
            ));
        }
        if s.v_rx.iter().flatten().any(|v| !v.is_finite()) {
            return Err(format!(
                "point k={}: sensor {} has a non-finite v_rx",
                record.k, s.address
            ));
        }
    }
    if let Some(r) = &record.reference {
        let finite = r
            .position_m
            .iter()
            .chain(r.prisms_m.iter().flatten())
            .all(|v| v.is_finite())
            && r.elevation_rad.is_finite()
            && r.azimuth_rad.is_finite();
        if !finite {
            return Err(format!(
                "point k={}: the reference has a non-finite value",
                record.k
            ));
        }
    }
    Ok(())
}

/// Appends records to a capture, each written, flushed and synced to disk
/// when it is taken, so that a power loss costs at most the record in flight.
#[derive(Debug)]
pub struct CaptureWriter {
    file: File,
    path: PathBuf,
}

impl CaptureWriter {
    /// Create a new capture and write its header.
    pub fn create(path: &Path, header: &CaptureHeader) -> Result<Self, CaptureError> {
        let io = CaptureError::io(path);
        let file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)
            .map_err(io)?;
        let mut w = Self {
            file,
            path: path.to_owned(),
        };
        w.write_line(&serde_json::to_string(header).map_err(|e| io(std::io::Error::other(e)))?)?;
        Ok(w)
    }

    /// Open an existing capture for appending. A torn last line is cut off
    /// first so that the next record starts on a line of its own.
    pub fn append(path: &Path, valid_len_bytes: u64) -> Result<Self, CaptureError> {
        let io = CaptureError::io(path);
        let file = OpenOptions::new().write(true).open(path).map_err(io)?;
        file.set_len(valid_len_bytes).map_err(io)?;
        let mut file = file;
        std::io::Seek::seek(&mut file, std::io::SeekFrom::End(0)).map_err(io)?;
        Ok(Self {
            file,
            path: path.to_owned(),
        })
    }

    pub fn write_record(&mut self, record: &CaptureRecord) -> Result<(), CaptureError> {
        let text = serde_json::to_string(record)
            .map_err(|e| CaptureError::io(&self.path)(std::io::Error::other(e)))?;
        self.write_line(&text)
    }

    fn write_line(&mut self, text: &str) -> Result<(), CaptureError> {
        let io = CaptureError::io(&self.path);
        let mut line = String::with_capacity(text.len() + 1);
        line.push_str(text);
        line.push('\n');
        // One write of the whole line, then a sync: a record is on disk whole
        // or torn at the end, never interleaved.
        self.file.write_all(line.as_bytes()).map_err(io)?;
        self.file.flush().map_err(io)?;
        self.file.sync_data().map_err(io)?;
        Ok(())
    }
}

/// Write a whole capture (header and records) at once.
pub fn write_capture(path: &Path, capture: &Capture) -> Result<(), CaptureError> {
    let mut w = CaptureWriter::create(path, &capture.header)?;
    for r in &capture.records {
        w.write_record(r)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Capture {
        let header = CaptureHeader::new(
            CaptureKind::Calibration,
            125e3,
            vec![HeaderSensor {
                address: SensorAddress(1),
                position_m: [0.3, 0.3, 0.3],
                rotation_deg: [45.0, 0.0, 0.0],
            }],
        );
        let record = CaptureRecord {
            k: 0,
            reference: None,
            sensors: vec![SensorReading {
                address: SensorAddress(1),
                v_rx: [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]],
                path: [SignalPath::Amp, SignalPath::At, SignalPath::Amp],
                saturated: [false; 3],
            }],
            extra: Default::default(),
        };
        Capture {
            header,
            records: vec![record],
        }
    }

    fn text(c: &Capture) -> String {
        let mut s = serde_json::to_string(&c.header).unwrap();
        for r in &c.records {
            s.push('\n');
            s.push_str(&serde_json::to_string(r).unwrap());
        }
        s.push('\n');
        s
    }

    #[test]
    fn round_trip() {
        let c = sample();
        let (back, w) = Capture::from_reader(text(&c).as_bytes(), Path::new("x.jsonl")).unwrap();
        assert!(w.is_empty());
        assert_eq!(back, c);
    }

    #[test]
    fn torn_last_line_is_a_warning() {
        let mut t = text(&sample());
        t.push_str("{\"k\":1,\"refer");
        let (back, w) = Capture::from_reader(t.as_bytes(), Path::new("x.jsonl")).unwrap();
        assert_eq!(back.records.len(), 1);
        assert_eq!(
            w,
            vec![CaptureWarning::TornLastLine {
                file: "x.jsonl".into(),
                line: 3
            }]
        );
    }

    #[test]
    fn damage_inside_is_an_error_naming_the_line() {
        let c = sample();
        let mut t = text(&c);
        t.push_str("garbage\n");
        t.push_str(&serde_json::to_string(&c.records[0]).unwrap());
        t.push('\n');
        let err = Capture::from_reader(t.as_bytes(), Path::new("x.jsonl"))
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("x.jsonl:3:"), "{err}");
    }

    #[test]
    fn unknown_sensor_is_an_error() {
        let mut c = sample();
        c.records[0].sensors[0].address = SensorAddress(9);
        let err = Capture::from_reader(text(&c).as_bytes(), Path::new("x.jsonl"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("sensor 9 is not in the header"), "{err}");
    }
}
