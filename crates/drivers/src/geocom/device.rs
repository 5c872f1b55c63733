//! The device side of GeoCOM: a parsed request line typed into a
//! [`Request`], accepting the forms with and without the trailing dummy zero
//! that clients differ in; what cannot be served is a [`RequestError`] the
//! device answers with (GRC_IVPARAM or "not available").

use super::codes::rpc;
use super::message::Request;
use super::wire::{DecodeError, RawRequest};

/// Why a request line is not a request this module serves (device side).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    /// Answer with [`super::format_unavailable`].
    #[error("RPC {0} is not available")]
    Unavailable(u16),
    /// Answer with GRC_IVPARAM.
    #[error("{rpc} ({name}): {problem}")]
    BadParameters {
        rpc: u16,
        name: &'static str,
        problem: DecodeError,
    },
}

impl Request {
    /// Types a parsed request (device side).
    pub fn from_raw(raw: &RawRequest) -> Result<Request, RequestError> {
        let rpc_no = raw.rpc;
        let name = rpc::name(rpc_no);
        let p = &raw.params;
        let bad = |problem: DecodeError| RequestError::BadParameters {
            rpc: rpc_no,
            name,
            problem,
        };
        // `counts` lists the accepted parameter counts: the documented one
        // and, where clients differ, the one without the trailing dummy.
        let count = |counts: &'static [usize]| {
            if counts.contains(&p.len()) {
                Ok(())
            } else {
                Err(bad(DecodeError::ParameterCount {
                    got: p.len(),
                    expected: counts,
                }))
            }
        };
        let f = |i: usize, field: &'static str| p[i].as_f64(field).map_err(bad);
        let n = |i: usize, field: &'static str| p[i].as_i64(field).map_err(bad);
        let dummy_zero = |i: usize| -> Result<(), RequestError> {
            match p.get(i) {
                None => Ok(()),
                Some(t) if t.as_i64("reserved").map_err(bad)? == 0 => Ok(()),
                Some(t) => Err(bad(DecodeError::ReservedNotZero(t.clone()))),
            }
        };
        Ok(match rpc_no {
            rpc::COM_NULL_PROC => count(&[0]).map(|()| Request::NullProc)?,
            rpc::COM_GET_DOUBLE_PRECISION => count(&[0]).map(|()| Request::GetDoublePrecision)?,
            rpc::COM_GET_SW_VERSION => count(&[0]).map(|()| Request::GetComSwVersion)?,
            rpc::CSV_GET_INSTRUMENT_NO => count(&[0]).map(|()| Request::GetInstrumentNo)?,
            rpc::CSV_GET_INSTRUMENT_NAME => count(&[0]).map(|()| Request::GetInstrumentName)?,
            rpc::CSV_GET_SW_VERSION => count(&[0]).map(|()| Request::GetSwVersion)?,
            rpc::TMC_SET_STATION => {
                count(&[4])?;
                Request::SetStation {
                    e0: f(0, "E0")?,
                    n0: f(1, "N0")?,
                    h0: f(2, "H0")?,
                    hi: f(3, "Hi")?,
                }
            }
            rpc::TMC_DO_MEASURE => {
                count(&[2])?;
                Request::DoMeasure {
                    program: n(0, "Command")?,
                    inclination: n(1, "Mode")?,
                }
            }
            rpc::TMC_GET_SIMPLE_MEA => {
                count(&[2])?;
                Request::GetSimpleMea {
                    wait_ms: n(0, "WaitTime")?,
                    inclination: n(1, "Mode")?,
                }
            }
            rpc::TMC_GET_COORDINATE => {
                count(&[2])?;
                Request::GetCoordinate {
                    wait_ms: n(0, "WaitTime")?,
                    inclination: n(1, "Mode")?,
                }
            }
            rpc::AUT_MAKE_POSITIONING => {
                count(&[5, 4])?;
                dummy_zero(4)?;
                Request::MakePositioning {
                    hz: f(0, "Hz")?,
                    v: f(1, "V")?,
                    pos_mode: n(2, "PosMode")?,
                    atr_mode: n(3, "ATRMode")?,
                }
            }
            rpc::AUT_FINE_ADJUST => {
                count(&[3, 2])?;
                dummy_zero(2)?;
                Request::FineAdjust {
                    search_hz: f(0, "SrchHz")?,
                    search_v: f(1, "SrchV")?,
                }
            }
            rpc::AUT_SEARCH => {
                count(&[3, 2])?;
                dummy_zero(2)?;
                Request::Search {
                    hz_area: f(0, "Hz_Area")?,
                    v_area: f(1, "V_Area")?,
                }
            }
            rpc::BAP_MEAS_DISTANCE_ANGLE => {
                count(&[1])?;
                Request::MeasDistanceAngle {
                    mode: n(0, "DistMode")?,
                }
            }
            other => return Err(RequestError::Unavailable(other)),
        })
    }
}
