//! The GeoCOM line format, both directions: the values a line carries
//! (strings in double quotes with escapes, bytes as two hex digits in single
//! quotes, plain decimals), the tokenizer that splits a parameter list, and
//! the request `%R1Q,<rpc>[,<trid>]:<params>` and reply
//! `%R1P,<rc_com>[,<trid>]:<rc>[,<values>]` lines. Anything a device or
//! host sends that is not such a line is a [`DecodeError`], never a panic.

use super::codes::ReturnCode;
use std::fmt;

/// Why a line, a token or a value is not what GeoCOM allows.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("unterminated string")]
    UnterminatedString,
    #[error("bad \\x escape in string")]
    BadEscape,
    #[error("unterminated escape in string")]
    UnterminatedEscape,
    #[error("string escapes are not UTF-8")]
    NotUtf8,
    #[error("byte '{0}' is not two hex digits")]
    BadByte(String),
    #[error("bad value {0:?}")]
    BadValue(String),
    #[error("expected ',' after a value, found {0:?}")]
    NoComma(char),
    #[error("{what} {text:?} is not a number")]
    NotANumber { what: &'static str, text: String },
    #[error("{what} {text} is out of range")]
    OutOfRange { what: &'static str, text: String },
    #[error("{line:?} does not start with {prefix}")]
    NoPrefix { line: String, prefix: &'static str },
    #[error("{0:?} has no ':'")]
    NoColon(String),
    #[error("{0:?} has no return code")]
    NoReturnCode(String),
    #[error("return code {0:?} is not a number")]
    ReturnCodeNotANumber(Token),
    #[error("{field}: expected an integer, got {token:?}")]
    NotAnIntegerToken { field: &'static str, token: Token },
    #[error("{field}: {text:?} is not an integer")]
    NotAnInteger { field: &'static str, text: String },
    #[error("{field}: expected a number, got {token:?}")]
    NotANumberToken { field: &'static str, token: Token },
    #[error("{field}: {text:?} is not a finite number")]
    NotFinite { field: &'static str, text: String },
    #[error("{field}: expected a quoted string, got {token:?}")]
    NotAString { field: &'static str, token: Token },
    #[error("{got} value(s), expected {expected}")]
    ValueCount { got: usize, expected: usize },
    #[error("{got} value(s) after RC {rc}, expected {expected}")]
    ValueCountAfterRc {
        got: usize,
        rc: u16,
        expected: usize,
    },
    #[error("{got} parameter(s), expected {expected:?}")]
    ParameterCount {
        got: usize,
        expected: &'static [usize],
    },
    #[error("reserved parameter {0:?} must be 0")]
    ReservedNotZero(Token),
    #[error("{0} digits is not 0..=15")]
    DigitsOutOfRange(i64),
    #[error("{field} = {value} rad is not in 0..2π")]
    AngleOutOfRange { field: &'static str, value: f64 },
    #[error("{field} = {value} m is negative")]
    NegativeDistance { field: &'static str, value: f64 },
}

/// A value to put into a request or reply.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Int(i64),
    Double(f64),
    Str(String),
    Byte(u8),
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Int(i) => write!(f, "{i}"),
            // Display of f64 never uses an exponent and round-trips exactly:
            // "plain decimals" as GeoCOM expects.
            Value::Double(x) => write!(f, "{x}"),
            Value::Str(s) => {
                f.write_str("\"")?;
                for c in s.chars() {
                    match c {
                        '"' | '\\' | '%' | '~' => write!(f, "\\{c}")?,
                        ' '..='~' => write!(f, "{c}")?,
                        other => {
                            let mut buf = [0u8; 4];
                            for b in other.encode_utf8(&mut buf).bytes() {
                                write!(f, "\\x{b:02X}")?;
                            }
                        }
                    }
                }
                f.write_str("\"")
            }
            Value::Byte(b) => write!(f, "'{b:02X}'"),
        }
    }
}

/// A value as parsed from a line; typed accessors check its kind.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Token {
    /// A number or enum, unquoted.
    Bare(String),
    /// A string, unescaped.
    Quoted(String),
    /// A byte from `'HH'`.
    Byte(u8),
}

impl Token {
    pub fn as_i64(&self, field: &'static str) -> Result<i64, DecodeError> {
        let Token::Bare(s) = self else {
            return Err(DecodeError::NotAnIntegerToken {
                field,
                token: self.clone(),
            });
        };
        let parsed = match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
            Some(hex) => i64::from_str_radix(hex, 16).ok(),
            None => s.parse::<i64>().ok(),
        };
        parsed.ok_or_else(|| DecodeError::NotAnInteger {
            field,
            text: s.clone(),
        })
    }

    pub fn as_f64(&self, field: &'static str) -> Result<f64, DecodeError> {
        let Token::Bare(s) = self else {
            return Err(DecodeError::NotANumberToken {
                field,
                token: self.clone(),
            });
        };
        let plain = !s.is_empty()
            && s.chars()
                .all(|c| c.is_ascii_digit() || matches!(c, '+' | '-' | '.' | 'e' | 'E'));
        plain
            .then(|| s.parse::<f64>().ok())
            .flatten()
            .filter(|v| v.is_finite())
            .ok_or_else(|| DecodeError::NotFinite {
                field,
                text: s.clone(),
            })
    }

    pub fn as_str(&self, field: &'static str) -> Result<&str, DecodeError> {
        match self {
            Token::Quoted(s) => Ok(s),
            other => Err(DecodeError::NotAString {
                field,
                token: other.clone(),
            }),
        }
    }
}

/// Splits a parameter list on commas, honouring quotes and escapes.
fn parse_tokens(s: &str) -> Result<Vec<Token>, DecodeError> {
    let mut out = Vec::new();
    if s.is_empty() {
        return Ok(out);
    }
    let mut chars = s.chars().peekable();
    loop {
        match chars.peek() {
            Some('"') => {
                chars.next();
                let mut text = String::new();
                let mut bytes = Vec::new();
                loop {
                    match chars.next() {
                        None => return Err(DecodeError::UnterminatedString),
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some('x') | Some('X') => {
                                let hi = chars.next().and_then(|c| c.to_digit(16));
                                let lo = chars.next().and_then(|c| c.to_digit(16));
                                match (hi, lo) {
                                    (Some(h), Some(l)) => bytes.push((h * 16 + l) as u8),
                                    _ => return Err(DecodeError::BadEscape),
                                }
                                continue;
                            }
                            Some(c) => {
                                flush_bytes(&mut bytes, &mut text)?;
                                text.push(c);
                            }
                            None => return Err(DecodeError::UnterminatedEscape),
                        },
                        Some(c) => {
                            flush_bytes(&mut bytes, &mut text)?;
                            text.push(c);
                        }
                    }
                }
                flush_bytes(&mut bytes, &mut text)?;
                out.push(Token::Quoted(text));
            }
            Some('\'') => {
                chars.next();
                let hex: String = chars.by_ref().take_while(|&c| c != '\'').collect();
                if hex.len() != 2 || !hex.chars().all(|c| c.is_ascii_hexdigit()) {
                    return Err(DecodeError::BadByte(hex));
                }
                let b = u8::from_str_radix(&hex, 16).map_err(|_| DecodeError::BadByte(hex))?;
                out.push(Token::Byte(b));
            }
            _ => {
                let mut text = String::new();
                while let Some(&c) = chars.peek() {
                    if c == ',' {
                        break;
                    }
                    text.push(c);
                    chars.next();
                }
                if text.is_empty() || text.contains(['"', '\'', ' ', ':']) {
                    return Err(DecodeError::BadValue(text));
                }
                out.push(Token::Bare(text));
            }
        }
        match chars.next() {
            None => return Ok(out),
            Some(',') => {}
            Some(c) => return Err(DecodeError::NoComma(c)),
        }
    }
}

fn flush_bytes(bytes: &mut Vec<u8>, text: &mut String) -> Result<(), DecodeError> {
    if !bytes.is_empty() {
        let s = std::str::from_utf8(bytes).map_err(|_| DecodeError::NotUtf8)?;
        text.push_str(s);
        bytes.clear();
    }
    Ok(())
}

fn parse_u16(s: &str, what: &'static str) -> Result<u16, DecodeError> {
    if s.is_empty() || !s.chars().all(|c| c.is_ascii_digit()) {
        return Err(DecodeError::NotANumber {
            what,
            text: s.to_owned(),
        });
    }
    s.parse::<u16>().map_err(|_| DecodeError::OutOfRange {
        what,
        text: s.to_owned(),
    })
}

/// Splits `<prefix><number>[,<TrId>]:<rest>`, the head both line kinds
/// share: the number (named `what` in errors), the TrId (0 when absent)
/// and the rest.
fn split_header<'a>(
    line: &'a str,
    prefix: &'static str,
    what: &'static str,
) -> Result<(u16, u16, &'a str), DecodeError> {
    let rest = line
        .strip_prefix(prefix)
        .ok_or_else(|| DecodeError::NoPrefix {
            line: line.to_owned(),
            prefix,
        })?;
    let (header, rest) = rest
        .split_once(':')
        .ok_or_else(|| DecodeError::NoColon(line.to_owned()))?;
    Ok(match header.split_once(',') {
        Some((n, t)) => (parse_u16(n, what)?, parse_u16(t, "TrId")?, rest),
        None => (parse_u16(header, what)?, 0, rest),
    })
}

/// A request line split into its parts (device side).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawRequest {
    pub rpc: u16,
    /// 0 when the request had none.
    pub trid: u16,
    pub params: Vec<Token>,
}

/// Parses one request line (without CR LF). A blank line (such as the one
/// a leading LF makes) gives `None`: it is never answered.
pub fn parse_request_line(line: &str) -> Result<Option<RawRequest>, DecodeError> {
    let line = line.trim_end_matches(['\r', '\n']);
    if line.trim().is_empty() {
        return Ok(None);
    }
    let (rpc, trid, params) = split_header(line, "%R1Q,", "RPC")?;
    Ok(Some(RawRequest {
        rpc,
        trid,
        params: parse_tokens(params)?,
    }))
}

/// A reply line split into its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct RawReply {
    pub rc_com: ReturnCode,
    /// 0 when the reply had none.
    pub trid: u16,
    /// The RPC's return code; absent only when RC_COM is not OK.
    pub rc: Option<ReturnCode>,
    pub values: Vec<Token>,
}

