//! Sensor-network messages: the typed meaning of a frame's type byte and
//! payload, for both directions (host requests, node replies).
//!
//! Decoding validates every value at the boundary: a float that is not
//! finite, a threshold outside 0..=1, a DFT length outside the allowed set,
//! a path byte that is neither amp nor at, a flag that is neither 0 nor 1, an
//! ADC code outside 12 bits, a wrong payload length: each is a
//! [`DecodeError`], never a value. A node answers a request it cannot decode
//! with [`Reply::Error`] carrying [`DecodeError::node_code`].

use std::fmt;

use super::frame::{Frame, FrameError};
pub use vocab::{PathMode, SensorAddress, SignalPath};

/// Message type bytes. Requests have the high bit clear, replies set.
pub mod kind {
    pub const IDENTIFY: u8 = 0x01;
    pub const GET_STATUS: u8 = 0x02;
    pub const GET_MUX_THRESHOLD: u8 = 0x03;
    pub const SET_MUX_THRESHOLD: u8 = 0x04;
    pub const GET_DFT_LENGTH: u8 = 0x05;
    pub const SET_DFT_LENGTH: u8 = 0x06;
    pub const GET_PATH_MODE: u8 = 0x07;
    pub const SET_PATH_MODE: u8 = 0x08;
    pub const TRIGGER: u8 = 0x10;
    pub const READ_RESULT: u8 = 0x11;
    pub const READ_RAW: u8 = 0x12;

    pub const IDENTITY: u8 = 0x81;
    pub const STATUS: u8 = 0x82;
    pub const MUX_THRESHOLD: u8 = 0x83;
    pub const DFT_LENGTH: u8 = 0x85;
    pub const PATH_MODE: u8 = 0x87;
    pub const TRIGGERED: u8 = 0x90;
    pub const RESULT: u8 = 0x91;
    pub const NOT_READY: u8 = 0x92;
    pub const RAW: u8 = 0x93;
    pub const ERROR: u8 = 0xff;
}

/// The most raw samples one reply carries (200 bytes of payload).
pub const MAX_RAW_SAMPLES: u8 = 100;
/// The longest firmware string of an identity reply.
pub(crate) const MAX_FIRMWARE_LEN: usize = 64;
/// The largest magnitude of a 12-bit two's-complement ADC code.
pub const ADC_PEAK_MAX: u16 = 2048;
/// The value of [`Status::last_point`] on the wire when the node has not
/// sampled since it booted.
pub const NO_POINT: u32 = u32::MAX;

/// The DFT lengths a node supports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DftLength {
    N1024,
    N2048,
    N4096,
    N8192,
}

impl DftLength {
    pub const ALL: [DftLength; 4] = [
        DftLength::N1024,
        DftLength::N2048,
        DftLength::N4096,
        DftLength::N8192,
    ];

    pub fn samples(self) -> u16 {
        match self {
            DftLength::N1024 => 1024,
            DftLength::N2048 => 2048,
            DftLength::N4096 => 4096,
            DftLength::N8192 => 8192,
        }
    }

    /// The length for a sample count, if it is one of the allowed four.
    pub fn from_samples(n: u32) -> Option<DftLength> {
        DftLength::ALL
            .into_iter()
            .find(|d| u32::from(d.samples()) == n)
    }
}

impl fmt::Display for DftLength {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.samples())
    }
}

// The wire codes of the shared path words: a mode byte is 0 auto, 1 amp,
// 2 at; a path byte 1 amp, 2 at (auto is a mode, never a path).
fn mode_code(mode: PathMode) -> u8 {
    match mode {
        PathMode::Auto => 0,
        PathMode::Amp => 1,
        PathMode::At => 2,
    }
}

fn path_code(path: SignalPath) -> u8 {
    match path {
        SignalPath::Amp => 1,
        SignalPath::At => 2,
    }
}

/// One of the three receive coils of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Coil {
    X,
    Y,
    Z,
}

impl Coil {
    pub const ALL: [Coil; 3] = [Coil::X, Coil::Y, Coil::Z];
    pub fn index(self) -> usize {
        match self {
            Coil::X => 0,
            Coil::Y => 1,
            Coil::Z => 2,
        }
    }
    pub fn from_index(i: u8) -> Option<Coil> {
        Coil::ALL.get(usize::from(i)).copied()
    }
}

