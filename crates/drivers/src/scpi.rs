//! The TX board: a SCPI line protocol, as instrument-control clients expect.
//!
//! Lines end in LF (CR LF accepted). Commands are case-insensitive and take
//! the SCPI long or short form of each mnemonic (`OUTPut`, `FREQuency`,
//! `MEASure:CURRent?`, ...); several may share a line separated by `;`.
//! Setters produce no reply; errors go to the device's error queue, read
//! with `SYST:ERR?`. This module holds both sides:
//!
//! - device side: [`parse_program`] / [`Command::parse`] turn a line into
//!   commands or the SCPI error to queue, [`ErrorQueue`] is the queue, and
//!   the `format_*` functions produce replies;
//! - host side: [`TxBoard`] with typed methods, which checks the error queue
//!   after every setter so that a refused setting is an error, not silence.
//!
//! Over-current: the board latches bit 1 (value 2, "CURRent") of the
//! questionable status event register (`STAT:QUES?`, cleared by reading or
//! `*CLS`), switches its output off and queues
//! `-300,"Device-specific error;over-current"`.

use std::collections::VecDeque;
use std::fmt;
use std::time::Duration;

use crate::line::{LineError, LineIo};
use crate::transport::Transport;

/// The line terminator the host sends.
pub const TERMINATOR: &str = "\n";

/// The questionable-status bit an over-current sets.
pub const QUES_OVER_CURRENT: u16 = 1 << 1;

/// The SCPI representation of "not a number", which a host must never take
/// as a measurement.
pub const SCPI_NAN: f64 = 9.91e37;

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
    /// True when the device answers this command with a line.
    pub fn is_query(&self) -> bool {
        matches!(
            self,
            Command::Identify
                | Command::OperationComplete
                | Command::QueryOutput
                | Command::QueryFrequency
                | Command::MeasureCurrent
                | Command::MeasureVoltage
                | Command::NextError
                | Command::QuestionableStatus
        )
    }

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

    /// Parses one command (no `;`). Returns the SCPI error a device queues
    /// when it cannot.
    pub fn parse(text: &str) -> Result<Command, ScpiError> {
        let text = text.trim();
        if text.is_empty() {
            return Err(ScpiError::new(-102, "Syntax error"));
        }
        let (header, params) = match text.find(|c: char| c.is_ascii_whitespace()) {
            Some(i) => (&text[..i], text[i..].trim()),
            None => (text, ""),
        };
        let (header, query) = match header.strip_suffix('?') {
            Some(h) => (h, true),
            None => (header, false),
        };
        let header = header.strip_prefix(':').unwrap_or(header);
        let nodes: Vec<&str> = header.split(':').collect();
        let cmd = match_header(&nodes, query).ok_or_else(ScpiError::undefined_header)?;
        let takes_param = matches!(cmd, Header::Output | Header::Frequency) && !query;
        if !takes_param {
            if !params.is_empty() {
                return Err(ScpiError::new(-108, "Parameter not allowed"));
            }
        } else if params.is_empty() {
            return Err(ScpiError::new(-109, "Missing parameter"));
        }
        Ok(match (cmd, query) {
            (Header::Idn, _) => Command::Identify,
            (Header::Rst, _) => Command::Reset,
            (Header::Cls, _) => Command::ClearStatus,
            (Header::Opc, _) => Command::OperationComplete,
            (Header::Output, true) => Command::QueryOutput,
            (Header::Output, false) => Command::SetOutput(parse_bool(params)?),
            (Header::Frequency, true) => Command::QueryFrequency,
            (Header::Frequency, false) => Command::SetFrequency(parse_frequency(params)?),
            (Header::MeasCurr, _) => Command::MeasureCurrent,
            (Header::MeasVolt, _) => Command::MeasureVoltage,
            (Header::SystErr, _) => Command::NextError,
            (Header::StatQues, _) => Command::QuestionableStatus,
        })
    }
}

#[derive(Debug, Clone, Copy)]
enum Header {
    Idn,
    Rst,
    Cls,
    Opc,
    Output,
    Frequency,
    MeasCurr,
    MeasVolt,
    SystErr,
    StatQues,
}

