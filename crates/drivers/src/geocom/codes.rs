//! GeoCOM's numbers: the RPCs the rig uses (with their names and reply
//! value counts), the measurement programs of TMC_DoMeasure, and the return
//! codes RC_COM and RC, which share one number space.

use std::fmt;

/// RPC numbers.
pub mod rpc {
    pub const COM_NULL_PROC: u16 = 0;
    pub const COM_GET_DOUBLE_PRECISION: u16 = 108;
    pub const COM_GET_SW_VERSION: u16 = 110;
    pub const CSV_GET_INSTRUMENT_NO: u16 = 5003;
    pub const CSV_GET_INSTRUMENT_NAME: u16 = 5004;
    pub const CSV_GET_SW_VERSION: u16 = 5034;
    pub const TMC_SET_STATION: u16 = 2010;
    pub const TMC_DO_MEASURE: u16 = 2008;
    pub const TMC_GET_SIMPLE_MEA: u16 = 2108;
    pub const TMC_GET_COORDINATE: u16 = 2082;
    pub const AUT_MAKE_POSITIONING: u16 = 9027;
    pub const AUT_FINE_ADJUST: u16 = 9037;
    pub const AUT_SEARCH: u16 = 9029;
    pub const BAP_MEAS_DISTANCE_ANGLE: u16 = 17017;

    /// Each RPC this module knows: its name (for error messages) and how
    /// many values follow RC in a successful reply.
    const KNOWN: &[(u16, &str, usize)] = &[
        (COM_NULL_PROC, "COM_NullProc", 0),
        (COM_GET_DOUBLE_PRECISION, "COM_GetDoublePrecision", 1),
        (COM_GET_SW_VERSION, "COM_GetSWVersion", 3),
        (CSV_GET_INSTRUMENT_NO, "CSV_GetInstrumentNo", 1),
        (CSV_GET_INSTRUMENT_NAME, "CSV_GetInstrumentName", 1),
        (CSV_GET_SW_VERSION, "CSV_GetSWVersion", 3),
        (TMC_SET_STATION, "TMC_SetStation", 0),
        (TMC_DO_MEASURE, "TMC_DoMeasure", 0),
        (TMC_GET_SIMPLE_MEA, "TMC_GetSimpleMea", 3),
        (TMC_GET_COORDINATE, "TMC_GetCoordinate", 8),
        (AUT_MAKE_POSITIONING, "AUT_MakePositioning", 0),
        (AUT_FINE_ADJUST, "AUT_FineAdjust", 0),
        (AUT_SEARCH, "AUT_Search", 0),
        (BAP_MEAS_DISTANCE_ANGLE, "BAP_MeasDistanceAngle", 4),
    ];

    /// The RPC's name, for error messages.
    pub fn name(rpc: u16) -> &'static str {
        KNOWN
            .iter()
            .find(|k| k.0 == rpc)
            .map_or("unknown RPC", |k| k.1)
    }

    /// How many values follow RC in a successful reply, for the RPCs this
    /// module knows.
    pub(crate) fn reply_values(rpc: u16) -> Option<usize> {
        KNOWN.iter().find(|k| k.0 == rpc).map(|k| k.2)
    }
}

/// Measurement programs of TMC_DoMeasure.
pub mod tmc {
    pub const STOP: i64 = 0;
    pub const DEF_DIST: i64 = 1;
    pub const CLEAR: i64 = 3;
    pub const SIGNAL: i64 = 4;
    pub const DO_MEASURE: i64 = 6;
    pub const RTRK_DIST: i64 = 8;
    /// Inclination mode: let the instrument decide.
    pub const AUTO_INC: i64 = 1;
}