/// Error codes of [`Reply::Error`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NodeErrorCode {
    /// The message type is not a request this node knows.
    UnknownCommand,
    /// The payload has the wrong length for the message type.
    BadLength,
    /// A value is outside its allowed set or range.
    OutOfRange,
    /// The node never sampled the point asked for (it missed the trigger,
    /// or rebooted since): trigger it again.
    NeverSampled,
    /// No acquisition has been made since boot, so no raw samples exist.
    NoSamples,
    /// The node is busy and cannot act on the request now.
    Busy,
    /// A code this driver does not know.
    Other(u8),
}

/// The codes this driver knows, with their numbers and texts.
const NODE_ERRORS: [(NodeErrorCode, u8, &str); 6] = [
    (NodeErrorCode::UnknownCommand, 1, "unknown command"),
    (NodeErrorCode::BadLength, 2, "bad payload length"),
    (NodeErrorCode::OutOfRange, 3, "value out of range"),
    (NodeErrorCode::NeverSampled, 4, "point never sampled"),
    (NodeErrorCode::NoSamples, 5, "no samples since boot"),
    (NodeErrorCode::Busy, 6, "busy"),
];

impl NodeErrorCode {
    pub fn code(self) -> u8 {
        match self {
            NodeErrorCode::Other(c) => c,
            known => NODE_ERRORS.iter().find(|e| e.0 == known).map_or(0, |e| e.1),
        }
    }
    pub fn from_code(code: u8) -> NodeErrorCode {
        NODE_ERRORS
            .iter()
            .find(|e| e.1 == code)
            .map_or(NodeErrorCode::Other(code), |e| e.0)
    }
}

impl fmt::Display for NodeErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match NODE_ERRORS.iter().find(|e| e.0 == *self) {
            Some((_, code, text)) => write!(f, "{text} ({code})"),
            None => write!(f, "error code {}", self.code()),
        }
    }
}

/// A host-to-node request.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    Identify,
    GetStatus,
    GetMuxThreshold,
    /// Fraction of ADC full scale, 0..=1.
    SetMuxThreshold(f32),
    GetDftLength,
    SetDftLength(DftLength),
    GetPathMode,
    SetPathMode(PathMode),
    /// Sample for point `point`. Broadcast: no node replies. Unicast: the
    /// node answers [`Reply::Triggered`]. A node that already holds or is
    /// taking `point` does not sample again, so repeating a trigger is safe.
    Trigger {
        point: u32,
    },
    ReadResult {
        point: u32,
    },
    /// Raw ADC codes of one coil of the latest acquisition.
    ReadRaw {
        coil: Coil,
        offset: u16,
        count: u8,
    },
}

/// Identity of a node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    pub address: u8,
    pub firmware: String,
}

/// Health of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Status {
    /// Milliseconds since boot (wraps after 49 days); a drop means the node
    /// rebooted and its settings are back to defaults.
    pub uptime_ms: u32,
    /// The latest point sampled since boot, if any.
    pub last_point: Option<u32>,
}

/// One coil's share of a point result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoilResult {
    /// Real part of the phasor at the ADC input, V.
    pub re: f32,
    /// Imaginary part of the phasor at the ADC input, V.
    pub im: f32,
    pub path: SignalPath,
    /// The samples clipped: the value must not be used.
    pub saturated: bool,
    /// Largest |ADC code| of the acquisition, 0..=2048.
    pub peak: u16,
}

/// The result of one point at one node.
#[derive(Debug, Clone, PartialEq)]
pub struct PointResult {
    pub point: u32,
    pub dft_length: DftLength,
    /// x, y, z.
    pub coils: [CoilResult; 3],
}

/// A chunk of raw samples.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawChunk {
    /// The point of the acquisition the samples come from.
    pub point: u32,
    pub coil: Coil,
    pub path: SignalPath,
    /// Index of the first sample in this chunk.
    pub offset: u16,
    /// Samples in the whole acquisition (its DFT length).
    pub total: DftLength,
    /// 12-bit two's-complement ADC codes, -2048..=2047.
    pub samples: Vec<i16>,
}

/// A node-to-host reply.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    Identity(Identity),
    Status(Status),
    /// The threshold in force (after a set: the value applied).
    MuxThreshold(f32),
    DftLength(DftLength),
    PathMode(PathMode),
    /// Acknowledges a unicast trigger.
    Triggered {
        point: u32,
    },
    Result(PointResult),
    /// The node is still acquiring or computing `point`.
    NotReady {
        point: u32,
    },
    Raw(RawChunk),
    /// The request failed; `request` is its message type.
    Error {
        request: u8,
        code: NodeErrorCode,
    },
}

