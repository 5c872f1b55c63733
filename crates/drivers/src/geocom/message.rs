//! The typed GeoCOM messages the rig uses: the requests (with the
//! parameters each RPC documents, trailing zeros included) and the values of
//! the replies, each with its conversion to and from the line's values.

use super::codes::rpc;
use super::wire::{DecodeError, Token, Value, format_request};

/// The typed requests this module knows.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    NullProc,
    GetDoublePrecision,
    GetComSwVersion,
    GetInstrumentNo,
    GetInstrumentName,
    GetSwVersion,
    /// Station coordinates and instrument height, m.
    SetStation {
        e0: f64,
        n0: f64,
        h0: f64,
        hi: f64,
    },
    /// Measurement program ([`tmc`]) and inclination mode.
    DoMeasure {
        program: i64,
        inclination: i64,
    },
    GetSimpleMea {
        wait_ms: i64,
        inclination: i64,
    },
    GetCoordinate {
        wait_ms: i64,
        inclination: i64,
    },
    /// Turn the telescope to Hz, V (rad).
    MakePositioning {
        hz: f64,
        v: f64,
        pos_mode: i64,
        atr_mode: i64,
    },
    /// Lock onto the prism near the line of sight within the search range
    /// (rad).
    FineAdjust {
        search_hz: f64,
        search_v: f64,
    },
    /// Search a window of Hz × V (rad) for a prism.
    Search {
        hz_area: f64,
        v_area: f64,
    },
    MeasDistanceAngle {
        mode: i64,
    },
}

impl Request {
    pub fn rpc(&self) -> u16 {
        match self {
            Request::NullProc => rpc::COM_NULL_PROC,
            Request::GetDoublePrecision => rpc::COM_GET_DOUBLE_PRECISION,
            Request::GetComSwVersion => rpc::COM_GET_SW_VERSION,
            Request::GetInstrumentNo => rpc::CSV_GET_INSTRUMENT_NO,
            Request::GetInstrumentName => rpc::CSV_GET_INSTRUMENT_NAME,
            Request::GetSwVersion => rpc::CSV_GET_SW_VERSION,
            Request::SetStation { .. } => rpc::TMC_SET_STATION,
            Request::DoMeasure { .. } => rpc::TMC_DO_MEASURE,
            Request::GetSimpleMea { .. } => rpc::TMC_GET_SIMPLE_MEA,
            Request::GetCoordinate { .. } => rpc::TMC_GET_COORDINATE,
            Request::MakePositioning { .. } => rpc::AUT_MAKE_POSITIONING,
            Request::FineAdjust { .. } => rpc::AUT_FINE_ADJUST,
            Request::Search { .. } => rpc::AUT_SEARCH,
            Request::MeasDistanceAngle { .. } => rpc::BAP_MEAS_DISTANCE_ANGLE,
        }
    }

    /// The parameters as sent, including the documented trailing zeros.
    pub fn params(&self) -> Vec<Value> {
        use Value::{Double as D, Int as I};
        match *self {
            Request::NullProc
            | Request::GetDoublePrecision
            | Request::GetComSwVersion
            | Request::GetInstrumentNo
            | Request::GetInstrumentName
            | Request::GetSwVersion => vec![],
            Request::SetStation { e0, n0, h0, hi } => vec![D(e0), D(n0), D(h0), D(hi)],
            Request::DoMeasure {
                program,
                inclination,
            } => vec![I(program), I(inclination)],
            Request::GetSimpleMea {
                wait_ms,
                inclination,
            }
            | Request::GetCoordinate {
                wait_ms,
                inclination,
            } => vec![I(wait_ms), I(inclination)],
            Request::MakePositioning {
                hz,
                v,
                pos_mode,
                atr_mode,
            } => vec![D(hz), D(v), I(pos_mode), I(atr_mode), I(0)],
            Request::FineAdjust {
                search_hz,
                search_v,
            } => vec![D(search_hz), D(search_v), I(0)],
            Request::Search { hz_area, v_area } => vec![D(hz_area), D(v_area), I(0)],
            Request::MeasDistanceAngle { mode } => vec![I(mode)],
        }
    }

    /// The request line (without terminator).
    pub fn to_line(&self, trid: u16) -> String {
        format_request(self.rpc(), trid, &self.params())
    }
}

/// A software version: release, version, sub-version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SwVersion {
    pub release: i64,
    pub version: i64,
    pub subversion: i64,
}

