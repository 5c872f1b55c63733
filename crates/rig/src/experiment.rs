//! The paper's experiment in the virtual lab: a scenario simulated offline
//! or served on pseudo-terminals and captured through the instruments, then
//! calibrated by every method, localized from the references and
//! recursively, and held against the truth and the bounds. `rig demo`,
//! `rig simulate`, the report's and the planner's tests share it.

use crate::inputs::{LABEL_ROUNDS, read_capture, read_config, resolve_labels};
use crate::report::Row;
use anyhow::{Context, Result};
use calib::CalibrationFile;
use lab::capture::commands as instrument;
use lab::capture::progress;
use lab::capture::{CaptureRequest, LinkMode};
use lab::config::RigConfig;
use lab::pipeline;
use localize::capture::{Capture, CaptureKind};
use localize::localizer::StartMode;
use localize::truth::Truth;
use std::path::{Path, PathBuf};

/// The files `rig simulate` writes.
#[derive(Debug, Clone)]
pub struct SimulatedFiles {
    pub config: PathBuf,
    pub calibration: PathBuf,
    pub trajectory: PathBuf,
    pub calibration_truth: PathBuf,
    pub trajectory_truth: PathBuf,
    /// The oracle: the lab's truth as a calibration file.
    pub true_calibration: PathBuf,
}

impl SimulatedFiles {
    /// Every file, in the order `rig simulate` names them.
    pub fn all(&self) -> [&PathBuf; 6] {
        [
            &self.config,
            &self.calibration,
            &self.trajectory,
            &self.calibration_truth,
            &self.trajectory_truth,
            &self.true_calibration,
        ]
    }

    pub fn in_dir(dir: &Path) -> Self {
        Self {
            config: dir.join("rig.toml"),
            calibration: dir.join("calibration.jsonl"),
            trajectory: dir.join("trajectory.jsonl"),
            calibration_truth: dir.join("calibration.truth.json"),
            trajectory_truth: dir.join("trajectory.truth.json"),
            true_calibration: dir.join(crate::oracle::TRUE_CALIBRATION),
        }
    }
}

/// Load a scenario and simulate it into `out`.
pub fn simulate_into(
    scenario: &Path,
    out: &Path,
    seed: Option<u64>,
    noise_free: bool,
) -> Result<SimulatedFiles> {
    let scenario = fixtures::scenario::Scenario::load(scenario)?;
    simulate_scenario(&scenario, out, seed, noise_free)
}

pub fn simulate_scenario(
    scenario: &fixtures::scenario::Scenario,
    out: &Path,
    seed: Option<u64>,
    noise_free: bool,
) -> Result<SimulatedFiles> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let files = SimulatedFiles::in_dir(out);
    let seed = seed.unwrap_or(scenario.seed());
    let sim = fixtures::simulate::simulate(scenario, seed, noise_free)?;
    let config = crate::sim::host_config(&scenario.host_view());
    std::fs::write(
        &files.config,
        crate::sim::with_comment(&config.to_toml(), scenario.name()),
    )
    .with_context(|| format!("cannot write {}", files.config.display()))?;
    sim.write(out)?;
    crate::oracle::write_true_calibration(scenario, out)?;
    Ok(files)
}

/// The demo's results, for the table and for tests.
#[derive(Debug, Clone)]
pub struct DemoResult {
    pub rows: Vec<Row>,
    /// What the table cannot hold: why a calibration refused or failed its
    /// χ² test, and which host each case ran on.
    pub notes: Vec<String>,
    pub files: SimulatedFiles,
    pub calibration_file: PathBuf,
}

/// The demo's table as it is built: each case is one call.
struct DemoTable<'a> {
    steps: crate::report::Steps,
    out: &'a Path,
    trajectory: &'a Capture,
    truth: &'a Truth,
    rows: Vec<Row>,
    notes: Vec<String>,
}