/// Why a payload is not a valid message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("unknown message type 0x{0:02x}")]
    UnknownType(u8),
    #[error("{message}: payload of {got} bytes, expected {expected}")]
    Length {
        message: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{field} is not finite ({value})")]
    NonFinite { field: &'static str, value: f32 },
    #[error("{field} = {value} is out of range ({allowed})")]
    OutOfRange {
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("{field} is not valid text")]
    BadText { field: &'static str },
}

impl DecodeError {
    /// The error code a node answers an undecodable request with.
    pub fn node_code(&self) -> NodeErrorCode {
        match self {
            DecodeError::UnknownType(_) => NodeErrorCode::UnknownCommand,
            DecodeError::Length { .. } => NodeErrorCode::BadLength,
            _ => NodeErrorCode::OutOfRange,
        }
    }
}

/// A cursor over a payload that checks lengths, so decoding cannot index
/// out of bounds whatever the bytes are.
struct Reader<'a> {
    message: &'static str,
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(message: &'static str, bytes: &'a [u8], expected: usize) -> Result<Self, DecodeError> {
        if bytes.len() != expected {
            return Err(DecodeError::Length {
                message,
                expected,
                got: bytes.len(),
            });
        }
        Ok(Reader {
            message,
            bytes,
            at: 0,
        })
    }

    /// For variable-length payloads: at least `min` bytes (the first `min`
    /// are checked as a fixed-length payload, the reader gets them all).
    fn at_least(message: &'static str, bytes: &'a [u8], min: usize) -> Result<Self, DecodeError> {
        Reader::new(message, &bytes[..min.min(bytes.len())], min).map(|r| Reader { bytes, ..r })
    }

    fn take<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let end = self.at + N;
        let slice = self.bytes.get(self.at..end).ok_or(DecodeError::Length {
            message: self.message,
            expected: end,
            got: self.bytes.len(),
        })?;
        let mut out = [0u8; N];
        out.copy_from_slice(slice);
        self.at = end;
        Ok(out)
    }
    fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.take::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.take()?))
    }
    fn i16(&mut self) -> Result<i16, DecodeError> {
        Ok(i16::from_le_bytes(self.take()?))
    }
    fn u32(&mut self) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.take()?))
    }
    fn finite_f32(&mut self, field: &'static str) -> Result<f32, DecodeError> {
        let v = f32::from_le_bytes(self.take()?);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(DecodeError::NonFinite { field, value: v })
        }
    }
    fn rest(&self) -> &'a [u8] {
        &self.bytes[self.at.min(self.bytes.len())..]
    }
}

fn threshold(v: f32) -> Result<f32, DecodeError> {
    if !v.is_finite() {
        return Err(DecodeError::NonFinite {
            field: "mux threshold",
            value: v,
        });
    }
    if !(0.0..=1.0).contains(&v) {
        return Err(DecodeError::OutOfRange {
            field: "mux threshold",
            value: v.to_string(),
            allowed: "0..=1 of full scale",
        });
    }
    Ok(v)
}

fn dft_length(n: u16) -> Result<DftLength, DecodeError> {
    DftLength::from_samples(u32::from(n)).ok_or(DecodeError::OutOfRange {
        field: "DFT length",
        value: n.to_string(),
        allowed: "1024, 2048, 4096 or 8192",
    })
}

// Decoding inverts the codes above.
fn path_mode(code: u8) -> Result<PathMode, DecodeError> {
    [PathMode::Auto, PathMode::Amp, PathMode::At]
        .into_iter()
        .find(|m| mode_code(*m) == code)
        .ok_or(DecodeError::OutOfRange {
            field: "path mode",
            value: code.to_string(),
            allowed: "0 auto, 1 amp, 2 at",
        })
}

fn path(code: u8) -> Result<SignalPath, DecodeError> {
    [SignalPath::Amp, SignalPath::At]
        .into_iter()
        .find(|p| path_code(*p) == code)
        .ok_or(DecodeError::OutOfRange {
            field: "path",
            value: code.to_string(),
            allowed: "1 amp, 2 at",
        })
}

fn coil(index: u8) -> Result<Coil, DecodeError> {
    Coil::from_index(index).ok_or(DecodeError::OutOfRange {
        field: "coil",
        value: index.to_string(),
        allowed: "0 x, 1 y, 2 z",
    })
}

fn flag(field: &'static str, b: u8) -> Result<bool, DecodeError> {
    match b {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(DecodeError::OutOfRange {
            field,
            value: b.to_string(),
            allowed: "0 or 1",
        }),
    }
}

