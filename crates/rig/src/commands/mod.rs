//! What each subcommand does: one private handler per command, each taking
//! its validated request (`cli` builds them) and never a clap type. What
//! two handlers share lives outside this module (`inputs`, `experiment`,
//! `report`, `pipeline`).

mod bound;
mod calibrate;
mod demo;
mod evaluate;
mod instruments;
mod localize;
mod simulate;

pub use bound::BoundRequest;
pub use calibrate::{CalibrateRequest, Method};
pub use demo::DemoRequest;
pub use evaluate::EvaluateRequest;
pub use instruments::{CaptureCommandRequest, DevicesRequest};
pub use localize::LocalizeRequest;
pub use simulate::SimulateRequest;

use crate::{faults_report, plan, serve, track};
use anyhow::Result;
use std::path::PathBuf;

/// A command with its arguments checked.
#[derive(Debug)]
pub enum Request {
    Simulate(SimulateRequest),
    Calibrate(CalibrateRequest),
    Localize(LocalizeRequest),
    Evaluate(EvaluateRequest),
    Bound(BoundRequest),
    Demo(DemoRequest),
    Report { dir: PathBuf },
    Plan(plan::PlanRequest),
    Serve(serve::ServeRequest),
    FaultsReport(faults_report::FaultsReportRequest),
    Devices(DevicesRequest),
    Configure(DevicesRequest),
    Capture(CaptureCommandRequest),
    Track(track::TrackCommandRequest),
}

/// Which forward model the host fits with, where the user chose one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    /// model.md's point dipole, whatever rig.toml says of the room.
    Dipole,
    /// The room as rig.toml and the calibration describe it (room.md).
    Room,
}

pub fn run(request: Request) -> Result<()> {
    match request {
        Request::Simulate(r) => simulate::run(&r),
        Request::Calibrate(r) => calibrate::run(&r),
        Request::Localize(r) => localize::run(&r),
        Request::Evaluate(r) => evaluate::run(&r),
        Request::Bound(r) => bound::run(&r),
        Request::Demo(r) => demo::run(&r),
        Request::Report { dir } => {
            let path = crate::report::page::write_report(&dir)?;
            println!("wrote {}", path.display());
            Ok(())
        }
        Request::Plan(r) => plan::command(&r),
        Request::Serve(r) => serve::serve(&r),
        Request::FaultsReport(r) => Ok(faults_report::command(&r)?),
        Request::Devices(r) => instruments::devices(&r),
        Request::Configure(r) => instruments::configure(&r),
        Request::Capture(r) => instruments::capture(&r),
        Request::Track(r) => track::command(&r),
    }
}