impl DemoTable<'_> {
    /// Localize the trajectory on `host` with `calibration` from `mode`,
    /// write the poses to `file` and add the case's errors against the
    /// truth; `paper` is the paper's measured (position m, angle °), where
    /// it reports one. Returns the poses.
    fn localized(
        &mut self,
        name: &str,
        host: &RigConfig,
        calibration: Option<&CalibrationFile>,
        mode: StartMode,
        file: &str,
        paper: Option<(f64, f64)>,
    ) -> Result<Vec<localize::poses_csv::PoseRow>> {
        let poses = pipeline::localize(host, self.trajectory, calibration, mode)?;
        localize::poses_csv::write(&self.out.join(file), &poses)?;
        let e = pipeline::evaluate(self.trajectory, &poses, Some(self.truth))?;
        self.steps.done(format_args!("localized: {name}"));
        self.rows.push(Row::figures(
            name,
            e.rmse_position_m,
            e.rmse_angle_deg,
            Some((e.converged, e.points)),
            paper,
        ));
        Ok(poses)
    }

    /// A case that has no figures, `why` in their place.
    fn without_figures(&mut self, name: &str, why: &str) {
        self.rows.push(Row::without_figures(name, why));
    }

    /// A bound's row, RMS over the trajectory.
    fn bound(&mut self, name: &str, position_m: f64, angle_deg: f64) {
        self.rows
            .push(Row::figures(name, position_m, angle_deg, None, None));
    }

    /// A line under the table.
    fn note(&mut self, text: String) {
        self.notes.push(text);
    }
}

/// The paper's experiment: simulate, calibrate, localize four ways, bound.
pub fn run_demo(
    scenario: &fixtures::scenario::Scenario,
    out: &Path,
    seed: Option<u64>,
) -> Result<DemoResult> {
    let files = simulate_scenario(scenario, out, seed, false)?;
    analyze_demo(&files, out)
}

/// The paper's experiment through the instruments: the virtual lab served on
/// pseudo-terminals at full speed, both captures taken through the drivers
/// exactly as in the lab, then the same analysis as [`run_demo`].
pub fn run_demo_instruments(
    scenario: &fixtures::scenario::Scenario,
    out: &Path,
    seed: Option<u64>,
) -> Result<DemoResult> {
    let files = SimulatedFiles::in_dir(out);
    // A capture never overwrites one; the demo's own are its to replace.
    for f in [&files.calibration, &files.trajectory] {
        if f.exists() {
            std::fs::remove_file(f).with_context(|| format!("cannot remove {}", f.display()))?;
        }
    }
    let mut options = fixtures::serve::ServeOptions::new(seed.unwrap_or(scenario.seed()));
    options.speed = 0.0;
    let steps = crate::report::Steps::new("demo");
    let lab = crate::serve::start(scenario, out, options)?;
    let mut quiet = progress::Quiet;
    let mut req = CaptureRequest {
        kind: CaptureKind::Calibration,
        out: files.calibration.clone(),
        points: None,
        resume: false,
        calibration: None,
    };
    instrument::run_capture(&lab.config, &LinkMode::Serial, &req, &mut quiet)
        .context("calibration capture through the virtual lab")?;
    steps.done("the calibration capture through the instruments");
    // As in the lab: calibrate first, so that the trajectory's prisms are
    // labelled by the calibrated field.
    let mut cal_capture = read_capture(&files.calibration)?;
    // Quietly: the analysis below resolves the same capture again and says so.
    calib::host::resolve_labels(&lab.config.host(), &mut cal_capture, LABEL_ROUNDS)?;
    req.calibration = Some(pipeline::calibrate(&lab.config, &cal_capture)?);
    req.kind = CaptureKind::Trajectory;
    req.out = files.trajectory.clone();
    instrument::run_capture(&lab.config, &LinkMode::Serial, &req, &mut quiet)
        .context("trajectory capture through the virtual lab")?;
    steps.done("the trajectory capture through the instruments");
    lab.server
        .stop()
        .context("the virtual lab did not stop cleanly")?;
    analyze_demo(&files, out)
}

