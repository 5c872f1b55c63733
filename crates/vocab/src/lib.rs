//! The words every crate of the rig shares, each defined once: the address
//! of a sensor node, the signal path a coil is read through and how a node
//! chooses it (Section V of Hehn et al. 2019), what a capture was taken for,
//! and where in a TOML file a problem is.
//!
//! A leaf: it depends on no crate of ours, so that the drivers (which know
//! nothing of dipoles) and the science (which knows nothing of serial ports)
//! can speak of the same node, path and key with one type each.

mod words;

pub mod toml_location;

pub use toml_location::{TomlError, TomlLocation, line_col};
pub use words::{CaptureKind, PathMode, SensorAddress, SignalPath};

#[cfg(feature = "toml")]
pub use toml_location::TomlDocument;
