//! The host side of the TX board: [`TxBoard`], one typed method per command
//! over any [`Transport`], which reads the error queue after every setter
//! so that a refused setting is an error, not silence, and drops a late
//! reply after a broken exchange.

use std::time::Duration;

use super::codes::{QUES_OVER_CURRENT, ScpiError};
use super::wire::{
    Command, DecodeError, Identity, TERMINATOR, parse_bool_reply, parse_complete_reply,
    parse_number_reply, parse_register_reply,
};
use crate::line::{LineError, LineIo};
use crate::transport::Transport;

/// Why a TX board exchange failed.
#[derive(Debug, thiserror::Error)]
pub enum TxBoardError {
    #[error(transparent)]
    Line(#[from] LineError),

    #[error("{device}: bad reply to {command}: {reason}")]
    BadReply {
        device: String,
        command: String,
        reason: DecodeError,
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
    pub(super) io: LineIo<T>,
    config: TxBoardConfig,
}

impl<T: Transport> TxBoard<T> {
    pub fn new(transport: T, config: TxBoardConfig) -> Self {
        TxBoard {
            io: LineIo::new(transport),
            config,
        }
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
                    line = self.io.read_nonblank_line(self.config.timeout)?;
                }
                Err(reason) => {
                    self.io.mark_stale();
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
        self.query_parsed(&Command::OperationComplete, parse_complete_reply)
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
        Ok(self.io.read_nonblank_line(self.config.timeout)?)
    }

    fn query_parsed<R>(
        &mut self,
        cmd: &Command,
        parse: impl FnOnce(&str) -> Result<R, DecodeError>,
    ) -> Result<R, TxBoardError> {
        let line = self.query(cmd)?;
        parse(&line).map_err(|reason| {
            self.io.mark_stale();
            TxBoardError::BadReply {
                device: self.io.name().to_owned(),
                command: cmd.to_line(),
                reason,
            }
        })
    }

    fn send(&mut self, cmd: &Command) -> Result<(), TxBoardError> {
        self.io.drop_stale()?;
        self.io
            .write_line(&cmd.to_line(), TERMINATOR)
            .map_err(|e| TxBoardError::Line(e.into()))
    }
}