/// GeoCOM return codes, both the communication code (RC_COM) and the RPC's
/// own code (RC), which share one number space.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReturnCode {
    /// GRC_OK
    Ok,
    /// GRC_UNDEFINED
    Undefined,
    /// GRC_IVPARAM: invalid parameter.
    InvalidParameter,
    /// GRC_IVRESULT
    InvalidResult,
    /// GRC_FATAL
    Fatal,
    /// GRC_NOT_IMPL
    NotImplemented,
    /// GRC_TIME_OUT
    TimeOut,
    /// GRC_ABORT
    Abort,
    /// TMC_NO_FULL_CORRECTION: a warning, the values are valid.
    TmcNoFullCorrection,
    /// TMC_ACCURACY_GUARANTEE: accuracy not guaranteed.
    TmcAccuracyGuarantee,
    /// TMC_ANGLE_OK: angles only, no distance.
    TmcAngleOk,
    /// TMC_DIST_ERROR: no distance could be measured.
    TmcDistError,
    /// TMC_BUSY
    TmcBusy,
    /// GRC_COM_CANT_RECV
    ComCantReceive,
    /// GRC_COM_TIMEDOUT
    ComTimedOut,
    /// GRC_COM_WRONG_FORMAT
    ComWrongFormat,
    /// GRC_COM_VER_MISMATCH
    ComVersionMismatch,
    /// GRC_COM_CANT_DECODE_REQ: the request could not be decoded.
    ComCantDecodeRequest,
    /// GRC_COM_PROC_UNAVAIL: no such RPC.
    ComProcUnavailable,
    /// Transaction id mismatch.
    ComTrIdMismatch,
    /// AUT_TIMEOUT: positioning timed out.
    AutTimeout,
    /// AUT_NO_TARGET: no prism in the field of view.
    AutNoTarget,
    /// AUT_MULTIPLE_TARGETS
    AutMultipleTargets,
    /// Any code this driver has no name for.
    Other(u16),
}

const CODES: &[(u16, ReturnCode, &str)] = &[
    (0, ReturnCode::Ok, "GRC_OK"),
    (1, ReturnCode::Undefined, "GRC_UNDEFINED"),
    (2, ReturnCode::InvalidParameter, "GRC_IVPARAM"),
    (3, ReturnCode::InvalidResult, "GRC_IVRESULT"),
    (4, ReturnCode::Fatal, "GRC_FATAL"),
    (5, ReturnCode::NotImplemented, "GRC_NOT_IMPL"),
    (6, ReturnCode::TimeOut, "GRC_TIME_OUT"),
    (8, ReturnCode::Abort, "GRC_ABORT"),
    (
        1283,
        ReturnCode::TmcNoFullCorrection,
        "TMC_NO_FULL_CORRECTION",
    ),
    (
        1284,
        ReturnCode::TmcAccuracyGuarantee,
        "TMC_ACCURACY_GUARANTEE",
    ),
    (1285, ReturnCode::TmcAngleOk, "TMC_ANGLE_OK"),
    (1292, ReturnCode::TmcDistError, "TMC_DIST_ERROR"),
    (1293, ReturnCode::TmcBusy, "TMC_BUSY"),
    (3076, ReturnCode::ComCantReceive, "GRC_COM_CANT_RECV"),
    (3077, ReturnCode::ComTimedOut, "GRC_COM_TIMEDOUT"),
    (3078, ReturnCode::ComWrongFormat, "GRC_COM_WRONG_FORMAT"),
    (3079, ReturnCode::ComVersionMismatch, "GRC_COM_VER_MISMATCH"),
    (
        3080,
        ReturnCode::ComCantDecodeRequest,
        "GRC_COM_CANT_DECODE_REQ",
    ),
    (3081, ReturnCode::ComProcUnavailable, "GRC_COM_PROC_UNAVAIL"),
    (3093, ReturnCode::ComTrIdMismatch, "GRC_COM_TR_ID_MISMATCH"),
    (8704, ReturnCode::AutTimeout, "AUT_TIMEOUT"),
    (8710, ReturnCode::AutNoTarget, "AUT_NO_TARGET"),
    (8711, ReturnCode::AutMultipleTargets, "AUT_MULTIPLE_TARGETS"),
];

impl ReturnCode {
    pub fn from_code(code: u16) -> ReturnCode {
        CODES
            .iter()
            .find(|(c, _, _)| *c == code)
            .map_or(ReturnCode::Other(code), |(_, r, _)| *r)
    }

    pub fn code(self) -> u16 {
        match self {
            ReturnCode::Other(c) => c,
            known => CODES
                .iter()
                .find(|(_, r, _)| *r == known)
                .map_or(u16::MAX, |(c, _, _)| *c),
        }
    }

    pub fn name(self) -> &'static str {
        CODES
            .iter()
            .find(|(_, r, _)| *r == self)
            .map_or("unknown return code", |(_, _, n)| n)
    }

    pub fn is_ok(self) -> bool {
        self == ReturnCode::Ok
    }

    /// Codes after which a measurement's values are still valid.
    pub fn values_valid(self) -> bool {
        matches!(self, ReturnCode::Ok | ReturnCode::TmcNoFullCorrection)
    }
}

impl fmt::Display for ReturnCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.name(), self.code())
    }
}
