//! The host side of GeoCOM: [`GeoCom`], one typed method per RPC over any
//! [`Transport`], strict about every reply (exact value count per RPC,
//! TrId echoed, return codes judged, angles and distances in range).

use super::codes::{ReturnCode, rpc};
use super::message::{Coordinate, DistanceAngle, Request, SimpleMeasurement, SwVersion, need};
use super::wire::{DecodeError, RawReply, Token, parse_reply_line};
use crate::line::{LineError, LineIo};
use crate::transport::Transport;
use std::time::Duration;

/// Why a GeoCOM call failed.
#[derive(Debug, thiserror::Error)]
pub enum GeoComError {
    #[error(transparent)]
    Line(#[from] LineError),

    #[error("{device}: {name} ({rpc}): bad reply {line:?}: {reason}")]
    BadReply {
        device: String,
        rpc: u16,
        name: &'static str,
        line: String,
        /// Boxed: a decode error is large and the reply rarely bad.
        reason: Box<DecodeError>,
    },

    #[error("{device}: {name} ({rpc}): reply carries TrId {got}, the request had {expected}")]
    TrIdMismatch {
        device: String,
        rpc: u16,
        name: &'static str,
        expected: u16,
        got: u16,
    },

    #[error("{device}: {name} ({rpc}): communication error {code}")]
    Com {
        device: String,
        rpc: u16,
        name: &'static str,
        code: ReturnCode,
    },

    #[error("{device}: {name} ({rpc}) returned {code}")]
    Rpc {
        device: String,
        rpc: u16,
        name: &'static str,
        code: ReturnCode,
    },

    #[error("{device}: {name}: {message}")]
    InvalidArgument {
        device: String,
        name: &'static str,
        message: String,
    },
}

impl GeoComError {
    /// The RPC return code, when the instrument answered with an error.
    pub fn return_code(&self) -> Option<ReturnCode> {
        match self {
            GeoComError::Rpc { code, .. } | GeoComError::Com { code, .. } => Some(*code),
            _ => None,
        }
    }
}

/// Timing of the GeoCOM driver.
#[derive(Debug, Clone)]
pub struct GeoComConfig {
    /// Wait for the reply of a quick RPC.
    pub timeout: Duration,
    /// Wait for RPCs that move the telescope or measure a distance.
    pub motion_timeout: Duration,
}

impl Default for GeoComConfig {
    fn default() -> Self {
        GeoComConfig {
            timeout: Duration::from_secs(3),
            motion_timeout: Duration::from_secs(60),
        }
    }
}

/// The host-side driver of the tachymeter.
#[derive(Debug)]
pub struct GeoCom<T> {
    io: LineIo<T>,
    config: GeoComConfig,
    trid: u16,
}

impl<T: Transport> GeoCom<T> {
    pub fn new(transport: T, config: GeoComConfig) -> Self {
        let mut io = LineIo::new(transport);
        // Stale from the start, as after a broken exchange: the request is
        // preceded by an LF, which clears the instrument's receive buffer.
        io.mark_stale();
        GeoCom {
            io,
            config,
            trid: 0,
        }
    }

    /// COM_NullProc: checks that the instrument answers.
    pub fn null_proc(&mut self) -> Result<(), GeoComError> {
        self.call_values(&Request::NullProc).map(drop)
    }

    /// COM_GetDoublePrecision: decimal places of doubles in replies.
    pub fn double_precision(&mut self) -> Result<u32, GeoComError> {
        self.call_typed(&Request::GetDoublePrecision, |v| {
            need(v, 1)?;
            let d = v[0].as_i64("digits")?;
            u32::try_from(d)
                .ok()
                .filter(|d| *d <= 15)
                .ok_or(DecodeError::DigitsOutOfRange(d))
        })
    }

    /// COM_GetSWVersion: the GeoCOM server's version.
    pub fn com_sw_version(&mut self) -> Result<SwVersion, GeoComError> {
        self.call_typed(&Request::GetComSwVersion, SwVersion::from_tokens)
    }

