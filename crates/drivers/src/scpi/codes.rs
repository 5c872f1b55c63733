//! SCPI's numbers as the TX board uses them: the entries of the error queue
//! (`<code>,"<text>"`, with the standard codes the board queues) and the
//! questionable-status bit of an over-current.

use std::fmt;

/// The questionable-status bit an over-current sets.
pub const QUES_OVER_CURRENT: u16 = 1 << 1;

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
}

impl fmt::Display for ScpiError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{},\"{}\"", self.code, self.message)
    }
}
