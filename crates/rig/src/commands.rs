//! What each subcommand does: read its inputs, call the pipeline, write its
//! outputs and say where.

use crate::capture::commands as instrument;
use crate::capture::progress;
use crate::capture::{CaptureRequest, LinkMode};
use crate::cli::{
    BoundArgs, CalibrateArgs, CaptureArgs, Cli, Command, DemoArgs, DevicesArgs, EvaluateArgs,
    LinkArgs, LocalizeArgs, SimCommand, SimulateArgs, StartArg,
};
use crate::config::RigConfig;
use crate::pipeline;
use crate::report::{Row, table};
use anyhow::{Context, Result};
use calib::CalibrationFile;
use localize::capture::Capture;
use localize::capture::CaptureKind;
use localize::localizer::StartMode;
use localize::truth::Truth;
use std::path::{Path, PathBuf};

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Simulate(a) => simulate(&a),
        Command::Calibrate(a) => calibrate(&a),
        Command::Localize(a) => localize_cmd(&a),
        Command::Evaluate(a) => evaluate(&a),
        Command::Bound(a) => bound(&a),
        Command::Demo(a) => demo(&a),
        Command::Plan(c) => crate::plan::command(&c),
        Command::Report(a) => {
            let path = crate::report::page::write_report(&a.dir)?;
            println!("wrote {}", path.display());
            Ok(())
        }
        Command::Sim(SimCommand::Serve(a)) => crate::serve::serve(&a),
        Command::Sim(SimCommand::FaultsReport(a)) => Ok(crate::faults_report::command(&a)?),
        Command::Devices(a) => devices(&a),
        Command::Configure(a) => configure(&a),
        Command::CaptureCalibration(a) => capture(&a, CaptureKind::Calibration),
        Command::CaptureTrajectory(a) => capture(&a, CaptureKind::Trajectory),
        Command::Track(a) => crate::track::command(&a),
    }
}

fn link_mode(a: &LinkArgs) -> LinkMode {
    match (&a.record, &a.replay) {
        (_, Some(dir)) => LinkMode::Replay(dir.clone()),
        (Some(dir), None) => LinkMode::Record(dir.clone()),
        (None, None) => LinkMode::Serial,
    }
}

fn devices(a: &DevicesArgs) -> Result<()> {
    let config = read_config(&a.config)?;
    let report = instrument::devices_report(&config, &link_mode(&a.link))?;
    print!("{report}");
    anyhow::ensure!(
        report.all_answered(),
        "not every device in {} answered",
        a.config.display()
    );
    Ok(())
}

fn configure(a: &DevicesArgs) -> Result<()> {
    let config = read_config(&a.config)?;
    let nodes = instrument::configure(&config, &link_mode(&a.link))?;
    for n in &nodes {
        println!(
            "node {:>3}: MUX threshold {}, DFT length {}, path mode {} (read back)",
            n.address,
            n.mux_threshold,
            n.dft_length,
            n.path_mode.as_str()
        );
    }
    Ok(())
}

fn capture(a: &CaptureArgs, kind: CaptureKind) -> Result<()> {
    let mut config = read_config(&a.config)?;
    if a.no_tachymeter {
        // The instruments the capture opens are those [devices] names.
        if let Some(d) = config.devices.as_mut() {
            d.tachymeter = None;
        }
    }
    let req = CaptureRequest {
        kind,
        out: a.out.clone(),
        points: a.points,
        resume: a.resume,
        calibration: a
            .calibration
            .as_deref()
            .map(CalibrationFile::read_without_covariances)
            .transpose()?,
    };
    let mut bar = progress::for_stderr();
    let s = instrument::run_capture(&config, &link_mode(&a.link), &req, bar.as_mut())
        .with_context(|| format!("capture {} stopped; --resume continues it", a.out.display()))?;
    println!(
        "{} points in {} ({} taken now in {:.1} s, {:.2} points/s); recoveries: {} node reboots, {} re-triggers, {} prism searches ({} third prisms aimed from two, {} measured again), {} TX restarts, {} port reopens; {} points marked with missing sensors",
        s.points,
        a.out.display(),
        s.written,
        s.elapsed_s,
        s.points_per_second(),
        s.node_reboots,
        s.retriggers,
        s.prism_searches,
        s.prisms_aimed_from_two,
        s.prism_rounds,
        s.tx_recoveries,
        s.port_reopens,
        s.marked_missing
    );
    let t = s.link_total();
    println!(
        "radio link: {} frames sent, {} retries, {} requests lost, {:.1} % of frames answered",
        t.frames_sent,
        t.retries,
        t.lost,
        100.0 * t.success_rate()
    );
    print!("{}", s.link_report());
    Ok(())
}