fn raw_count(count: u8) -> Result<u8, DecodeError> {
    if (1..=MAX_RAW_SAMPLES).contains(&count) {
        Ok(count)
    } else {
        Err(DecodeError::OutOfRange {
            field: "raw sample count",
            value: count.to_string(),
            allowed: "1..=100",
        })
    }
}

impl Request {
    /// The message type byte.
    pub fn kind(&self) -> u8 {
        match self {
            Request::Identify => kind::IDENTIFY,
            Request::GetStatus => kind::GET_STATUS,
            Request::GetMuxThreshold => kind::GET_MUX_THRESHOLD,
            Request::SetMuxThreshold(_) => kind::SET_MUX_THRESHOLD,
            Request::GetDftLength => kind::GET_DFT_LENGTH,
            Request::SetDftLength(_) => kind::SET_DFT_LENGTH,
            Request::GetPathMode => kind::GET_PATH_MODE,
            Request::SetPathMode(_) => kind::SET_PATH_MODE,
            Request::Trigger { .. } => kind::TRIGGER,
            Request::ReadResult { .. } => kind::READ_RESULT,
            Request::ReadRaw { .. } => kind::READ_RAW,
        }
    }

    /// A short name for error messages.
    pub fn name(&self) -> &'static str {
        request_name(self.kind())
    }

    /// The payload bytes.
    pub fn payload(&self) -> Vec<u8> {
        match *self {
            Request::Identify
            | Request::GetStatus
            | Request::GetMuxThreshold
            | Request::GetDftLength
            | Request::GetPathMode => Vec::new(),
            Request::SetMuxThreshold(v) => v.to_le_bytes().to_vec(),
            Request::SetDftLength(d) => d.samples().to_le_bytes().to_vec(),
            Request::SetPathMode(m) => vec![mode_code(m)],
            Request::Trigger { point } | Request::ReadResult { point } => {
                point.to_le_bytes().to_vec()
            }
            Request::ReadRaw {
                coil,
                offset,
                count,
            } => {
                let mut p = vec![coil.index() as u8];
                p.extend_from_slice(&offset.to_le_bytes());
                p.push(count);
                p
            }
        }
    }

    /// Decodes a request from its type byte and payload (device side).
    pub fn decode(kind: u8, payload: &[u8]) -> Result<Request, DecodeError> {
        let name = request_name(kind);
        let empty = |r: Request| Reader::new(name, payload, 0).map(|_| r);
        match kind {
            kind::IDENTIFY => empty(Request::Identify),
            kind::GET_STATUS => empty(Request::GetStatus),
            kind::GET_MUX_THRESHOLD => empty(Request::GetMuxThreshold),
            kind::GET_DFT_LENGTH => empty(Request::GetDftLength),
            kind::GET_PATH_MODE => empty(Request::GetPathMode),
            kind::SET_MUX_THRESHOLD => {
                let mut r = Reader::new(name, payload, 4)?;
                Ok(Request::SetMuxThreshold(threshold(
                    r.finite_f32("mux threshold")?,
                )?))
            }
            kind::SET_DFT_LENGTH => {
                let mut r = Reader::new(name, payload, 2)?;
                Ok(Request::SetDftLength(dft_length(r.u16()?)?))
            }
            kind::SET_PATH_MODE => {
                let mut r = Reader::new(name, payload, 1)?;
                Ok(Request::SetPathMode(path_mode(r.u8()?)?))
            }
            kind::TRIGGER => {
                let mut r = Reader::new(name, payload, 4)?;
                Ok(Request::Trigger { point: r.u32()? })
            }
            kind::READ_RESULT => {
                let mut r = Reader::new(name, payload, 4)?;
                Ok(Request::ReadResult { point: r.u32()? })
            }
            kind::READ_RAW => {
                let mut r = Reader::new(name, payload, 4)?;
                let coil = coil(r.u8()?)?;
                let offset = r.u16()?;
                let count = raw_count(r.u8()?)?;
                Ok(Request::ReadRaw {
                    coil,
                    offset,
                    count,
                })
            }
            other => Err(DecodeError::UnknownType(other)),
        }
    }

    /// A frame carrying this request.
    pub fn to_frame(&self, dst: u8, src: u8, seq: u16) -> Frame {
        Frame {
            dst,
            src,
            seq,
            kind: self.kind(),
            payload: self.payload(),
        }
    }
}