/// Calibrate, localize four ways, evaluate against the truth and bound.
pub fn analyze_demo(files: &SimulatedFiles, out: &Path) -> Result<DemoResult> {
    let files = files.clone();
    let steps = crate::report::Steps::new("demo");
    let config = read_config(&files.config)?;
    let mut cal_capture = read_capture(&files.calibration)?;
    resolve_labels(&config, &mut cal_capture)?;
    let traj = read_capture(&files.trajectory)?;
    let truth = Truth::read(&files.trajectory_truth)?;
    let paper =
        pipeline::calibrate_with(&config, &cal_capture, pipeline::CalibrationMethod::Paper)?.file;
    paper.write(&out.join("calibration.paper.toml"))?;
    steps.done("the paper's calibration");
    let joint_report =
        pipeline::calibrate_with(&config, &cal_capture, pipeline::CalibrationMethod::Joint)?;
    let joint = joint_report.file.clone();
    let calibration_file = out.join("calibration.toml");
    joint.write(&calibration_file)?;
    steps.done("the joint calibration");
    // A room rig.toml names is beyond what these calibrations model: their
    // cases run on model.md's point-dipole host, and the oracle shows what
    // the room model allows on the same capture.
    let room = config.names_a_room();
    let (host, _) = pipeline::point_dipole_host(&config, None);
    let mut table = DemoTable {
        steps,
        out,
        trajectory: &traj,
        truth: &truth,
        rows: Vec::new(),
        notes: Vec::new(),
    };
    if room {
        table.note(
            "rig.toml names a room (finite loops, conductors): the uncalibrated, paper's, joint and self-calibration cases are model.md's point-dipole host, as the paper's; the room-aware joint and self-calibration and the oracle (the lab's truth) fit the room model.".into(),
        );
    }
    // The same field data with every reference ignored: the self-calibration.
    // In a room it does not model it may refuse, which is its verdict.
    table.steps.start("the self-calibration (the field alone)");
    let selfcal = match pipeline::calibrate_with(
        &host,
        &cal_capture,
        pipeline::CalibrationMethod::SelfCal { anchors: false },
    ) {
        Ok(r) => Ok(r.file),
        Err(pipeline::PipelineError::Host(calib::host::HostError::SelfCal(e))) if room => Err(e),
        Err(e) => return Err(e.into()),
    };
    if let Ok(selfcal) = &selfcal {
        selfcal.write(&out.join("calibration.self.toml"))?;
    }
    table.steps.done("the self-calibration");

    let uncal = Some((0.468, 24.8));
    let measured = Some((0.106, 6.1));
    let r = StartMode::Reference;
    let rec = StartMode::Recursive;
    table.localized(
        "uncalibrated, from reference",
        &host,
        None,
        r,
        "poses.uncalibrated.reference.csv",
        uncal,
    )?;
    table.localized(
        "uncalibrated, recursive",
        &host,
        None,
        rec,
        "poses.uncalibrated.recursive.csv",
        None,
    )?;
    table.localized(
        "paper's calibration, recursive",
        &host,
        Some(&paper),
        rec,
        "poses.paper.recursive.csv",
        measured,
    )?;
    table.localized(
        "paper's calibration, from reference",
        &host,
        Some(&paper),
        r,
        "poses.paper.reference.csv",
        None,
    )?;
    table.localized(
        "joint calibration, recursive",
        &host,
        Some(&joint),
        rec,
        "poses.joint.recursive.csv",
        None,
    )?;
    table.localized(
        "joint calibration, from reference",
        &host,
        Some(&joint),
        r,
        "poses.joint.reference.csv",
        None,
    )?;
    if let Some(verdict) = joint_report.diagnosis.as_ref().and_then(|d| d.verdict()) {
        table.note(format!("joint calibration: {verdict}"));
    }
    const SELF: &str = "self-calibration (no references), recursive";
    match &selfcal {
        Ok(selfcal) => {
            table.localized(
                SELF,
                &host,
                Some(selfcal),
                rec,
                "poses.self.recursive.csv",
                None,
            )?;
        }
        Err(e) => {
            table.without_figures(SELF, "refused: its χ² test failed (below)");
            table.note(format!("self-calibration refused: {e}"));
        }
    }
    if room {
        // The joint calibration with the room's unknowns, on the room host.
        let room_joint = pipeline::calibrate_with(
            &config,
            &cal_capture,
            pipeline::CalibrationMethod::JointRoom,
        )?
        .file;
        room_joint.write(&out.join("calibration.room.toml"))?;
        table.steps.done("the room-aware joint calibration");
        table.localized(
            "room-aware joint calibration, from reference",
            &config,
            Some(&room_joint),
            r,
            "poses.room.reference.csv",
            None,
        )?;
        // The same field data with every reference ignored, with the room's
        // unknowns: the room-aware self-calibration, on the room host.
        const ROOM_SELF: &str = "room-aware self-calibration (no references), recursive";
        table
            .steps
            .start("the room-aware self-calibration (the field alone)");
        match pipeline::calibrate_with(
            &config,
            &cal_capture,
            pipeline::CalibrationMethod::SelfCalRoom,
        ) {
            Ok(report) => {
                report.file.write(&out.join("calibration.self.room.toml"))?;
                table.steps.done("the room-aware self-calibration");
                table.localized(
                    ROOM_SELF,
                    &config,
                    Some(&report.file),
                    rec,
                    "poses.self.room.recursive.csv",
                    None,
                )?;
            }
            Err(pipeline::PipelineError::Host(calib::host::HostError::SelfCal(e))) => {
                table.without_figures(ROOM_SELF, "refused: its χ² test failed (below)");
                table.note(format!("room-aware self-calibration refused: {e}"));
            }
            Err(e) => return Err(e.into()),
        }
        let oracle = CalibrationFile::read(&files.true_calibration)?;
        let poses = table.localized(
            "oracle (the lab's truth, room model), from reference",
            &config,
            Some(&oracle),
            r,
            "poses.oracle.reference.csv",
            None,
        )?;
        let rms = |f: &dyn Fn(&localize::poses_csv::PoseRow) -> f64| {
            (poses.iter().map(|r| f(r).powi(2)).sum::<f64>() / poses.len().max(1) as f64).sqrt()
        };
        table.bound(
            "bound with the ADC floor, room model",
            rms(&|r| r.bound_position_m),
            rms(&|r| r.bound_angle_rad).to_degrees(),
        );
        // What the room-aware joint calibration's own uncertainty adds, at
        // the true poses: the bound its error is held to.
        if let Some(b) = pipeline::room_bound(&config, &traj, Some(&truth), &room_joint)? {
            if let (Some(p), Some(a)) = (b.calibrated_rmse_position_m, b.calibrated_rmse_angle_deg)
            {
                table.bound("  and the room-aware joint's uncertainty", p, a);
            }
        }
    }
    let b = pipeline::bound(&host, &traj, Some(&truth), Some(&joint))?;
    table.bound(
        "Cramér-Rao bound (field noise σ)",
        b.rmse_position_m,
        b.rmse_angle_deg,
    );
    if let (Some(p), Some(a)) = (b.adc_rmse_position_m, b.adc_rmse_angle_deg) {
        // In a room, the row above is the room model's: this one is not.
        let name = if room {
            "bound with the ADC floor, point dipole"
        } else {
            "bound with the ADC floor"
        };
        table.bound(name, p, a);
    }
    if let (Some(p), Some(a)) = (b.calibrated_rmse_position_m, b.calibrated_rmse_angle_deg) {
        table.bound("  and the joint G's uncertainty", p, a);
    }
    Ok(DemoResult {
        rows: table.rows,
        notes: table.notes,
        files,
        calibration_file,
    })
}