/// Parses one reply line (without CR LF).
pub fn parse_reply_line(line: &str) -> Result<RawReply, DecodeError> {
    let line = line.trim_end_matches(['\r', '\n']);
    let (rc_com, trid, body) = split_header(line, "%R1P,", "RC_COM")?;
    let rc_com = ReturnCode::from_code(rc_com);
    let mut tokens = parse_tokens(body)?;
    let rc = if tokens.is_empty() {
        if rc_com.is_ok() {
            return Err(DecodeError::NoReturnCode(line.to_owned()));
        }
        None
    } else {
        match tokens.remove(0) {
            Token::Bare(s) => Some(ReturnCode::from_code(parse_u16(&s, "RC")?)),
            other => return Err(DecodeError::ReturnCodeNotANumber(other)),
        }
    };
    Ok(RawReply {
        rc_com,
        trid,
        rc,
        values: tokens,
    })
}

/// Formats a request line (host side, without terminator).
pub(crate) fn format_request(rpc: u16, trid: u16, params: &[Value]) -> String {
    format!("%R1Q,{rpc},{trid}:{}", join(params))
}

/// Formats a reply line (device side, without terminator).
pub fn format_reply(rc_com: ReturnCode, trid: u16, rc: ReturnCode, values: &[Value]) -> String {
    let mut s = format!("%R1P,{},{trid}:{}", rc_com.code(), rc.code());
    for v in values {
        s.push(',');
        s.push_str(&v.to_string());
    }
    s
}

/// The reply a device sends for an RPC it does not implement.
pub fn format_unavailable(trid: u16) -> String {
    format_reply(
        ReturnCode::ComProcUnavailable,
        trid,
        ReturnCode::ComProcUnavailable,
        &[],
    )
}

fn join(values: &[Value]) -> String {
    values
        .iter()
        .map(Value::to_string)
        .collect::<Vec<_>>()
        .join(",")
}
