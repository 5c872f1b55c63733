//! The host side of the positioner: [`Positioner`], one typed method per
//! command over any [`Transport`], with a move's own, longer timeout; a
//! broken exchange drops whatever late reply may still arrive.

use std::time::Duration;

use super::wire::{Command, DecodeError, Plan, Reply, TERMINATOR};
use crate::line::{LineError, LineIo};
use crate::scpi::{Identity, ScpiError};
use crate::transport::Transport;

/// Why a positioner exchange failed.
#[derive(Debug, thiserror::Error)]
pub enum PositionerError {
    #[error(transparent)]
    Line(#[from] LineError),

    #[error("{device}: bad reply to {command}: {reason}")]
    BadReply {
        device: String,
        command: String,
        reason: DecodeError,
    },

    #[error("{device}: {command} failed: {error}")]
    Device {
        device: String,
        command: String,
        error: ScpiError,
    },
}

/// Timing of the positioner driver.
#[derive(Debug, Clone)]
pub struct PositionerConfig {
    /// Wait for the reply of a query.
    pub timeout: Duration,
    /// Wait for a move to finish.
    pub move_timeout: Duration,
}

impl Default for PositionerConfig {
    fn default() -> Self {
        PositionerConfig {
            timeout: Duration::from_secs(2),
            move_timeout: Duration::from_secs(120),
        }
    }
}

/// The host-side driver of the positioner.
#[derive(Debug)]
pub struct Positioner<T> {
    io: LineIo<T>,
    config: PositionerConfig,
}

impl<T: Transport> Positioner<T> {
    pub fn new(transport: T, config: PositionerConfig) -> Self {
        Positioner {
            io: LineIo::new(transport),
            config,
        }
    }

    pub fn identify(&mut self) -> Result<Identity, PositionerError> {
        self.exchange(&Command::Identify, |r| match r {
            Reply::Identity(id) => Ok(id),
            other => Err(other),
        })
    }

    /// How many poses `plan` holds.
    pub fn plan_count(&mut self, plan: Plan) -> Result<u32, PositionerError> {
        self.exchange(&Command::PlanCount(plan), |r| match r {
            Reply::Count(n) => Ok(n),
            other => Err(other),
        })
    }

    /// Moves to pose `index` of `plan` and returns once it has arrived.
    pub fn move_to(&mut self, plan: Plan, index: u32) -> Result<(), PositionerError> {
        self.exchange(&Command::Move(plan, index), |r| match r {
            Reply::Ok => Ok(()),
            other => Err(other),
        })
    }

    /// The pose the stage stands at, if any.
    pub fn position_index(&mut self) -> Result<Option<(Plan, u32)>, PositionerError> {
        self.exchange(&Command::PositionIndex, |r| match r {
            Reply::Index(i) => Ok(i),
            other => Err(other),
        })
    }

    /// Sends `cmd` and reads its reply, which `pick` takes apart (or hands
    /// back when it is another command's).
    fn exchange<R>(
        &mut self,
        cmd: &Command,
        pick: impl FnOnce(Reply) -> Result<R, Reply>,
    ) -> Result<R, PositionerError> {
        self.io.drop_stale()?;
        self.io
            .write_line(&cmd.to_line(), TERMINATOR)
            .map_err(|e| PositionerError::Line(e.into()))?;
        let timeout = match cmd {
            Command::Move(..) => self.config.move_timeout,
            _ => self.config.timeout,
        };
        let line = self.io.read_nonblank_line(timeout)?;
        let reply = Reply::parse(cmd, &line).map_err(|reason| {
            self.io.mark_stale();
            PositionerError::BadReply {
                device: self.io.name().to_owned(),
                command: cmd.to_line(),
                reason,
            }
        })?;
        match reply {
            Reply::Error(error) => Err(PositionerError::Device {
                device: self.io.name().to_owned(),
                command: cmd.to_line(),
                error,
            }),
            r => pick(r).map_err(|other| PositionerError::BadReply {
                device: self.io.name().to_owned(),
                command: cmd.to_line(),
                reason: DecodeError::Unexpected(other.to_line()),
            }),
        }
    }
}