/// Where a capture through the instruments left the prism labelling of
/// some points open (a symmetric mount), decides it by the field
/// (`calib::host::resolve_labels`) before calibrating.
pub fn resolve_labels(config: &RigConfig, capture: &mut Capture) -> Result<()> {
    let calib::host::Labelling { open, swapped } =
        calib::host::resolve_labels(&config.host(), capture, 8)?;
    if open > 0 {
        eprintln!(
            "note: {open} points had two possible prism labellings; {swapped} were swapped to the one the field fits"
        );
    }
    Ok(())
}

/// Read a capture, printing any warning (a torn last line) to stderr.
pub fn read_capture(path: &Path) -> Result<Capture> {
    let (capture, warnings) = Capture::read(path)?;
    for w in warnings {
        eprintln!("warning: {w}");
    }
    Ok(capture)
}

fn read_config(path: &Path) -> Result<RigConfig> {
    Ok(RigConfig::read(path)?)
}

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
    let config = RigConfig::from_host_view(&scenario.host_view());
    std::fs::write(
        &files.config,
        crate::config::with_comment(&config.to_toml(), scenario.name()),
    )
    .with_context(|| format!("cannot write {}", files.config.display()))?;
    sim.write(out)?;
    crate::oracle::write_true_calibration(scenario, out)?;
    Ok(files)
}

fn simulate(a: &SimulateArgs) -> Result<()> {
    let files = simulate_into(&a.scenario, &a.out, a.seed, a.noise_free)?;
    println!(
        "wrote {}, {}, {}, {}, {}, {}",
        files.config.display(),
        files.calibration.display(),
        files.trajectory.display(),
        files.calibration_truth.display(),
        files.trajectory_truth.display(),
        files.true_calibration.display()
    );
    Ok(())
}

fn calibrate(a: &CalibrateArgs) -> Result<()> {
    if a.anchors && a.method != crate::cli::MethodArg::SelfCal {
        anyhow::bail!("--anchors applies to --method self only");
    }
    let config = read_config(&a.config)?;
    let mut capture = read_capture(&a.capture)?;
    resolve_labels(&config, &mut capture)?;
    pipeline::check_sensors(&config, &capture, &a.config.display().to_string())?;
    let method = match a.method {
        crate::cli::MethodArg::SelfCal => match a.model {
            Some(crate::cli::ModelArg::Room) if a.anchors => anyhow::bail!(
                "--anchors applies to the point-dipole self-calibration only (--model dipole): the room-aware self-calibration uses no reference"
            ),
            Some(crate::cli::ModelArg::Room) => pipeline::CalibrationMethod::SelfCalRoom,
            None if config.names_a_room() && !a.anchors => pipeline::CalibrationMethod::SelfCalRoom,
            _ => pipeline::CalibrationMethod::SelfCal { anchors: a.anchors },
        },
        crate::cli::MethodArg::Paper => pipeline::CalibrationMethod::Paper,
        crate::cli::MethodArg::Joint => match a.model {
            Some(crate::cli::ModelArg::Room) => pipeline::CalibrationMethod::JointRoom,
            Some(crate::cli::ModelArg::Dipole) => pipeline::CalibrationMethod::Joint,
            None if config.names_a_room() => pipeline::CalibrationMethod::JointRoom,
            None => pipeline::CalibrationMethod::Joint,
        },
    };
    if a.model == Some(crate::cli::ModelArg::Room) && a.method == crate::cli::MethodArg::Paper {
        anyhow::bail!(
            "--model room applies to --method joint and self only (the paper's calibration fits the point dipole)"
        );
    }
    let report = pipeline::calibrate_with(&config, &capture, method)?;
    report.file.write(&a.out)?;
    let bound = report
        .room_calibration
        .as_ref()
        .and_then(|c| pipeline::room_calibration_bound(&config, &capture, c))
        .or_else(|| pipeline::calibration_bound(&config, &capture, &report.file));
    print!("{}", calibration_summary(&report, bound.as_ref()));
    println!("wrote {}", a.out.display());
    // The file is the lab's to judge: it is written, and the verdict (also
    // in its [consistency] table) says loudly why its model fails.
    if report.diagnosis.as_ref().is_some_and(|d| !d.passed) {
        eprintln!(
            "warning: the joint calibration fails its χ² test: its G does not explain the data to the noise, and localizing with {} will say so for every pose; the verdict above says where the residual sits and why",
            a.out.display()
        );
    }
    Ok(())
}