/// A short name of a request type byte, for error messages.
pub(crate) fn request_name(kind: u8) -> &'static str {
    match kind {
        kind::IDENTIFY => "identify",
        kind::GET_STATUS => "get status",
        kind::GET_MUX_THRESHOLD => "get mux threshold",
        kind::SET_MUX_THRESHOLD => "set mux threshold",
        kind::GET_DFT_LENGTH => "get DFT length",
        kind::SET_DFT_LENGTH => "set DFT length",
        kind::GET_PATH_MODE => "get path mode",
        kind::SET_PATH_MODE => "set path mode",
        kind::TRIGGER => "trigger",
        kind::READ_RESULT => "read result",
        kind::READ_RAW => "read raw samples",
        _ => "unknown request",
    }
}

const COIL_LEN: usize = 12;
const RESULT_LEN: usize = 6 + 3 * COIL_LEN;
const RAW_HEADER_LEN: usize = 11;

impl Reply {
    /// The message type byte.
    pub fn kind(&self) -> u8 {
        match self {
            Reply::Identity(_) => kind::IDENTITY,
            Reply::Status(_) => kind::STATUS,
            Reply::MuxThreshold(_) => kind::MUX_THRESHOLD,
            Reply::DftLength(_) => kind::DFT_LENGTH,
            Reply::PathMode(_) => kind::PATH_MODE,
            Reply::Triggered { .. } => kind::TRIGGERED,
            Reply::Result(_) => kind::RESULT,
            Reply::NotReady { .. } => kind::NOT_READY,
            Reply::Raw(_) => kind::RAW,
            Reply::Error { .. } => kind::ERROR,
        }
    }