/// Header patterns: mnemonics in SCPI notation (upper case = short form,
/// `[...]` = optional node), whether the header is a query.
const HEADERS: &[(&[&str], bool, Header)] = &[
    (&["*IDN"], true, Header::Idn),
    (&["*RST"], false, Header::Rst),
    (&["*CLS"], false, Header::Cls),
    (&["*OPC"], true, Header::Opc),
    (&["[SOURce]", "OUTPut", "[STATe]"], false, Header::Output),
    (&["[SOURce]", "OUTPut", "[STATe]"], true, Header::Output),
    (&["[SOURce]", "FREQuency", "[CW]"], false, Header::Frequency),
    (&["[SOURce]", "FREQuency", "[CW]"], true, Header::Frequency),
    (&["MEASure", "CURRent", "[AC]"], true, Header::MeasCurr),
    (&["MEASure", "VOLTage", "[DC]"], true, Header::MeasVolt),
    (&["SYSTem", "ERRor", "[NEXT]"], true, Header::SystErr),
    (
        &["STATus", "QUEStionable", "[EVENt]"],
        true,
        Header::StatQues,
    ),
];

fn match_header(nodes: &[&str], query: bool) -> Option<Header> {
    HEADERS
        .iter()
        .find(|(pattern, q, _)| *q == query && nodes_match(nodes, pattern))
        .map(|(_, _, h)| *h)
}

fn nodes_match(nodes: &[&str], pattern: &[&str]) -> bool {
    match (nodes.split_first(), pattern.split_first()) {
        (None, None) => true,
        (_, Some((p, rest))) if p.starts_with('[') => {
            let inner = &p[1..p.len() - 1];
            (nodes.first().is_some_and(|n| mnemonic_matches(n, inner))
                && nodes_match(&nodes[1..], rest))
                || nodes_match(nodes, rest)
        }
        (Some((n, nrest)), Some((p, prest))) => mnemonic_matches(n, p) && nodes_match(nrest, prest),
        _ => false,
    }
}

/// `OUTPut` matches `outp` and `output`, nothing in between (SCPI rule).
fn mnemonic_matches(word: &str, long: &str) -> bool {
    let short: String = long
        .chars()
        .take_while(|c| !c.is_ascii_lowercase())
        .collect();
    word.eq_ignore_ascii_case(&short) || word.eq_ignore_ascii_case(long)
}

fn parse_bool(p: &str) -> Result<bool, ScpiError> {
    match p.to_ascii_uppercase().as_str() {
        "ON" | "1" => Ok(true),
        "OFF" | "0" => Ok(false),
        _ => Err(ScpiError::new(-224, "Illegal parameter value")),
    }
}

fn parse_frequency(p: &str) -> Result<f64, ScpiError> {
    let upper = p.to_ascii_uppercase();
    let split = upper
        .find(|c: char| c.is_ascii_alphabetic() && c != 'E')
        .unwrap_or(upper.len());
    let (num, suffix) = upper.split_at(split);
    if num.trim().is_empty() {
        return Err(ScpiError::new(-104, "Data type error"));
    }
    let scale = match suffix.trim() {
        "" | "HZ" => 1.0,
        "KHZ" => 1e3,
        "MHZ" => 1e6,
        _ => return Err(ScpiError::new(-131, "Invalid suffix")),
    };
    let value = parse_decimal(num.trim()).ok_or(ScpiError::new(-104, "Data type error"))?;
    Ok(value * scale)
}

/// A finite decimal number (no `inf`, `nan` or hex that `f64::from_str`
/// would take).
fn parse_decimal(s: &str) -> Option<f64> {
    if s.is_empty()
        || !s
            .chars()
            .all(|c| c.is_ascii_digit() || matches!(c, '+' | '-' | '.' | 'e' | 'E'))
    {
        return None;
    }
    s.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// Splits a program line on `;` and parses each command. An empty line
/// gives no commands (a device ignores it).
pub fn parse_program(line: &str) -> Vec<Result<Command, ScpiError>> {
    let line = line.trim();
    if line.is_empty() {
        return Vec::new();
    }
    line.split(';').map(Command::parse).collect()
}

/// An entry of the SCPI error queue: `<code>,"<text>"`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScpiError {
    pub code: i32,
    pub message: String,
}

