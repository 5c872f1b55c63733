//! The positioner: the motion stage that carries the TX between the poses of
//! a plan (in the lab a person does it; in the virtual lab an emulator on its
//! own port).
//!
//! A small SCPI-like line protocol. Unlike SCPI setters, every line gets
//! exactly one reply line, so the host never has to guess whether a command
//! worked: `OK`, a value, or `ERR <code>,"<text>"` with SCPI error codes. The
//! positioner knows pose indices only; it never reveals where a pose is.
//!
//! | request | reply |
//! |---|---|
//! | `*IDN?` | `<manufacturer>,<model>,<serial>,<firmware>` |
//! | `PLAN:COUNT? CAL` / `PLAN:COUNT? TRAJ` | `<n>` |
//! | `MOVE CAL,<i>` / `MOVE TRAJ,<i>` | `OK` once arrived |
//! | `POS:INDEX?` | `CAL,<i>`, `TRAJ,<i>` or `NONE` |
//!
//! Both sides live here, split by role:
//! - [`wire`]: plans, commands and replies with their lines, and the host's
//!   strict reply decoder with typed [`DecodeError`]s;
//! - [`device`]: [`Command::parse`] for the device side (the emulator);
//! - [`driver`]: the host driver [`Positioner`].

pub mod device;
pub mod driver;
pub mod wire;

pub use driver::{Positioner, PositionerConfig, PositionerError};
pub use wire::{Command, DecodeError, Plan, Reply, TERMINATOR};

#[cfg(test)]
mod tests;
