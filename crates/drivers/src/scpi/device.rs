//! The device side of the TX board's SCPI: a program line split on `;` and
//! each command matched against the long and short forms of its mnemonics,
//! or the SCPI error the device queues instead; and the [`ErrorQueue`] that
//! `SYST:ERR?` reads.

use std::collections::VecDeque;

use super::codes::ScpiError;
use super::wire::{Command, parse_bool_word, parse_decimal};

impl Command {
    /// Parses one command (no `;`). Returns the SCPI error a device queues
    /// when it cannot.
    pub fn parse(text: &str) -> Result<Command, ScpiError> {
        let text = text.trim();
        if text.is_empty() {
            return Err(ScpiError::new(-102, "Syntax error"));
        }
        let (header, params) = split_header(text);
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
            (Header::Output, false) => Command::SetOutput(
                parse_bool_word(params).ok_or(ScpiError::new(-224, "Illegal parameter value"))?,
            ),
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

/// Splits a trimmed command at its first white space into the header and
/// its parameters.
pub(crate) fn split_header(text: &str) -> (&str, &str) {
    match text.find(|c: char| c.is_ascii_whitespace()) {
        Some(i) => (&text[..i], text[i..].trim()),
        None => (text, ""),
    }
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
}
