//! The rig: the command line over `lab` (rig.toml, captures, calibration,
//! localization, tracking), with what needs the virtual lab (`fixtures`):
//! the demo, the served lab, the faults report, the report page and the
//! planner.

pub mod cli;
pub mod commands;
pub mod experiment;
pub mod faults_report;
pub mod inputs;
pub mod oracle;
mod plan;
pub mod report;
pub mod serve;
pub mod sim;
pub mod track;