    /// CSV_GetInstrumentNo: the serial number.
    pub fn instrument_no(&mut self) -> Result<i64, GeoComError> {
        self.call_typed(&Request::GetInstrumentNo, |v| {
            need(v, 1).and_then(|()| v[0].as_i64("SerialNo"))
        })
    }

    /// CSV_GetInstrumentName.
    pub fn instrument_name(&mut self) -> Result<String, GeoComError> {
        self.call_typed(&Request::GetInstrumentName, |v| {
            need(v, 1)?;
            v[0].as_str("Name").map(str::to_owned)
        })
    }

    /// CSV_GetSWVersion: the instrument firmware's version.
    pub fn sw_version(&mut self) -> Result<SwVersion, GeoComError> {
        self.call_typed(&Request::GetSwVersion, SwVersion::from_tokens)
    }

    /// TMC_SetStation: station coordinates and instrument height, m.
    pub fn set_station(&mut self, e0: f64, n0: f64, h0: f64, hi: f64) -> Result<(), GeoComError> {
        self.check_finite("TMC_SetStation", &[e0, n0, h0, hi])?;
        self.call_values(&Request::SetStation { e0, n0, h0, hi })
            .map(drop)
    }

    /// TMC_DoMeasure with a program of [`tmc`] and an inclination mode.
    pub fn do_measure(&mut self, program: i64, inclination: i64) -> Result<(), GeoComError> {
        self.call_values(&Request::DoMeasure {
            program,
            inclination,
        })
        .map(drop)
    }

    /// TMC_GetSimpleMea: Hz, V and slope distance of the last measurement.
    pub fn get_simple_mea(
        &mut self,
        wait_ms: i64,
        inclination: i64,
    ) -> Result<SimpleMeasurement, GeoComError> {
        let req = Request::GetSimpleMea {
            wait_ms,
            inclination,
        };
        self.call_typed(&req, SimpleMeasurement::from_tokens)
    }

    /// TMC_GetCoordinate: E, N, H of the last measurement.
    pub fn get_coordinate(
        &mut self,
        wait_ms: i64,
        inclination: i64,
    ) -> Result<Coordinate, GeoComError> {
        let req = Request::GetCoordinate {
            wait_ms,
            inclination,
        };
        self.call_typed(&req, Coordinate::from_tokens)
    }

    /// AUT_MakePositioning to Hz, V (rad), normal positioning, no ATR.
    pub fn make_positioning(&mut self, hz: f64, v: f64) -> Result<(), GeoComError> {
        self.make_positioning_with(hz, v, 0, 0)
    }

    /// AUT_MakePositioning with explicit position and ATR modes.
    pub fn make_positioning_with(
        &mut self,
        hz: f64,
        v: f64,
        pos_mode: i64,
        atr_mode: i64,
    ) -> Result<(), GeoComError> {
        self.check_finite("AUT_MakePositioning", &[hz, v])?;
        self.call_values(&Request::MakePositioning {
            hz,
            v,
            pos_mode,
            atr_mode,
        })
        .map(drop)
    }

    /// AUT_FineAdjust within a search range (rad).
    pub fn fine_adjust(&mut self, search_hz: f64, search_v: f64) -> Result<(), GeoComError> {
        self.check_finite("AUT_FineAdjust", &[search_hz, search_v])?;
        self.call_values(&Request::FineAdjust {
            search_hz,
            search_v,
        })
        .map(drop)
    }

    /// AUT_Search over an Hz × V window (rad).
    pub fn search(&mut self, hz_area: f64, v_area: f64) -> Result<(), GeoComError> {
        self.check_finite("AUT_Search", &[hz_area, v_area])?;
        self.call_values(&Request::Search { hz_area, v_area })
            .map(drop)
    }

    /// BAP_MeasDistanceAngle: measures and returns Hz, V, slope distance.
    pub fn meas_distance_angle(&mut self, mode: i64) -> Result<DistanceAngle, GeoComError> {
        self.call_typed(
            &Request::MeasDistanceAngle { mode },
            DistanceAngle::from_tokens,
        )
    }