impl ScpiError {
    pub fn new(code: i32, message: impl Into<String>) -> Self {
        ScpiError {
            code,
            message: message.into(),
        }
    }
    /// `0,"No error"`: what an empty queue answers.
    pub fn none() -> Self {
        Self::new(0, "No error")
    }
    pub fn undefined_header() -> Self {
        Self::new(-113, "Undefined header")
    }
    pub fn out_of_range() -> Self {
        Self::new(-222, "Data out of range")
    }
    pub fn over_current() -> Self {
        Self::new(-300, "Device-specific error;over-current")
    }
    pub fn queue_overflow() -> Self {
        Self::new(-350, "Queue overflow")
    }
    pub fn is_none(&self) -> bool {
        self.code == 0
    }
    /// True for the entry an over-current queues.
    pub fn is_over_current(&self) -> bool {
        self.code == -300 && self.message.to_ascii_lowercase().contains("over-current")
    }

    /// The reply line (device side).
    pub fn to_reply(&self) -> String {
        format!("{},\"{}\"", self.code, self.message.replace('"', "\"\""))
    }

    /// Parses a `SYST:ERR?` reply (host side).
    pub fn parse_reply(line: &str) -> Result<ScpiError, String> {
        let (code, text) = line
            .trim()
            .split_once(',')
            .ok_or_else(|| format!("{line:?} is not <code>,\"<text>\""))?;
        let code: i32 = code
            .trim()
            .parse()
            .map_err(|_| format!("error code {code:?} is not an integer"))?;
        let text = text.trim();
        let inner = text
            .strip_prefix('"')
            .and_then(|t| t.strip_suffix('"'))
            .ok_or_else(|| format!("error text {text:?} is not quoted"))?;
        Ok(ScpiError::new(code, inner.replace("\"\"", "\"")))
    }
}

impl fmt::Display for ScpiError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{},\"{}\"", self.code, self.message)
    }
}

/// The SCPI error queue of a device: first in, first out; when full, the
/// newest entry is replaced by `-350,"Queue overflow"`, as SCPI requires.
#[derive(Debug, Clone)]
pub struct ErrorQueue {
    entries: VecDeque<ScpiError>,
    capacity: usize,
}

impl Default for ErrorQueue {
    fn default() -> Self {
        Self::new(16)
    }
}

