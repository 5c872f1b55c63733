//! The TX board's lines, both directions: the commands with the short forms
//! the host sends, and the replies (`*IDN?` fields, error queue entries,
//! booleans, NR3 numbers, registers) with their formats for the device and
//! their strict decoders for the host. A reply line that is not what its
//! query allows is a [`DecodeError`], never a panic.

use super::codes::ScpiError;

/// The line terminator the host sends.
pub const TERMINATOR: &str = "\n";

/// Why a reply line is not what its query allows: each names what came.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("{0:?} is not <code>,\"<text>\"")]
    NotAnErrorEntry(String),
    #[error("error code {0:?} is not an integer")]
    ErrorCodeNotAnInteger(String),
    #[error("error text {0:?} is not quoted")]
    ErrorTextNotQuoted(String),
    #[error("*IDN? reply has {fields} fields, expected 4: {line:?}")]
    IdentityFields { fields: usize, line: String },
    #[error("{0:?} is not 1 or 0")]
    NotABool(String),
    #[error("{0:?} is not a number")]
    NotANumber(String),
    #[error("{0:?} is the SCPI not-a-number value")]
    ScpiNan(String),
    #[error("{0:?} is not a 16-bit register value")]
    NotARegister(String),
    #[error("*OPC? answered {0:?}, expected 1")]
    NotComplete(String),
}

/// One SCPI command or query the TX board understands.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// `*IDN?`
    Identify,
    /// `*RST`: output off, default frequency.
    Reset,
    /// `*CLS`: empties the error queue and the event registers.
    ClearStatus,
    /// `*OPC?`: answers `1` once earlier commands are done.
    OperationComplete,
    /// `OUTP ON|OFF|1|0`
    SetOutput(bool),
    /// `OUTP?` → `1` or `0`
    QueryOutput,
    /// `FREQ <hz>` (a plain number, or with a `HZ`, `KHZ` or `MHZ` suffix)
    SetFrequency(f64),
    /// `FREQ?` → Hz
    QueryFrequency,
    /// `MEAS:CURR?` → coil current amplitude, A
    MeasureCurrent,
    /// `MEAS:VOLT?` → supply voltage V_DC, V
    MeasureVoltage,
    /// `SYST:ERR?` → `<code>,"<text>"`
    NextError,
    /// `STAT:QUES?` → questionable status event register (read clears it)
    QuestionableStatus,
}

impl Command {
    /// The line the host sends (short forms, no terminator).
    pub fn to_line(&self) -> String {
        match self {
            Command::Identify => "*IDN?".into(),
            Command::Reset => "*RST".into(),
            Command::ClearStatus => "*CLS".into(),
            Command::OperationComplete => "*OPC?".into(),
            Command::SetOutput(on) => format!("OUTP {}", if *on { "ON" } else { "OFF" }),
            Command::QueryOutput => "OUTP?".into(),
            Command::SetFrequency(hz) => format!("FREQ {}", format_number(*hz)),
            Command::QueryFrequency => "FREQ?".into(),
            Command::MeasureCurrent => "MEAS:CURR?".into(),
            Command::MeasureVoltage => "MEAS:VOLT?".into(),
            Command::NextError => "SYST:ERR?".into(),
            Command::QuestionableStatus => "STAT:QUES?".into(),
        }
    }
}

impl ScpiError {
    /// The reply line (device side).
    pub fn to_reply(&self) -> String {
        format!("{},\"{}\"", self.code, self.message.replace('"', "\"\""))
    }

    /// Parses a `SYST:ERR?` reply (host side).
    pub fn parse_reply(line: &str) -> Result<ScpiError, DecodeError> {
        let (code, text) = line
            .trim()
            .split_once(',')
            .ok_or_else(|| DecodeError::NotAnErrorEntry(line.to_owned()))?;
        let code: i32 = code
            .trim()
            .parse()
            .map_err(|_| DecodeError::ErrorCodeNotAnInteger(code.to_owned()))?;
        let text = text.trim();
        let inner = text
            .strip_prefix('"')
            .and_then(|t| t.strip_suffix('"'))
            .ok_or_else(|| DecodeError::ErrorTextNotQuoted(text.to_owned()))?;
        Ok(ScpiError::new(code, inner.replace("\"\"", "\"")))
    }
}

/// The four IEEE 488.2 `*IDN?` fields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    pub manufacturer: String,
    pub model: String,
    pub serial: String,
    pub firmware: String,
}

impl Identity {
    /// The reply line (device side).
    pub fn to_reply(&self) -> String {
        format!(
            "{},{},{},{}",
            self.manufacturer, self.model, self.serial, self.firmware
        )
    }

    /// Parses an `*IDN?` reply: exactly four comma-separated fields.
    pub fn parse_reply(line: &str) -> Result<Identity, DecodeError> {
        let fields: Vec<&str> = line.trim().split(',').map(str::trim).collect();
        match fields.as_slice() {
            [m, model, s, f] => Ok(Identity {
                manufacturer: (*m).to_owned(),
                model: (*model).to_owned(),
                serial: (*s).to_owned(),
                firmware: (*f).to_owned(),
            }),
            _ => Err(DecodeError::IdentityFields {
                fields: fields.len(),
                line: line.to_owned(),
            }),
        }
    }
}

/// A boolean reply: `1` or `0`.
pub fn format_bool(b: bool) -> &'static str {
    if b { "1" } else { "0" }
}

/// A numeric reply in NR3 form (`1.25E5`), exact for any finite f64.
pub fn format_number(x: f64) -> String {
    format!("{x:E}")
}

/// `ON`/`1` or `OFF`/`0`, in any case: a setter's parameter or a reply.
pub(super) fn parse_bool_word(word: &str) -> Option<bool> {
    match word.to_ascii_uppercase().as_str() {
        "ON" | "1" => Some(true),
        "OFF" | "0" => Some(false),
        _ => None,
    }
}

/// A finite decimal number (no `inf`, `nan` or hex that `f64::from_str`
/// would take).
pub(super) fn parse_decimal(s: &str) -> Option<f64> {
    if s.is_empty()
        || !s
            .chars()
            .all(|c| c.is_ascii_digit() || matches!(c, '+' | '-' | '.' | 'e' | 'E'))
    {
        return None;
    }
    s.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// Parses a `1`/`0` reply (also `ON`/`OFF`).
pub(crate) fn parse_bool_reply(line: &str) -> Result<bool, DecodeError> {
    parse_bool_word(line.trim()).ok_or_else(|| DecodeError::NotABool(line.to_owned()))
}

/// Parses a numeric reply; `9.91E37` (SCPI NaN), infinities and anything
/// not a plain number are errors.
pub fn parse_number_reply(line: &str) -> Result<f64, DecodeError> {
    let v = parse_decimal(line.trim()).ok_or_else(|| DecodeError::NotANumber(line.to_owned()))?;
    if v.abs() >= 9.9e37 {
        return Err(DecodeError::ScpiNan(line.to_owned()));
    }
    Ok(v)
}

/// Parses a status register reply (0..=65535).
pub(crate) fn parse_register_reply(line: &str) -> Result<u16, DecodeError> {
    line.trim()
        .parse::<u16>()
        .map_err(|_| DecodeError::NotARegister(line.to_owned()))
}

/// Parses the `*OPC?` reply, which is `1` and nothing else.
pub(super) fn parse_complete_reply(line: &str) -> Result<(), DecodeError> {
    if line.trim() == "1" {
        Ok(())
    } else {
        Err(DecodeError::NotComplete(line.to_owned()))
    }
}