fn start_mode(s: StartArg) -> StartMode {
    match s {
        StartArg::Recursive => StartMode::Recursive,
        StartArg::Reference => StartMode::Reference,
    }
}

fn localize_cmd(a: &LocalizeArgs) -> Result<()> {
    let config = read_config(&a.config)?;
    // Parsed, fitted and formatted on every core (localize::batch).
    let threads = localize::batch::threads();
    let calibration = || {
        a.calibration
            .as_deref()
            .map(CalibrationFile::read_without_covariances)
            .transpose()
    };
    let with_model = |config: RigConfig, calibration| match a.model {
        Some(crate::cli::ModelArg::Dipole) => pipeline::point_dipole_host(&config, calibration),
        _ => (config, calibration),
    };
    let config_name = a.config.display().to_string();
    let (rows, csv) = if a.filter || a.smooth {
        // The filter needs the whole capture in memory.
        let (capture, warnings) = localize::batch::read_capture(&a.capture, threads)?;
        for w in warnings {
            eprintln!("warning: {w}");
        }
        pipeline::check_sensors(&config, &capture, &config_name)?;
        let (config, calibration) = with_model(config, calibration()?);
        let rows = crate::track::localize_tracked(&config, &capture, calibration.as_ref(), a)?;
        let csv = localize::batch::poses_csv(&rows, threads);
        (rows, csv)
    } else {
        // Each record is parsed, fitted and formatted by one thread in one
        // pass. The header is checked first; the calibration is read while
        // the other threads read the first chunks, and its errors come
        // before the capture body's, as when one followed the other.
        let file = localize::batch::CaptureFile::open(&a.capture)?;
        pipeline::check_header_sensors(&config, file.header(), &config_name)?;
        let make = || -> Result<localize::localizer::Localizer> {
            let (config, calibration) = with_model(config, calibration()?);
            let mut localizer = pipeline::localizer(&config, calibration.as_ref())?;
            // Each fit stops within a thirtieth of its σ of the minimum,
            // not at the arithmetic's precision: the same poses to well
            // below their bound, in a third of the iterations.
            localizer.options = localize::solver::SolverOptions::statistical();
            Ok(localizer)
        };
        let done = file.localize_with(make, start_mode(a.start), threads)??;
        for w in &done.warnings {
            eprintln!("warning: {w}");
        }
        (done.rows, done.csv)
    };
    std::fs::write(&a.out, csv).with_context(|| format!("writing {}", a.out.display()))?;
    let converged = rows.iter().filter(|r| r.converged).count();
    let dropped: usize = rows.iter().map(|r| r.sensors_dropped).sum();
    println!(
        "{} points, {} converged, {} sensor readings dropped (saturated); wrote {}",
        rows.len(),
        converged,
        dropped,
        a.out.display()
    );
    Ok(())
}