    /// Sends a request and returns the reply's values, checked: TrId echoed,
    /// RC_COM OK, RC OK (or a warning after which values are valid), and
    /// exactly the RPC's number of values.
    pub(crate) fn call_values(&mut self, req: &Request) -> Result<Vec<Token>, GeoComError> {
        let rpc_no = req.rpc();
        let name = rpc::name(rpc_no);
        let raw = self.call_raw(req)?;
        let device = self.io.name().to_owned();
        if !raw.rc_com.is_ok() {
            return Err(GeoComError::Com {
                device,
                rpc: rpc_no,
                name,
                code: raw.rc_com,
            });
        }
        let rc = raw.rc.unwrap_or(ReturnCode::Ok);
        let expected = rpc::reply_values(rpc_no).unwrap_or(raw.values.len());
        let count_ok =
            raw.values.len() == expected || (!rc.values_valid() && raw.values.is_empty());
        if !count_ok {
            return Err(GeoComError::BadReply {
                device,
                rpc: rpc_no,
                name,
                line: String::new(),
                reason: Box::new(DecodeError::ValueCountAfterRc {
                    got: raw.values.len(),
                    rc: rc.code(),
                    expected,
                }),
            });
        }
        if !rc.values_valid() {
            return Err(GeoComError::Rpc {
                device,
                rpc: rpc_no,
                name,
                code: rc,
            });
        }
        Ok(raw.values)
    }

    /// Sends a request and returns the parsed reply with its TrId checked,
    /// without judging the return codes.
    pub(crate) fn call_raw(&mut self, req: &Request) -> Result<RawReply, GeoComError> {
        let rpc_no = req.rpc();
        let name = rpc::name(rpc_no);
        self.trid = self.trid % 7 + 1;
        let trid = self.trid;
        let mut line = String::new();
        if self.io.drop_stale()? {
            line.push('\n');
        }
        line.push_str(&req.to_line(trid));
        line.push_str("\r\n");
        self.io
            .write_raw(line.as_bytes())
            .map_err(|e| GeoComError::Line(e.into()))?;
        let timeout = match rpc_no {
            rpc::AUT_MAKE_POSITIONING
            | rpc::AUT_FINE_ADJUST
            | rpc::AUT_SEARCH
            | rpc::TMC_DO_MEASURE
            | rpc::BAP_MEAS_DISTANCE_ANGLE => self.config.motion_timeout,
            _ => self.config.timeout,
        };
        let reply_line = self.io.read_nonblank_line(timeout)?;
        let device = self.io.name().to_owned();
        let raw = parse_reply_line(&reply_line).map_err(|reason| {
            self.io.mark_stale();
            GeoComError::BadReply {
                device: device.clone(),
                rpc: rpc_no,
                name,
                line: reply_line.clone(),
                reason: Box::new(reason),
            }
        })?;
        if raw.trid != trid {
            self.io.mark_stale();
            return Err(GeoComError::TrIdMismatch {
                device,
                rpc: rpc_no,
                name,
                expected: trid,
                got: raw.trid,
            });
        }
        Ok(raw)
    }

    /// [`Self::call_values`], then `decode` types the values.
    fn call_typed<R>(
        &mut self,
        req: &Request,
        decode: impl FnOnce(&[Token]) -> Result<R, DecodeError>,
    ) -> Result<R, GeoComError> {
        let v = self.call_values(req)?;
        decode(&v).map_err(|reason| GeoComError::BadReply {
            device: self.io.name().to_owned(),
            rpc: req.rpc(),
            name: rpc::name(req.rpc()),
            line: String::new(),
            reason: Box::new(reason),
        })
    }

    fn check_finite(&self, name: &'static str, values: &[f64]) -> Result<(), GeoComError> {
        if values.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(GeoComError::InvalidArgument {
                device: self.io.name().to_owned(),
                name,
                message: format!("parameters must be finite, got {values:?}"),
            })
        }
    }
}
