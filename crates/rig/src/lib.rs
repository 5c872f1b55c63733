//! The rig: the command-line program that captures, calibrates, localizes,
//! evaluates and reports, and its TOML configuration. It wires the science
//! (`localize`, `calib`) to the instruments (`drivers`) and to the virtual
//! lab (`fixtures`).

pub mod capture;
pub mod cli;
pub mod commands;
pub mod config;
pub mod experiment;
pub mod faults_report;
pub mod inputs;
pub mod oracle;
pub mod pipeline;
mod plan;
pub mod report;
pub mod serve;
pub mod sim;
pub mod track;