fn evaluate(a: &EvaluateArgs) -> Result<()> {
    let capture = read_capture(&a.capture)?;
    let poses = localize::poses_csv::read(&a.poses)?;
    let truth = a.truth.as_deref().map(Truth::read).transpose()?;
    let e = pipeline::evaluate(&capture, &poses, truth.as_ref())?;
    if a.json {
        println!("{}", serde_json::to_string(&e)?);
    } else {
        println!(
            "against the {}: position RMSE {:.4} cm (max {:.4} cm), angle RMSE {:.4}°, {} points, {} converged",
            e.against,
            e.rmse_position_m * 100.0,
            e.max_position_m * 100.0,
            e.rmse_angle_deg,
            e.points,
            e.converged
        );
    }
    Ok(())
}

fn bound(a: &BoundArgs) -> Result<()> {
    let config = read_config(&a.config)?;
    let capture = read_capture(&a.capture)?;
    pipeline::check_sensors(&config, &capture, &a.config.display().to_string())?;
    let truth = a.truth.as_deref().map(Truth::read).transpose()?;
    let calibration = a
        .calibration
        .as_deref()
        .map(CalibrationFile::read)
        .transpose()?;
    // A room-aware calibration's bound is the room's, with every estimate's
    // uncertainty; any other's is model.md's point dipole.
    let room = match &calibration {
        Some(c) => pipeline::room_bound(&config, &capture, truth.as_ref(), c)?,
        None => None,
    };
    let b = match room {
        Some(b) => b,
        None => pipeline::bound(&config, &capture, truth.as_ref(), calibration.as_ref())?,
    };
    if let (Some(c), Some(path)) = (&calibration, &a.calibration) {
        if c.holds_room_estimates() && c.room_covariance.is_none() {
            eprintln!(
                "note: {} has room estimates but no [room_covariance]: these bounds are the point dipole's at the surveyed positions with its G covariance alone",
                path.display()
            );
        }
    }
    if a.json {
        println!("{}", serde_json::to_string(&b)?);
    } else {
        print!("{}", bound_lines(&b));
    }
    Ok(())
}

/// The bounds of a summary, one line each, RMS over its poses.
fn bound_lines(b: &pipeline::BoundSummary) -> String {
    let mut out = format!(
        "Cramér-Rao bound at the {} poses: position {:.5} cm, angle {:.5}°, {} points\n",
        b.at,
        b.rmse_position_m * 100.0,
        b.rmse_angle_deg,
        b.points
    );
    if let (Some(p), Some(a)) = (b.adc_rmse_position_m, b.adc_rmse_angle_deg) {
        out += &format!(
            "with the ADC's quantisation floor on every coil: position {:.5} cm, angle {:.5}°\n",
            p * 100.0,
            a
        );
    }
    if let (Some(p), Some(a)) = (b.calibrated_rmse_position_m, b.calibrated_rmse_angle_deg) {
        out += &format!(
            "and the calibration's own uncertainty: position {:.5} cm, angle {:.5}°\n",
            p * 100.0,
            a
        );
    }
    out
}

