//! The device side of the positioner: a request line typed into a
//! [`Command`], or the SCPI error the device answers with `ERR`.

use super::wire::{Command, Plan};
use crate::scpi::ScpiError;
use crate::scpi::device::split_header;

impl Command {
    /// Parses a line (device side). A blank line gives `None` and is not
    /// answered; an error is the reply to send.
    pub fn parse(line: &str) -> Result<Option<Command>, ScpiError> {
        let line = line.trim();
        if line.is_empty() {
            return Ok(None);
        }
        let (header, params) = split_header(line);
        let no_params = |c: Command| {
            if params.is_empty() {
                Ok(Some(c))
            } else {
                Err(ScpiError::new(-108, "Parameter not allowed"))
            }
        };
        let need = || {
            if params.is_empty() {
                Err(ScpiError::new(-109, "Missing parameter"))
            } else {
                Ok(params)
            }
        };
        let plan =
            |s: &str| Plan::from_word(s).ok_or(ScpiError::new(-224, "Illegal parameter value"));
        match header.to_ascii_uppercase().as_str() {
            "*IDN?" => no_params(Command::Identify),
            "POS:INDEX?" | "POSITION:INDEX?" => no_params(Command::PositionIndex),
            "PLAN:COUNT?" => Ok(Some(Command::PlanCount(plan(need()?)?))),
            "MOVE" => {
                let (p, index) = need()?
                    .split_once(',')
                    .ok_or(ScpiError::new(-109, "Missing parameter"))?;
                let p = plan(p)?;
                let index = index.trim();
                if index.is_empty() || !index.chars().all(|c| c.is_ascii_digit()) {
                    return Err(ScpiError::new(-104, "Data type error"));
                }
                let index = index
                    .parse::<u32>()
                    .map_err(|_| ScpiError::out_of_range())?;
                Ok(Some(Command::Move(p, index)))
            }
            _ => Err(ScpiError::undefined_header()),
        }
    }
}