    /// A short name for error messages.
    pub fn name(&self) -> &'static str {
        match self {
            Reply::Identity(_) => "identity",
            Reply::Status(_) => "status",
            Reply::MuxThreshold(_) => "mux threshold",
            Reply::DftLength(_) => "DFT length",
            Reply::PathMode(_) => "path mode",
            Reply::Triggered { .. } => "triggered",
            Reply::Result(_) => "result",
            Reply::NotReady { .. } => "not ready",
            Reply::Raw(_) => "raw samples",
            Reply::Error { .. } => "error",
        }
    }

    /// The payload bytes.
    ///
    /// Fails only when a firmware string or a raw chunk is longer than the
    /// protocol allows, so a device cannot send what no host would accept.
    pub fn payload(&self) -> Result<Vec<u8>, FrameError> {
        Ok(match self {
            Reply::Identity(id) => {
                let fw = id.firmware.as_bytes();
                if fw.len() > MAX_FIRMWARE_LEN {
                    return Err(FrameError::PayloadTooLong { len: 2 + fw.len() });
                }
                let mut p = vec![id.address, fw.len() as u8];
                p.extend_from_slice(fw);
                p
            }
            Reply::Status(s) => {
                let mut p = s.uptime_ms.to_le_bytes().to_vec();
                p.extend_from_slice(&s.last_point.unwrap_or(NO_POINT).to_le_bytes());
                p
            }
            Reply::MuxThreshold(v) => v.to_le_bytes().to_vec(),
            Reply::DftLength(d) => d.samples().to_le_bytes().to_vec(),
            Reply::PathMode(m) => vec![mode_code(*m)],
            Reply::Triggered { point } | Reply::NotReady { point } => point.to_le_bytes().to_vec(),
            Reply::Result(r) => {
                let mut p = Vec::with_capacity(RESULT_LEN);
                p.extend_from_slice(&r.point.to_le_bytes());
                p.extend_from_slice(&r.dft_length.samples().to_le_bytes());
                for c in &r.coils {
                    p.extend_from_slice(&c.re.to_le_bytes());
                    p.extend_from_slice(&c.im.to_le_bytes());
                    p.push(path_code(c.path));
                    p.push(u8::from(c.saturated));
                    p.extend_from_slice(&c.peak.to_le_bytes());
                }
                p
            }
            Reply::Raw(chunk) => {
                if chunk.samples.len() > usize::from(MAX_RAW_SAMPLES) {
                    return Err(FrameError::PayloadTooLong {
                        len: RAW_HEADER_LEN + 2 * chunk.samples.len(),
                    });
                }
                let mut p = Vec::with_capacity(RAW_HEADER_LEN + 2 * chunk.samples.len());
                p.extend_from_slice(&chunk.point.to_le_bytes());
                p.push(chunk.coil.index() as u8);
                p.push(path_code(chunk.path));
                p.extend_from_slice(&chunk.offset.to_le_bytes());
                p.extend_from_slice(&chunk.total.samples().to_le_bytes());
                p.push(chunk.samples.len() as u8);
                for s in &chunk.samples {
                    p.extend_from_slice(&s.to_le_bytes());
                }
                p
            }
            Reply::Error { request, code } => vec![*request, code.code()],
        })
    }

    /// Decodes a reply from its type byte and payload (host side).
    pub fn decode(kind: u8, payload: &[u8]) -> Result<Reply, DecodeError> {
        match kind {
            kind::IDENTITY => {
                let mut r = Reader::at_least("identity", payload, 2)?;
                let address = r.u8()?;
                let len = usize::from(r.u8()?);
                let fw = r.rest();
                if fw.len() != len || len > MAX_FIRMWARE_LEN {
                    return Err(DecodeError::Length {
                        message: "identity",
                        expected: 2 + len.min(MAX_FIRMWARE_LEN),
                        got: payload.len(),
                    });
                }
                let firmware = std::str::from_utf8(fw)
                    .ok()
                    .filter(|s| s.chars().all(|c| !c.is_control()))
                    .ok_or(DecodeError::BadText {
                        field: "firmware version",
                    })?;
                Ok(Reply::Identity(Identity {
                    address,
                    firmware: firmware.to_owned(),
                }))
            }
            kind::STATUS => {
                let mut r = Reader::new("status", payload, 8)?;
                let uptime_ms = r.u32()?;
                let last = r.u32()?;
                Ok(Reply::Status(Status {
                    uptime_ms,
                    last_point: (last != NO_POINT).then_some(last),
                }))
            }
            kind::MUX_THRESHOLD => {
                let mut r = Reader::new("mux threshold", payload, 4)?;
                Ok(Reply::MuxThreshold(threshold(
                    r.finite_f32("mux threshold")?,
                )?))
            }
            kind::DFT_LENGTH => {
                let mut r = Reader::new("DFT length", payload, 2)?;
                Ok(Reply::DftLength(dft_length(r.u16()?)?))
            }
            kind::PATH_MODE => {
                let mut r = Reader::new("path mode", payload, 1)?;
                Ok(Reply::PathMode(path_mode(r.u8()?)?))
            }
            kind::TRIGGERED => {
                let mut r = Reader::new("triggered", payload, 4)?;
                Ok(Reply::Triggered { point: r.u32()? })
            }
            kind::NOT_READY => {
                let mut r = Reader::new("not ready", payload, 4)?;
                Ok(Reply::NotReady { point: r.u32()? })
            }
            kind::RESULT => {
                let mut r = Reader::new("result", payload, RESULT_LEN)?;
                let point = r.u32()?;
                let dft_length = dft_length(r.u16()?)?;
                let mut coils = [CoilResult {
                    re: 0.0,
                    im: 0.0,
                    path: SignalPath::Amp,
                    saturated: false,
                    peak: 0,
                }; 3];
                for c in &mut coils {
                    c.re = r.finite_f32("coil value (re)")?;
                    c.im = r.finite_f32("coil value (im)")?;
                    c.path = path(r.u8()?)?;
                    c.saturated = flag("saturated flag", r.u8()?)?;
                    c.peak = r.u16()?;
                    if c.peak > ADC_PEAK_MAX {
                        return Err(DecodeError::OutOfRange {
                            field: "peak ADC code",
                            value: c.peak.to_string(),
                            allowed: "0..=2048",
                        });
                    }
                }
                Ok(Reply::Result(PointResult {
                    point,
                    dft_length,
                    coils,
                }))
            }
            kind::RAW => {
                let mut r = Reader::at_least("raw samples", payload, RAW_HEADER_LEN)?;
                let point = r.u32()?;
                let coil = coil(r.u8()?)?;
                let path = path(r.u8()?)?;
                let offset = r.u16()?;
                let total = dft_length(r.u16()?)?;
                let count = raw_count(r.u8()?)?;
                let expected = RAW_HEADER_LEN + 2 * usize::from(count);
                if payload.len() != expected {
                    return Err(DecodeError::Length {
                        message: "raw samples",
                        expected,
                        got: payload.len(),
                    });
                }
                if u32::from(offset) + u32::from(count) > u32::from(total.samples()) {
                    return Err(DecodeError::OutOfRange {
                        field: "raw sample offset + count",
                        value: (u32::from(offset) + u32::from(count)).to_string(),
                        allowed: "at most the DFT length",
                    });
                }
                let mut samples = Vec::with_capacity(usize::from(count));
                for _ in 0..count {
                    let s = r.i16()?;
                    if !(-2048..=2047).contains(&s) {
                        return Err(DecodeError::OutOfRange {
                            field: "raw sample",
                            value: s.to_string(),
                            allowed: "-2048..=2047",
                        });
                    }
                    samples.push(s);
                }
                Ok(Reply::Raw(RawChunk {
                    point,
                    coil,
                    path,
                    offset,
                    total,
                    samples,
                }))
            }
            kind::ERROR => {
                let mut r = Reader::new("error", payload, 2)?;
                let request = r.u8()?;
                let code = NodeErrorCode::from_code(r.u8()?);
                Ok(Reply::Error { request, code })
            }
            other => Err(DecodeError::UnknownType(other)),
        }
    }

    /// A frame carrying this reply.
    pub fn to_frame(&self, dst: u8, src: u8, seq: u16) -> Result<Frame, FrameError> {
        Ok(Frame {
            dst,
            src,
            seq,
            kind: self.kind(),
            payload: self.payload()?,
        })
    }
}