impl ErrorQueue {
    /// A queue of `capacity` entries (at least 2).
    pub fn new(capacity: usize) -> Self {
        ErrorQueue {
            entries: VecDeque::new(),
            capacity: capacity.max(2),
        }
    }
    pub fn push(&mut self, e: ScpiError) {
        if self.entries.len() < self.capacity {
            self.entries.push_back(e);
        } else if let Some(last) = self.entries.back_mut() {
            *last = ScpiError::queue_overflow();
        }
    }
    /// The oldest entry, or `0,"No error"`.
    pub fn pop(&mut self) -> ScpiError {
        self.entries.pop_front().unwrap_or_else(ScpiError::none)
    }
    pub fn clear(&mut self) {
        self.entries.clear();
    }
    pub fn len(&self) -> usize {
        self.entries.len()
    }
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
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
    pub fn parse_reply(line: &str) -> Result<Identity, String> {
        let fields: Vec<&str> = line.trim().split(',').map(str::trim).collect();
        match fields.as_slice() {
            [m, model, s, f] => Ok(Identity {
                manufacturer: (*m).to_owned(),
                model: (*model).to_owned(),
                serial: (*s).to_owned(),
                firmware: (*f).to_owned(),
            }),
            _ => Err(format!(
                "*IDN? reply has {} fields, expected 4: {line:?}",
                fields.len()
            )),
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

/// Parses a `1`/`0` reply (also `ON`/`OFF`).
pub(crate) fn parse_bool_reply(line: &str) -> Result<bool, String> {
    parse_bool(line.trim()).map_err(|_| format!("{line:?} is not 1 or 0"))
}

/// Parses a numeric reply; `9.91E37` (SCPI NaN), infinities and anything
/// not a plain number are errors.
pub fn parse_number_reply(line: &str) -> Result<f64, String> {
    let v = parse_decimal(line.trim()).ok_or_else(|| format!("{line:?} is not a number"))?;
    if v.abs() >= 9.9e37 {
        return Err(format!("{line:?} is the SCPI not-a-number value"));
    }
    Ok(v)
}

/// Parses a status register reply (0..=65535).
pub(crate) fn parse_register_reply(line: &str) -> Result<u16, String> {
    line.trim()
        .parse::<u16>()
        .map_err(|_| format!("{line:?} is not a 16-bit register value"))
}

/// Why a TX board exchange failed.
#[derive(Debug, thiserror::Error)]
pub enum TxBoardError {
    #[error(transparent)]
    Line(#[from] LineError),

    #[error("{device}: bad reply to {command}: {reason}")]
    BadReply {
        device: String,
        command: String,
        reason: String,
    },

    #[error("{device}: {command} failed: the board reports {error}")]
    Device {
        device: String,
        command: String,
        error: ScpiError,
    },

    #[error("{device}: {what} must be finite and positive, got {value}")]
    InvalidArgument {
        device: String,
        what: &'static str,
        value: f64,
    },
}

/// Timing of the TX board driver.
#[derive(Debug, Clone)]
pub struct TxBoardConfig {
    /// How long to wait for a reply line.
    pub timeout: Duration,
}

impl Default for TxBoardConfig {
    fn default() -> Self {
        TxBoardConfig {
            timeout: Duration::from_secs(2),
        }
    }
}

/// The host-side driver of the TX board.
#[derive(Debug)]
pub struct TxBoard<T> {
    io: LineIo<T>,
    config: TxBoardConfig,
    /// Set when an exchange broke off: a late reply may still arrive and must
    /// not be read as the answer to the next query.
    desync: bool,
}

impl<T: Transport> TxBoard<T> {
    pub fn new(transport: T, config: TxBoardConfig) -> Self {
        TxBoard {
            io: LineIo::new(transport),
            config,
            desync: false,
        }
    }

    pub fn into_transport(self) -> T {
        self.io.into_inner()
    }

    /// `*IDN?`. It is the first query on a port just opened, where a late
    /// reply meant for a host before this one (killed between a query and
    /// its answer) may still arrive after the input was cleared: lines that
    /// are no identity are skipped, a few at most, until this one's answer.
    pub fn identify(&mut self) -> Result<Identity, TxBoardError> {
        const STALE_LINES: usize = 4;
        let cmd = Command::Identify;
        let mut line = self.query(&cmd)?;
        let mut skipped = 0;
        loop {
            match Identity::parse_reply(&line) {
                Ok(id) => return Ok(id),
                Err(_) if skipped < STALE_LINES => {
                    skipped += 1;
                    line = match self.io.read_nonblank_line(self.config.timeout) {
                        Ok(l) => l,
                        Err(e) => {
                            self.desync = true;
                            return Err(e.into());
                        }
                    };
                }
                Err(reason) => {
                    self.desync = true;
                    return Err(TxBoardError::BadReply {
                        device: self.io.name().to_owned(),
                        command: cmd.to_line(),
                        reason,
                    });
                }
            }
        }
    }

    /// `*RST`, checked through the error queue.
    pub fn reset(&mut self) -> Result<(), TxBoardError> {
        self.set(&Command::Reset)
    }

    /// `*CLS`: empties the error queue and the status registers.
    pub fn clear_status(&mut self) -> Result<(), TxBoardError> {
        self.send(&Command::ClearStatus)?;
        self.query_parsed(&Command::OperationComplete, |l| {
            if l.trim() == "1" {
                Ok(())
            } else {
                Err(format!("*OPC? answered {l:?}, expected 1"))
            }
        })
    }

    pub fn set_output(&mut self, on: bool) -> Result<(), TxBoardError> {
        self.set(&Command::SetOutput(on))
    }

    pub fn output(&mut self) -> Result<bool, TxBoardError> {
        self.query_parsed(&Command::QueryOutput, parse_bool_reply)
    }

    pub fn set_frequency(&mut self, hz: f64) -> Result<(), TxBoardError> {
        if !(hz.is_finite() && hz > 0.0) {
            return Err(TxBoardError::InvalidArgument {
                device: self.io.name().to_owned(),
                what: "frequency",
                value: hz,
            });
        }
        self.set(&Command::SetFrequency(hz))
    }

    pub fn frequency(&mut self) -> Result<f64, TxBoardError> {
        self.query_parsed(&Command::QueryFrequency, parse_number_reply)
    }

    /// Coil current amplitude, A.
    pub fn current_a(&mut self) -> Result<f64, TxBoardError> {
        self.query_parsed(&Command::MeasureCurrent, parse_number_reply)
    }

    /// Supply voltage V_DC, V.
    pub fn voltage_v(&mut self) -> Result<f64, TxBoardError> {
        self.query_parsed(&Command::MeasureVoltage, parse_number_reply)
    }

    /// The oldest queued error, or `None` when the queue is empty.
    pub fn next_error(&mut self) -> Result<Option<ScpiError>, TxBoardError> {
        let e = self.query_parsed(&Command::NextError, ScpiError::parse_reply)?;
        Ok((!e.is_none()).then_some(e))
    }

    /// Reads the whole error queue (at most 64 entries, so a device that
    /// never reports "No error" cannot hang the host).
    pub fn drain_errors(&mut self) -> Result<Vec<ScpiError>, TxBoardError> {
        let mut out = Vec::new();
        while out.len() < 64 {
            match self.next_error()? {
                Some(e) => out.push(e),
                None => break,
            }
        }
        Ok(out)
    }

    /// The questionable status event register (reading clears it).
    pub fn questionable_status(&mut self) -> Result<u16, TxBoardError> {
        self.query_parsed(&Command::QuestionableStatus, parse_register_reply)
    }

    /// True when the board latched an over-current since the last check.
    pub fn over_current(&mut self) -> Result<bool, TxBoardError> {
        Ok(self.questionable_status()? & QUES_OVER_CURRENT != 0)
    }

    /// Sends a setter, then reads the error queue: a setting the board
    /// refused (or a fault it reports meanwhile) is an error here.
    pub fn set(&mut self, cmd: &Command) -> Result<(), TxBoardError> {
        self.send(cmd)?;
        match self.next_error()? {
            None => Ok(()),
            Some(error) => Err(TxBoardError::Device {
                device: self.io.name().to_owned(),
                command: cmd.to_line(),
                error,
            }),
        }
    }

    /// Sends a query and returns its reply line.
    pub fn query(&mut self, cmd: &Command) -> Result<String, TxBoardError> {
        self.send(cmd)?;
        match self.io.read_nonblank_line(self.config.timeout) {
            Ok(line) => Ok(line),
            Err(e) => {
                self.desync = true;
                Err(e.into())
            }
        }
    }

    fn query_parsed<R>(
        &mut self,
        cmd: &Command,
        parse: impl FnOnce(&str) -> Result<R, String>,
    ) -> Result<R, TxBoardError> {
        let line = self.query(cmd)?;
        parse(&line).map_err(|reason| {
            self.desync = true;
            TxBoardError::BadReply {
                device: self.io.name().to_owned(),
                command: cmd.to_line(),
                reason,
            }
        })
    }

    fn send(&mut self, cmd: &Command) -> Result<(), TxBoardError> {
        if self.desync {
            self.io.discard_input().map_err(LineError::from)?;
            self.desync = false;
        }
        self.io
            .write_line(&cmd.to_line(), TERMINATOR)
            .map_err(|e| TxBoardError::Line(e.into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::MemoryTransport;
    use proptest::prelude::*;
    use std::thread;

    #[test]
    fn parses_long_short_and_case_forms() {
        let cases = [
            ("*IDN?", Command::Identify),
            ("*idn?", Command::Identify),
            ("*RST", Command::Reset),
            ("OUTP ON", Command::SetOutput(true)),
            ("output:state off", Command::SetOutput(false)),
            (":SOUR:OUTP 1", Command::SetOutput(true)),
            ("OUTP?", Command::QueryOutput),
            ("FREQ 125000", Command::SetFrequency(125000.0)),
            ("frequency 125 kHz", Command::SetFrequency(125000.0)),
            ("FREQ 1.25E5", Command::SetFrequency(125000.0)),
            ("FREQ?", Command::QueryFrequency),
            ("MEAS:CURR?", Command::MeasureCurrent),
            ("measure:current:ac?", Command::MeasureCurrent),
            ("MEAS:VOLT?", Command::MeasureVoltage),
            ("SYST:ERR?", Command::NextError),
            ("system:error:next?", Command::NextError),
            ("STAT:QUES?", Command::QuestionableStatus),
            ("STATus:QUEStionable:EVENt?", Command::QuestionableStatus),
        ];
        for (line, want) in cases {
            assert_eq!(Command::parse(line), Ok(want), "{line}");
        }
    }

    #[test]
    fn parse_errors_are_the_scpi_codes() {
        let code = |l: &str| Command::parse(l).unwrap_err().code;
        assert_eq!(code("FOO?"), -113);
        assert_eq!(code("OUTPU ON"), -113); // neither short nor long form
        assert_eq!(code("OUTP"), -109);
        assert_eq!(code("OUTP MAYBE"), -224);
        assert_eq!(code("FREQ abc"), -104);
        assert_eq!(code("FREQ inf"), -104);
        assert_eq!(code("FREQ NaN"), -104);
        assert_eq!(code("FREQ 5 GHZ"), -131);
        assert_eq!(code("OUTP? 1"), -108);
        assert_eq!(code("*IDN"), -113);
    }

    #[test]
    fn programs_split_on_semicolons() {
        let p = parse_program("OUTP ON;FREQ?;BAD");
        assert_eq!(p.len(), 3);
        assert_eq!(p[0], Ok(Command::SetOutput(true)));
        assert_eq!(p[1], Ok(Command::QueryFrequency));
        assert_eq!(p[2].as_ref().unwrap_err().code, -113);
        assert!(parse_program("  \r").is_empty());
    }

    #[test]
    fn commands_round_trip_through_their_line() {
        for c in [
            Command::Identify,
            Command::Reset,
            Command::ClearStatus,
            Command::OperationComplete,
            Command::SetOutput(true),
            Command::SetOutput(false),
            Command::QueryOutput,
            Command::SetFrequency(124_999.5),
            Command::QueryFrequency,
            Command::MeasureCurrent,
            Command::MeasureVoltage,
            Command::NextError,
            Command::QuestionableStatus,
        ] {
            assert_eq!(Command::parse(&c.to_line()), Ok(c.clone()));
        }
    }

    #[test]
    fn error_queue_is_fifo_and_overflows_per_scpi() {
        let mut q = ErrorQueue::new(3);
        assert_eq!(q.pop(), ScpiError::none());
        q.push(ScpiError::undefined_header());
        q.push(ScpiError::out_of_range());
        q.push(ScpiError::over_current());
        q.push(ScpiError::undefined_header());
        assert_eq!(q.pop().code, -113);
        assert_eq!(q.pop().code, -222);
        assert_eq!(q.pop().code, -350);
        assert_eq!(q.pop().to_reply(), "0,\"No error\"");
    }

    #[test]
    fn replies_parse_strictly() {
        assert_eq!(
            ScpiError::parse_reply("-113,\"Undefined header\"").unwrap(),
            ScpiError::undefined_header()
        );
        assert!(ScpiError::parse_reply("-113,Undefined header").is_err());
        assert!(ScpiError::parse_reply("x,\"a\"").is_err());
        assert!(
            ScpiError::parse_reply(&ScpiError::over_current().to_reply())
                .unwrap()
                .is_over_current()
        );
        assert!(Identity::parse_reply("a,b,c").is_err());
        assert!(Identity::parse_reply("a,b,c,d,e").is_err());
        assert_eq!(parse_number_reply("1.25E5").unwrap(), 125000.0);
        assert!(parse_number_reply("9.91E37").is_err());
        assert!(parse_number_reply("nan").is_err());
        assert!(parse_number_reply("inf").is_err());
        assert!(parse_bool_reply("2").is_err());
    }

    proptest! {
        #[test]
        fn parsers_never_panic(s in "\\PC{0,60}") {
            let _ = parse_program(&s);
            let _ = ScpiError::parse_reply(&s);
            let _ = Identity::parse_reply(&s);
            let _ = parse_number_reply(&s);
            let _ = parse_register_reply(&s);
        }

        #[test]
        fn numbers_round_trip(x in -1e9f64..1e9) {
            prop_assert_eq!(parse_number_reply(&format_number(x)).unwrap(), x);
        }
    }

    /// A minimal TX board on the other end of a memory pipe.
    fn board(end: MemoryTransport) -> thread::JoinHandle<()> {
        thread::spawn(move || {
            let mut io = LineIo::new(end);
            let mut errors = ErrorQueue::default();
            let (mut on, mut freq, mut ques) = (false, 125_000.0, 0u16);
            loop {
                let line = match io.read_line(Duration::from_millis(20)) {
                    Ok(l) => l,
                    Err(e) if e.is_timeout() => continue,
                    Err(_) => return,
                };
                let mut replies = Vec::new();
                for cmd in parse_program(&line) {
                    match cmd {
                        Err(e) => errors.push(e),
                        Ok(Command::Identify) => {
                            replies.push("Lab,TX-1,0042,1.0".to_owned());
                        }
                        Ok(Command::Reset) => (on, freq) = (false, 125_000.0),
                        Ok(Command::ClearStatus) => {
                            errors.clear();
                            ques = 0;
                        }
                        Ok(Command::OperationComplete) => replies.push("1".into()),
                        Ok(Command::SetOutput(b)) => {
                            on = b;
                            if b && freq > 200_000.0 {
                                // Simulated fault: too fast for the coil.
                                on = false;
                                ques |= QUES_OVER_CURRENT;
                                errors.push(ScpiError::over_current());
                            }
                        }
                        Ok(Command::QueryOutput) => replies.push(format_bool(on).into()),
                        Ok(Command::SetFrequency(f)) if (1e3..=1e6).contains(&f) => freq = f,
                        Ok(Command::SetFrequency(_)) => errors.push(ScpiError::out_of_range()),
                        Ok(Command::QueryFrequency) => replies.push(format_number(freq)),
                        Ok(Command::MeasureCurrent) => {
                            replies.push(format_number(if on { 1.5 } else { 0.0 }));
                        }
                        Ok(Command::MeasureVoltage) => replies.push(format_number(24.0)),
                        Ok(Command::NextError) => replies.push(errors.pop().to_reply()),
                        Ok(Command::QuestionableStatus) => {
                            replies.push(ques.to_string());
                            ques = 0;
                        }
                    }
                }
                if !replies.is_empty() && io.write_line(&replies.join(";"), "\r\n").is_err() {
                    return;
                }
            }
        })
    }

    #[test]
    fn a_late_reply_for_an_earlier_host_does_not_answer_identify() {
        let (host, mut dev) = MemoryTransport::pair("tx", "board");
        // A current reading asked for by a host that was killed before it
        // came, then the board itself.
        dev.write_all(b"4.222954925216283E-1\r\n").unwrap();
        let h = board(dev);
        let mut tx = TxBoard::new(host, TxBoardConfig::default());
        assert_eq!(tx.identify().unwrap().model, "TX-1");
        // Nothing stale is left for the next query.
        assert_eq!(tx.voltage_v().unwrap(), 24.0);
        drop(tx);
        h.join().unwrap();
    }

    #[test]
    fn tx_board_driver_against_a_scripted_board() {
        let (host, dev) = MemoryTransport::pair("tx", "board");
        let h = board(dev);
        let mut tx = TxBoard::new(host, TxBoardConfig::default());
        let id = tx.identify().unwrap();
        assert_eq!(id.model, "TX-1");
        tx.reset().unwrap();
        tx.set_frequency(125_000.0).unwrap();
        assert_eq!(tx.frequency().unwrap(), 125_000.0);
        tx.set_output(true).unwrap();
        assert!(tx.output().unwrap());
        assert_eq!(tx.current_a().unwrap(), 1.5);
        assert_eq!(tx.voltage_v().unwrap(), 24.0);
        assert!(!tx.over_current().unwrap());

        let err = tx.set_frequency(5e6).unwrap_err();
        assert!(
            matches!(&err, TxBoardError::Device { error, .. } if error.code == -222),
            "{err}"
        );
        assert!(tx.set_frequency(f64::NAN).is_err());

        tx.set_frequency(300_000.0).unwrap();
        let err = tx.set_output(true).unwrap_err();
        assert!(
            matches!(&err, TxBoardError::Device { error, .. } if error.is_over_current()),
            "{err}"
        );
        assert!(!tx.output().unwrap());
        assert!(tx.over_current().unwrap());
        assert!(!tx.over_current().unwrap());

        // Undefined headers queue errors; the driver drains them in order.
        tx.io.write_line("BOGUS;ALSO:BOGUS", "\n").unwrap();
        let errs = tx.drain_errors().unwrap();
        assert_eq!(errs.len(), 2);
        assert!(errs.iter().all(|e| e.code == -113));
        tx.clear_status().unwrap();
        drop(tx);
        h.join().unwrap();
    }
}