/// What `rig calibrate` prints: the χ² test, how a self-calibration went,
/// the flagged points, each sensor's fit and the bound at the refined poses.
pub fn calibration_summary(
    report: &pipeline::CalibrationReport,
    bound: Option<&pipeline::BoundSummary>,
) -> String {
    let mut out = String::new();
    match (&report.diagnosis, report.consistency) {
        (Some(d), _) => out += &d.to_string(),
        (None, Some((chi2, dof, p))) => {
            out += &format!("χ² {chi2:.1} for {dof:.0} degrees of freedom (p = {p:.3})\n");
        }
        (None, None) => {}
    }
    if let Some(s) = report.self_calibration {
        let start = if s.started_from_anchors {
            "G started from the anchors"
        } else {
            "G started from the field alone"
        };
        out += &format!(
            "{start}; {} round{}; {} anchors with prisms in the fit\n",
            s.rounds,
            if s.rounds == 1 { "" } else { "s" },
            s.anchors_used
        );
    }
    if let Some(g) = &report.room_geometry {
        out += &g.to_string();
    }
    for k in &report.flagged {
        out +=
            &format!("point k={k}: the prisms disagree with the field; its prisms were not used\n");
    }
    for s in &report.file.sensors {
        out += &format!(
            "sensor {:>3}: {} points, cost {:.1}\n",
            s.address, s.points, s.residual
        );
    }
    if let Some(b) = bound {
        out += &bound_lines(b);
    }
    out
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
    // As in the lab: calibrate first, so that the trajectory's prisms are
    // labelled by the calibrated field.
    let mut cal_capture = read_capture(&files.calibration)?;
    resolve_labels(&lab.config, &mut cal_capture)?;
    req.calibration = Some(pipeline::calibrate(&lab.config, &cal_capture)?);
    req.kind = CaptureKind::Trajectory;
    req.out = files.trajectory.clone();
    instrument::run_capture(&lab.config, &LinkMode::Serial, &req, &mut quiet)
        .context("trajectory capture through the virtual lab")?;
    lab.server
        .stop()
        .context("the virtual lab did not stop cleanly")?;
    analyze_demo(&files, out)
}

/// Calibrate, localize four ways, evaluate against the truth and bound.
pub fn analyze_demo(files: &SimulatedFiles, out: &Path) -> Result<DemoResult> {
    let files = files.clone();
    let config = read_config(&files.config)?;
    let mut cal_capture = read_capture(&files.calibration)?;
    resolve_labels(&config, &mut cal_capture)?;
    let traj = read_capture(&files.trajectory)?;
    let truth = Truth::read(&files.trajectory_truth)?;
    let paper =
        pipeline::calibrate_with(&config, &cal_capture, pipeline::CalibrationMethod::Paper)?.file;
    paper.write(&out.join("calibration.paper.toml"))?;
    let joint_report =
        pipeline::calibrate_with(&config, &cal_capture, pipeline::CalibrationMethod::Joint)?;
    let joint = joint_report.file.clone();
    let calibration_file = out.join("calibration.toml");
    joint.write(&calibration_file)?;
    // A room rig.toml names is beyond what these calibrations model: their
    // cases run on model.md's point-dipole host, and the oracle shows what
    // the room model allows on the same capture.
    let room = config.names_a_room();
    let (host, _) = pipeline::point_dipole_host(&config, None);
    let mut table = DemoTable {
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
        match pipeline::calibrate_with(
            &config,
            &cal_capture,
            pipeline::CalibrationMethod::SelfCalRoom,
        ) {
            Ok(report) => {
                report.file.write(&out.join("calibration.self.room.toml"))?;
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
        table.bound("bound with the ADC floor", p, a);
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

fn demo(a: &DemoArgs) -> Result<()> {
    let scenario = match &a.scenario {
        Some(p) => fixtures::scenario::Scenario::load(p)?,
        None => fixtures::scenario::Scenario::office()?,
    };
    let started = std::time::Instant::now();
    let result = if a.offline {
        run_demo(&scenario, &a.out, a.seed)?
    } else {
        run_demo_instruments(&scenario, &a.out, a.seed)?
    };
    let seed = a.seed.unwrap_or(scenario.seed());
    print!(
        "{}",
        table(
            &format!(
                "The paper's experiment in the virtual lab ({}): scenario {}, noise seed {seed}",
                if a.offline {
                    "offline"
                } else {
                    "captured through the instruments on pseudo-terminals"
                },
                scenario.name()
            ),
            &result.rows
        )
    );
    println!();
    println!(
        "Errors against the virtual lab's truth; the paper's figures are its measurements in a real office."
    );
    for note in &result.notes {
        println!("{note}");
    }
    println!(
        "files in {}: rig.toml, calibration.jsonl, trajectory.jsonl, *.truth.json, calibration.toml, poses.*.csv",
        a.out.display()
    );
    let page = crate::report::page::write_report(&a.out)?;
    println!("report: {}", page.display());
    println!("took {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}