impl Frame {
    /// Decodes this frame's payload as a request.
    pub fn request(&self) -> Result<Request, DecodeError> {
        Request::decode(self.kind, &self.payload)
    }

    /// Decodes this frame's payload as a reply.
    pub fn reply(&self) -> Result<Reply, DecodeError> {
        Reply::decode(self.kind, &self.payload)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn coil_result() -> impl Strategy<Value = CoilResult> {
        (
            -2.0f32..2.0,
            -2.0f32..2.0,
            prop_oneof![Just(SignalPath::Amp), Just(SignalPath::At)],
            any::<bool>(),
            0u16..=ADC_PEAK_MAX,
        )
            .prop_map(|(re, im, path, saturated, peak)| CoilResult {
                re,
                im,
                path,
                saturated,
                peak,
            })
    }

    fn dft() -> impl Strategy<Value = DftLength> {
        prop::sample::select(DftLength::ALL.to_vec())
    }

    fn coil_s() -> impl Strategy<Value = Coil> {
        prop::sample::select(Coil::ALL.to_vec())
    }

    fn path_mode_s() -> impl Strategy<Value = PathMode> {
        prop::sample::select(vec![PathMode::Auto, PathMode::Amp, PathMode::At])
    }

    fn request() -> impl Strategy<Value = Request> {
        prop_oneof![
            Just(Request::Identify),
            Just(Request::GetStatus),
            Just(Request::GetMuxThreshold),
            (0.0f32..=1.0).prop_map(Request::SetMuxThreshold),
            Just(Request::GetDftLength),
            dft().prop_map(Request::SetDftLength),
            Just(Request::GetPathMode),
            path_mode_s().prop_map(Request::SetPathMode),
            any::<u32>().prop_map(|point| Request::Trigger { point }),
            any::<u32>().prop_map(|point| Request::ReadResult { point }),
            (coil_s(), any::<u16>(), 1u8..=MAX_RAW_SAMPLES).prop_map(|(coil, offset, count)| {
                Request::ReadRaw {
                    coil,
                    offset,
                    count,
                }
            }),
        ]
    }

    fn raw_chunk() -> impl Strategy<Value = RawChunk> {
        (
            any::<u32>(),
            coil_s(),
            prop_oneof![Just(SignalPath::Amp), Just(SignalPath::At)],
            dft(),
            proptest::collection::vec(-2048i16..=2047, 1..=usize::from(MAX_RAW_SAMPLES)),
        )
            .prop_flat_map(|(point, coil, path, total, samples)| {
                let max_offset = total.samples() - samples.len() as u16;
                (0..=max_offset).prop_map(move |offset| RawChunk {
                    point,
                    coil,
                    path,
                    offset,
                    total,
                    samples: samples.clone(),
                })
            })
    }

    fn reply() -> impl Strategy<Value = Reply> {
        prop_oneof![
            (any::<u8>(), "[ -~]{0,64}")
                .prop_map(|(address, firmware)| Reply::Identity(Identity { address, firmware })),
            (any::<u32>(), prop::option::of(0u32..NO_POINT)).prop_map(|(uptime_ms, last_point)| {
                Reply::Status(Status {
                    uptime_ms,
                    last_point,
                })
            }),
            (0.0f32..=1.0).prop_map(Reply::MuxThreshold),
            dft().prop_map(Reply::DftLength),
            path_mode_s().prop_map(Reply::PathMode),
            any::<u32>().prop_map(|point| Reply::Triggered { point }),
            (
                any::<u32>(),
                dft(),
                [coil_result(), coil_result(), coil_result()]
            )
                .prop_map(|(point, dft_length, coils)| Reply::Result(PointResult {
                    point,
                    dft_length,
                    coils
                })),
            any::<u32>().prop_map(|point| Reply::NotReady { point }),
            raw_chunk().prop_map(Reply::Raw),
            (any::<u8>(), any::<u8>()).prop_map(|(request, c)| Reply::Error {
                request,
                code: NodeErrorCode::from_code(c)
            }),
        ]
    }

    proptest! {
        #[test]
        fn requests_round_trip(req in request()) {
            let frame = req.to_frame(9, 0, 77);
            let wire = frame.encode().unwrap();
            let mut d = super::super::FrameDecoder::new();
            let got = d.push_all(&wire);
            prop_assert_eq!(got.len(), 1);
            let back = got[0].as_ref().unwrap().request().unwrap();
            prop_assert_eq!(back, req);
        }

        #[test]
        fn replies_round_trip(rep in reply()) {
            let frame = rep.to_frame(0, 9, 77).unwrap();
            let wire = frame.encode().unwrap();
            let mut d = super::super::FrameDecoder::new();
            let got = d.push_all(&wire);
            prop_assert_eq!(got.len(), 1);
            let back = got[0].as_ref().unwrap().reply().unwrap();
            prop_assert_eq!(back, rep);
        }

        #[test]
        fn decoders_never_panic(kind in any::<u8>(),
                                payload in proptest::collection::vec(any::<u8>(), 0..260)) {
            let _ = Request::decode(kind, &payload);
            let _ = Reply::decode(kind, &payload);
        }

        #[test]
        fn result_decoder_never_panics_on_right_length(
            payload in proptest::collection::vec(any::<u8>(), RESULT_LEN..=RESULT_LEN)) {
            let _ = Reply::decode(kind::RESULT, &payload);
        }
    }

    fn result_payload() -> Vec<u8> {
        let r = PointResult {
            point: 5,
            dft_length: DftLength::N1024,
            coils: [CoilResult {
                re: 0.5,
                im: -0.25,
                path: SignalPath::Amp,
                saturated: false,
                peak: 1000,
            }; 3],
        };
        Reply::Result(r).payload().unwrap()
    }

    #[test]
    fn bad_values_are_decode_errors() {
        // NaN in the first coil's real part.
        let mut p = result_payload();
        p[6..10].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(
            Reply::decode(kind::RESULT, &p),
            Err(DecodeError::NonFinite { .. })
        ));
        // Infinity in the imaginary part.
        let mut p = result_payload();
        p[10..14].copy_from_slice(&f32::INFINITY.to_le_bytes());
        assert!(Reply::decode(kind::RESULT, &p).is_err());
        // DFT length 1000.
        let mut p = result_payload();
        p[4..6].copy_from_slice(&1000u16.to_le_bytes());
        assert!(matches!(
            Reply::decode(kind::RESULT, &p),
            Err(DecodeError::OutOfRange {
                field: "DFT length",
                ..
            })
        ));
        // Path byte 0 (auto is a mode, not a path).
        let mut p = result_payload();
        p[14] = 0;
        assert!(matches!(
            Reply::decode(kind::RESULT, &p),
            Err(DecodeError::OutOfRange { field: "path", .. })
        ));
        // Saturated flag 2.
        let mut p = result_payload();
        p[15] = 2;
        assert!(Reply::decode(kind::RESULT, &p).is_err());
        // Peak beyond 12 bits.
        let mut p = result_payload();
        p[16..18].copy_from_slice(&4000u16.to_le_bytes());
        assert!(Reply::decode(kind::RESULT, &p).is_err());
        // Trailing byte.
        let mut p = result_payload();
        p.push(0);
        assert!(matches!(
            Reply::decode(kind::RESULT, &p),
            Err(DecodeError::Length { .. })
        ));
        // Threshold outside 0..=1 either way.
        assert!(Reply::decode(kind::MUX_THRESHOLD, &1.5f32.to_le_bytes()).is_err());
        assert!(Request::decode(kind::SET_MUX_THRESHOLD, &(-0.1f32).to_le_bytes()).is_err());
        assert_eq!(
            Request::decode(kind::SET_DFT_LENGTH, &1000u16.to_le_bytes())
                .unwrap_err()
                .node_code(),
            NodeErrorCode::OutOfRange
        );
        assert_eq!(
            Request::decode(0x42, &[]).unwrap_err().node_code(),
            NodeErrorCode::UnknownCommand
        );
        // Firmware with a control character.
        assert!(Reply::decode(kind::IDENTITY, &[3, 2, b'a', 0x07]).is_err());
    }
}
