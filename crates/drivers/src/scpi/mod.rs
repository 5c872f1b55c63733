//! The TX board: a SCPI line protocol, as instrument-control clients expect.
//!
//! Lines end in LF (CR LF accepted). Commands are case-insensitive and take
//! the SCPI long or short form of each mnemonic (`OUTPut`, `FREQuency`,
//! `MEASure:CURRent?`, ...); several may share a line separated by `;`.
//! Setters produce no reply; errors go to the device's error queue, read
//! with `SYST:ERR?`.
//!
//! Over-current: the board latches bit 1 (value 2, "CURRent") of the
//! questionable status event register (`STAT:QUES?`, cleared by reading or
//! `*CLS`), switches its output off and queues
//! `-300,"Device-specific error;over-current"`.
//!
//! Both sides live here, split by role:
//! - [`codes`]: the error queue's entries [`ScpiError`] and the status bit;
//! - [`wire`]: the commands' lines and the replies' formats and decoders,
//!   with typed [`DecodeError`]s;
//! - [`device`]: [`parse_program`] / [`Command::parse`] for the device side
//!   (the emulator), and its [`ErrorQueue`];
//! - [`driver`]: the host driver [`TxBoard`].

pub mod codes;
pub mod device;
pub mod driver;
pub mod wire;

pub use codes::{QUES_OVER_CURRENT, ScpiError};
pub use device::{ErrorQueue, parse_program};
pub use driver::{TxBoard, TxBoardConfig, TxBoardError};
pub use wire::{
    Command, DecodeError, Identity, TERMINATOR, format_bool, format_number, parse_number_reply,
};

#[cfg(test)]
mod tests;
