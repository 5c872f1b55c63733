//! Capturing through the instruments and recovering from their faults
//! (docs/reliability.md).
//!
//! - [`link`]: how a port is reached (serial, recorded, replayed) and a
//!   [`link::Reconnecting`] that reopens a port that vanished and came back;
//! - [`instruments`]: the four drivers of `[devices]`, each on its own
//!   worker thread, bridged to tokio;
//! - [`nodes`]: settings, reboot detection, trigger and reading of the
//!   sensor nodes;
//! - [`aim`]: the tachymeter's prisms and the reference pose;
//! - [`session`]: one capture, point by point, written as it is taken;
//! - [`progress`]: a bar on a terminal, lines elsewhere;
//! - [`commands`]: `rig devices`, `rig configure`, `rig capture-*`.
//!
//! A replayed session, the virtual lab's pseudo-terminals and its
//! in-process pipes (`LinkMode::InProcess`, the fast tests in
//! crates/rig/tests/capture_recovery.rs) run
//! exactly the code a real port does; only how a link is opened differs.

pub mod aim;
pub mod commands;
pub mod error;
pub mod instruments;
pub mod link;
pub mod nodes;
pub mod progress;
pub mod session;

pub use error::CaptureError;
pub use instruments::Instruments;
pub use link::LinkMode;
pub use session::{CaptureRequest, CaptureSummary, capture};
