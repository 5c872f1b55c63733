//! The positioner's lines, both directions: plans, commands and replies
//! with the line each is sent as, and the host's decoder of a reply to a
//! command. A reply line that is not what its command allows is a
//! [`DecodeError`], never a panic.

use std::fmt;

use crate::scpi::{self, Identity, ScpiError};

/// The line terminator the host sends: SCPI's.
pub use crate::scpi::TERMINATOR;

/// Why a reply line is not what its command allows: each names what came.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// An `ERR` line or an `*IDN?` reply that is not SCPI's form.
    #[error(transparent)]
    Scpi(#[from] scpi::DecodeError),
    #[error("{0:?} is not a pose index or count")]
    NotACount(String),
    #[error("{0:?} is neither OK nor ERR")]
    NotOkOrErr(String),
    #[error("{0:?} is not <plan>,<index>")]
    NotPlanIndex(String),
    #[error("unknown plan {0:?}")]
    UnknownPlan(String),
    /// A well-formed reply of another command.
    #[error("unexpected reply {0:?}")]
    Unexpected(String),
}

/// Which plan of poses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Plan {
    /// The calibration poses, `CAL`.
    Calibration,
    /// The trajectory, `TRAJ`.
    Trajectory,
}

impl Plan {
    pub fn as_str(self) -> &'static str {
        match self {
            Plan::Calibration => "CAL",
            Plan::Trajectory => "TRAJ",
        }
    }

    /// The plan a word names, in either form and any case.
    pub(super) fn from_word(s: &str) -> Option<Plan> {
        match s.trim().to_ascii_uppercase().as_str() {
            "CAL" | "CALIBRATION" => Some(Plan::Calibration),
            "TRAJ" | "TRAJECTORY" => Some(Plan::Trajectory),
            _ => None,
        }
    }
}

impl fmt::Display for Plan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A positioner command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    Identify,
    PlanCount(Plan),
    /// Move to pose `index` (0-based) of a plan.
    Move(Plan, u32),
    PositionIndex,
}

impl Command {
    /// The line the host sends (no terminator).
    pub fn to_line(&self) -> String {
        match self {
            Command::Identify => "*IDN?".into(),
            Command::PlanCount(p) => format!("PLAN:COUNT? {p}"),
            Command::Move(p, i) => format!("MOVE {p},{i}"),
            Command::PositionIndex => "POS:INDEX?".into(),
        }
    }
}

/// A positioner reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reply {
    Identity(Identity),
    Count(u32),
    /// The move finished.
    Ok,
    /// The current pose, `None` before the first pose is reached.
    Index(Option<(Plan, u32)>),
    Error(ScpiError),
}

impl Reply {
    /// The reply line (device side, no terminator).
    pub fn to_line(&self) -> String {
        match self {
            Reply::Identity(id) => id.to_reply(),
            Reply::Count(n) => n.to_string(),
            Reply::Ok => "OK".into(),
            Reply::Index(None) => "NONE".into(),
            Reply::Index(Some((p, i))) => format!("{p},{i}"),
            Reply::Error(e) => format!("ERR {}", e.to_reply()),
        }
    }

    /// Parses the reply to `command` (host side). An `ERR` line is
    /// [`Reply::Error`] whatever the command.
    pub fn parse(command: &Command, line: &str) -> Result<Reply, DecodeError> {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("ERR ") {
            return Ok(Reply::Error(ScpiError::parse_reply(rest)?));
        }
        let count = |s: &str| {
            (!s.is_empty() && s.chars().all(|c| c.is_ascii_digit()))
                .then(|| s.parse::<u32>().ok())
                .flatten()
                .ok_or_else(|| DecodeError::NotACount(s.to_owned()))
        };
        match command {
            Command::Identify => Ok(Reply::Identity(Identity::parse_reply(line)?)),
            Command::PlanCount(_) => count(line).map(Reply::Count),
            Command::Move(..) if line == "OK" => Ok(Reply::Ok),
            Command::Move(..) => Err(DecodeError::NotOkOrErr(line.to_owned())),
            Command::PositionIndex if line == "NONE" => Ok(Reply::Index(None)),
            Command::PositionIndex => {
                let (plan, index) = line
                    .split_once(',')
                    .ok_or_else(|| DecodeError::NotPlanIndex(line.to_owned()))?;
                let plan = Plan::from_word(plan)
                    .ok_or_else(|| DecodeError::UnknownPlan(plan.to_owned()))?;
                Ok(Reply::Index(Some((plan, count(index.trim())?))))
            }
        }
    }
}
