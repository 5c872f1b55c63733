//! The lab, run from the host: its configuration (rig.toml), the offline
//! steps over its captures (calibrate, eq. 36; localize, eq. 38; evaluate,
//! eq. 39-41; the Cramér-Rao bound), captures taken through its
//! instruments with recovery from their faults, and the TX tracked live.
//! The command line (`rig`) is a thin layer over this crate.

pub mod belongs;
pub mod capture;
pub mod config;
pub mod pipeline;
pub mod track;