impl SwVersion {
    pub fn to_values(&self) -> Vec<Value> {
        vec![
            Value::Int(self.release),
            Value::Int(self.version),
            Value::Int(self.subversion),
        ]
    }
    pub(super) fn from_tokens(v: &[Token]) -> Result<Self, DecodeError> {
        need(v, 3)?;
        Ok(SwVersion {
            release: v[0].as_i64("release")?,
            version: v[1].as_i64("version")?,
            subversion: v[2].as_i64("subversion")?,
        })
    }
}

/// Angles and slope distance of TMC_GetSimpleMea.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimpleMeasurement {
    pub hz_rad: f64,
    pub v_rad: f64,
    pub slope_distance_m: f64,
}

impl SimpleMeasurement {
    pub fn to_values(&self) -> Vec<Value> {
        vec![
            Value::Double(self.hz_rad),
            Value::Double(self.v_rad),
            Value::Double(self.slope_distance_m),
        ]
    }
    pub(super) fn from_tokens(v: &[Token]) -> Result<Self, DecodeError> {
        need(v, 3)?;
        Ok(SimpleMeasurement {
            hz_rad: angle(&v[0], "Hz")?,
            v_rad: angle(&v[1], "V")?,
            slope_distance_m: distance(&v[2], "SlopeDistance")?,
        })
    }
}

/// Coordinates of TMC_GetCoordinate: the measured point and the
/// continuously tracked one, m, with their times, ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coordinate {
    pub e_m: f64,
    pub n_m: f64,
    pub h_m: f64,
    pub t_ms: i64,
    pub e_cont_m: f64,
    pub n_cont_m: f64,
    pub h_cont_m: f64,
    pub t_cont_ms: i64,
}

impl Coordinate {
    pub fn to_values(&self) -> Vec<Value> {
        vec![
            Value::Double(self.e_m),
            Value::Double(self.n_m),
            Value::Double(self.h_m),
            Value::Int(self.t_ms),
            Value::Double(self.e_cont_m),
            Value::Double(self.n_cont_m),
            Value::Double(self.h_cont_m),
            Value::Int(self.t_cont_ms),
        ]
    }
    pub(super) fn from_tokens(v: &[Token]) -> Result<Self, DecodeError> {
        need(v, 8)?;
        Ok(Coordinate {
            e_m: v[0].as_f64("E")?,
            n_m: v[1].as_f64("N")?,
            h_m: v[2].as_f64("H")?,
            t_ms: v[3].as_i64("CoordTime")?,
            e_cont_m: v[4].as_f64("E_Cont")?,
            n_cont_m: v[5].as_f64("N_Cont")?,
            h_cont_m: v[6].as_f64("H_Cont")?,
            t_cont_ms: v[7].as_i64("CoordContTime")?,
        })
    }
}

/// Angles, slope distance and mode of BAP_MeasDistanceAngle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistanceAngle {
    pub hz_rad: f64,
    pub v_rad: f64,
    pub slope_distance_m: f64,
    pub mode: i64,
}

impl DistanceAngle {
    pub fn to_values(&self) -> Vec<Value> {
        vec![
            Value::Double(self.hz_rad),
            Value::Double(self.v_rad),
            Value::Double(self.slope_distance_m),
            Value::Int(self.mode),
        ]
    }
    pub(super) fn from_tokens(v: &[Token]) -> Result<Self, DecodeError> {
        need(v, 4)?;
        Ok(DistanceAngle {
            hz_rad: angle(&v[0], "Hz")?,
            v_rad: angle(&v[1], "V")?,
            slope_distance_m: distance(&v[2], "SlopeDistance")?,
            mode: v[3].as_i64("DistMode")?,
        })
    }
}

/// Guards the indexing of the typed decoders, so they stay panic-free even
/// if called without the count check of [`super::GeoCom::call_values`].
pub(super) fn need(v: &[Token], n: usize) -> Result<(), DecodeError> {
    if v.len() == n {
        Ok(())
    } else {
        Err(DecodeError::ValueCount {
            got: v.len(),
            expected: n,
        })
    }
}

/// An angle must lie on the circle: 0..=2π (a hair of rounding allowed).
fn angle(t: &Token, field: &'static str) -> Result<f64, DecodeError> {
    let a = t.as_f64(field)?;
    if (-1e-9..=std::f64::consts::TAU + 1e-9).contains(&a) {
        Ok(a)
    } else {
        Err(DecodeError::AngleOutOfRange { field, value: a })
    }
}

fn distance(t: &Token, field: &'static str) -> Result<f64, DecodeError> {
    let d = t.as_f64(field)?;
    if d >= 0.0 {
        Ok(d)
    } else {
        Err(DecodeError::NegativeDistance { field, value: d })
    }
}
