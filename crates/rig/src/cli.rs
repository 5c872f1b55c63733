//! The command line of `rig`: one subcommand per step of the lab's work.
//!
//! The clap types stay in this module: each is turned into its command's
//! validated request once, here ([`Request::try_from`]), and a combination
//! of arguments that cannot work is refused before any file is read.

use crate::commands::{self, Request};
use crate::{faults_report, plan, serve, track};
use clap::{Args, Parser, Subcommand, ValueEnum};
use localize::capture::CaptureKind;
use localize::localizer::StartMode;
use nalgebra::Vector3;
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(
    name = "rig",
    version,
    about = "Capture, calibrate, localize and evaluate a 5-DoF magnetic positioning system (Hehn et al. 2019)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Simulate the scenario offline: write rig.toml, both captures and their truth.
    Simulate(SimulateArgs),
    /// Calibrate every sensor's G from a calibration capture (eq. 36).
    Calibrate(CalibrateArgs),
    /// Locate the TX at every point of a capture (eq. 38) and write the poses.
    Localize(LocalizeArgs),
    /// Compare poses with the capture's references or with the truth (eq. 39-41).
    Evaluate(EvaluateArgs),
    /// The Cramér-Rao bound at every point of a capture, RMS over the points.
    Bound(BoundArgs),
    /// The paper's experiment end to end in the virtual lab, with its table.
    Demo(DemoArgs),
    /// One HTML page with the paper's figures of a demo's or a capture's folder.
    Report(ReportArgs),
    /// Plan from the Cramér-Rao bound: the sensors' layout, the calibration poses, the TX drive.
    #[command(subcommand)]
    Plan(PlanCommand),
    /// The virtual lab: `rig sim serve` serves the instruments on pseudo-terminals.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Which instruments answer: node addresses with firmware and settings, TX and tachymeter identity.
    Devices(DevicesArgs),
    /// Push rig.toml's MUX threshold, DFT length and path mode to every node and read them back.
    Configure(DevicesArgs),
    /// Capture the calibration points through the instruments.
    CaptureCalibration(CaptureArgs),
    /// Capture the trajectory through the instruments.
    CaptureTrajectory(CaptureArgs),
    /// Track the TX live: trigger and read the nodes continuously, a pose
    /// with its covariance and status per epoch as JSON lines, the raw
    /// readings kept as a capture, poses served over OpenIGTLink.
    Track(TrackArgs),
}

#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Serve the scenario's instruments on pseudo-terminals and write DIR/rig.toml naming them.
    Serve(ServeArgs),
    /// Capture through the virtual lab under each fault of docs/reliability.md alone and all at once,
    /// compare with a fault-free capture of the same seed, and print the table.
    FaultsReport(FaultsReportArgs),
}

#[derive(Debug, Args)]
pub struct FaultsReportArgs {
    /// Scenario file (default: the office of the paper, shipped with the rig).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Folder for each case's lab and capture (each case's capture is replaced).
    #[arg(long, default_value = "out/faults-report")]
    pub out: PathBuf,
    /// Calibration points per capture (at least 4).
    #[arg(long, default_value_t = 10)]
    pub points: u32,
    /// Seed of the noise and the faults (default: the scenario's seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Add the harsher rows: frame loss 0.1 and 0.2 with byte corruption
    /// 0.01, a node reboot and no_target 0.1 (each takes minutes).
    #[arg(long)]
    pub harsh: bool,
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Folder for rig.toml and the truth files (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Time scale: 1 is real time, 10 ten times faster, 0 as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Seed of the noise, the phases and the tachymeter's errors (default: the scenario's seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// No field noise and no tachymeter noise (the ADC still quantises).
    #[arg(long)]
    pub noise_free: bool,
    /// Also stop when standard input ends, not only on SIGINT or SIGTERM
    /// (for a test or script that holds a pipe to the server).
    #[arg(long)]
    pub stop_at_eof: bool,
}

/// How the instruments are reached, shared by every instrument subcommand.
#[derive(Debug, Args, Clone)]
pub struct LinkArgs {
    /// Record every port's traffic into DIR/<device>.jsonl transcripts.
    #[arg(long, value_name = "DIR", conflicts_with = "replay")]
    pub record: Option<PathBuf>,
    /// Replay the transcripts in DIR instead of opening the ports; any deviation is an error.
    #[arg(long, value_name = "DIR")]
    pub replay: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct DevicesArgs {
    #[arg(long)]
    pub config: PathBuf,
    #[command(flatten)]
    pub link: LinkArgs,
}

#[derive(Debug, Args)]
pub struct CaptureArgs {
    #[arg(long)]
    pub config: PathBuf,
    /// Capture file to write (JSON Lines).
    #[arg(long)]
    pub out: PathBuf,
    /// Points to take (default: as many as the positioner's plan holds).
    #[arg(long)]
    pub points: Option<u32>,
    /// Continue an existing capture after its last complete record.
    #[arg(long)]
    pub resume: bool,
    /// Capture without the total station even if rig.toml names one: the
    /// records have no reference (for `rig calibrate --method self`).
    #[arg(long)]
    pub no_tachymeter: bool,
    /// A calibration file: the field through its G decides the labelling of
    /// unnamed prisms (a symmetric prism mount fits two ways).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    #[command(flatten)]
    pub link: LinkArgs,
}

#[derive(Debug, Args)]
pub struct TrackArgs {
    /// rig.toml with `[devices]` naming the gateway and the TX board.
    #[arg(long)]
    pub config: PathBuf,
    /// The sensors' calibration (`rig calibrate`).
    #[arg(long)]
    pub calibration: PathBuf,
    /// JSON lines, one per epoch (default: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace --out if it exists (the raw readings of --capture are never
    /// written over).
    #[arg(long)]
    pub force: bool,
    /// Serve each pose as an OpenIGTLink TRANSFORM on this TCP port (the
    /// protocol's is 18944; 0: any free port, printed).
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "18944")]
    pub igtl: Option<u16>,
    /// Keep the raw readings as a trajectory capture (`rig localize
    /// --filter` re-runs the track from it).
    #[arg(long, value_name = "FILE")]
    pub capture: Option<PathBuf>,
    /// Stop after this many epochs (default: at Ctrl-C or SIGTERM).
    #[arg(long)]
    pub epochs: Option<u32>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration_s: Option<f64>,
}

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Folder to write into (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the noise, the phases and the tachymeter's errors (default: the scenario's seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// No field noise and no tachymeter noise (the ADC still quantises).
    #[arg(long)]
    pub noise_free: bool,
    /// Replace the files of an earlier simulation in --out.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[arg(long)]
    pub config: PathBuf,
    #[arg(long)]
    pub capture: PathBuf,
    /// Calibration file to write (TOML).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace --out if it exists (without it, an existing file is refused).
    #[arg(long)]
    pub force: bool,
    #[arg(long, value_enum, default_value_t = MethodArg::Joint)]
    pub method: MethodArg,
    /// With `--method self`: use the capture's reference poses as anchors
    /// (four or more start G; with a [tachymeter] in the config their prisms
    /// enter the fit).
    #[arg(long)]
    pub anchors: bool,
    /// The forward model of `--method joint` and `self`: `room` estimates
    /// every sensor's position, its coils' centres and each conductor's
    /// depth with G, then keeps the survey or the positions alone where a
    /// likelihood-ratio test finds the coil centres not needed (the default
    /// where rig.toml names a loop or a conductor; `self` with `--anchors`
    /// keeps the point dipole); `dipole` is model.md's point dipole.
    #[arg(long, value_enum)]
    pub model: Option<ModelArg>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// The paper's eq. (36): each sensor alone, the tachymeter poses taken
    /// as exact, each coil weighed by the field noise σ alone as the paper
    /// does (and so is a localization with the file, eq. 38).
    Paper,
    /// All G and all calibration poses at once, the prisms as a prior; flags
    /// points whose prisms disagree with the field. Where its χ² test
    /// fails, the file is written and a verdict says which sensors and
    /// poses stand out and why.
    Joint,
    /// From the field alone, no reference poses (a capture without a
    /// tachymeter); the sensors' positions, rotations and the TX moment known.
    #[value(name = "self")]
    SelfCal,
}

/// Which forward model the host fits with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModelArg {
    /// model.md's point dipole, whatever rig.toml says of the room.
    Dipole,
    /// The room as rig.toml and the calibration describe it (room.md).
    Room,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum StartArg {
    /// From the previous point's estimate (the first from its reference).
    Recursive,
    /// From each point's reference pose.
    Reference,
}

#[derive(Debug, Args)]
pub struct LocalizeArgs {
    #[arg(long)]
    pub config: PathBuf,
    #[arg(long)]
    pub capture: PathBuf,
    /// Calibration file; without it the nominal G is used (the uncalibrated case).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = StartArg::Recursive)]
    pub start: StartArg,
    /// The forward model: the room where rig.toml names a loop or a
    /// conductor, else the point dipole.
    #[arg(long, value_enum)]
    pub model: Option<ModelArg>,
    /// Track the capture with the filter instead of fitting each point alone
    /// (the bound columns then hold the filter's σ; docs/tracking.md).
    #[arg(long, conflicts_with = "smooth")]
    pub filter: bool,
    /// As --filter, then the fixed-interval smoother over the whole capture.
    #[arg(long)]
    pub smooth: bool,
    /// With --filter/--smooth, the time between points where the capture
    /// records none, s.
    #[arg(long, default_value_t = 0.15)]
    pub interval_s: f64,
    /// Poses file to write (CSV).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace --out if it exists (without it, an existing file is refused).
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Args)]
pub struct EvaluateArgs {
    #[arg(long)]
    pub capture: PathBuf,
    #[arg(long)]
    pub poses: PathBuf,
    /// Truth file of the virtual lab; without it the capture's references are used.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BoundArgs {
    #[arg(long)]
    pub config: PathBuf,
    #[arg(long)]
    pub capture: PathBuf,
    /// Truth file: the bound at the true poses instead of the references.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Calibration file: its G carries the ADC floor into the bound when no truth is given.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The folder (of `rig demo` or `rig simulate` and the steps after it):
    /// rig.toml, trajectory.jsonl and what else it holds; writes DIR/report.html.
    #[arg(long)]
    pub dir: PathBuf,
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Scenario file (default: the office of the paper, shipped with the rig).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Folder to write into.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Seed of the noise (default: the scenario's seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// The old path: simulate the captures offline instead of capturing
    /// them through the instruments on pseudo-terminals.
    #[arg(long)]
    pub offline: bool,
    /// Print the result as Markdown (docs/results.md), without the report
    /// page and the timing.
    #[arg(long)]
    pub markdown: bool,
}

#[derive(Debug, Subcommand)]
pub enum PlanCommand {
    /// Place N sensors (positions and rotations) to minimise the RMS bound
    /// over the trajectory or a volume; write rig.toml (and from a scenario
    /// the scenario) with that layout and the bound maps of both layouts.
    Sensors(PlanSensorsArgs),
    /// Choose K calibration poses (position and TX normal) that minimise the
    /// RMS bound including the calibration's uncertainty over the trajectory
    /// or a volume; write them for the positioner and, from a scenario, the
    /// scenario with them.
    Calibration(PlanCalibrationArgs),
    /// The TX current (or turns) that brings the RMS bound over the targets to X cm.
    Tx(PlanTxArgs),
}

/// Where the lab comes from: a scenario of the virtual lab or a rig.toml.
#[derive(Debug, Args, Clone)]
pub struct LabArgs {
    /// Scenario file (TOML) of the virtual lab.
    #[arg(long, conflicts_with = "config", required_unless_present = "config")]
    pub scenario: Option<PathBuf>,
    /// rig.toml of a lab.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Which poses the bound is planned for.
#[derive(Debug, Args, Clone)]
pub struct TargetArgs {
    /// A box `x0,y0,z0,x1,y1,z1` (m): its grid points, each with the TX
    /// normal along x, y and z.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        conflicts_with = "trajectory"
    )]
    pub volume: Option<Vec<f64>>,
    /// Points per axis of the --volume grid.
    #[arg(long, default_value_t = 4)]
    pub grid: usize,
    /// A trajectory: a truth file (.json) or a capture with references (.jsonl).
    /// Default with --scenario: the scenario's trajectory.
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct PlanSensorsArgs {
    #[command(flatten)]
    pub lab: LabArgs,
    #[command(flatten)]
    pub target: TargetArgs,
    /// Sensors to place.
    #[arg(long)]
    pub count: usize,
    /// Folder for rig.toml, scenario.toml and the bound maps.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the rig.toml and scenario.toml of --out if they exist.
    #[arg(long)]
    pub force: bool,
    /// Surfaces a sensor may be mounted on: walls, ceiling, floor.
    #[arg(long, value_delimiter = ',', default_value = "walls,ceiling,floor")]
    pub surfaces: Vec<String>,
    /// Distance of a sensor from its surface (and from the others), m.
    #[arg(long, default_value_t = 0.3)]
    pub offset: f64,
    /// Spacing of the candidate grid on each surface, m.
    #[arg(long, default_value_t = 0.25)]
    pub spacing: f64,
    /// Least distance of a sensor from every target pose, m (default: the
    /// scenario's calibration.min_sensor_distance_m, else 1 m): a nearer
    /// sensor saturates.
    #[arg(long)]
    pub min_distance: Option<f64>,
}

#[derive(Debug, Args)]
pub struct PlanTxArgs {
    #[command(flatten)]
    pub lab: LabArgs,
    #[command(flatten)]
    pub target: TargetArgs,
    /// The RMS position bound to reach, cm.
    #[arg(long)]
    pub target_cm: f64,
}

#[derive(Debug, Args)]
pub struct PlanCalibrationArgs {
    #[command(flatten)]
    pub lab: LabArgs,
    /// Calibration poses to choose.
    #[arg(long)]
    pub points: usize,
    /// What the calibration is for: a trajectory (a truth file .json or a
    /// capture with references .jsonl) or a box `x0,y0,z0,x1,y1,z1` (m).
    /// Default with --scenario: the scenario's trajectory.
    #[arg(long = "for", allow_hyphen_values = true)]
    pub target: Option<String>,
    /// Points per axis of a box's grid.
    #[arg(long, default_value_t = 4)]
    pub grid: usize,
    /// Folder for the poses list and, from a scenario, the scenario.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the poses lists and scenario.toml of --out if they exist.
    #[arg(long)]
    pub force: bool,
    /// Candidate poses drawn in the room.
    #[arg(long, default_value_t = 400)]
    pub candidates: usize,
    /// Least distance of a pose from the room's walls, floor and ceiling, m
    /// (default: the scenario's calibration.margin_m, else 0.4 m).
    #[arg(long)]
    pub margin: Option<f64>,
    /// Least distance of a pose from every sensor, m (default: the
    /// scenario's calibration.min_sensor_distance_m, else 1 m).
    #[arg(long)]
    pub min_distance: Option<f64>,
    /// With --config: a calibration whose G the plan uses (else the nominal G).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Seed of the candidate poses.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Passes of the exchange at most.
    #[arg(long, default_value_t = 20)]
    pub passes: usize,
    /// Rounds of refinement: the exchange again over poses near the chosen
    /// ones (the pool is a coarse sample of a continuous choice).
    #[arg(long, default_value_t = 2)]
    pub refine: usize,
}

/// An argument combination that cannot work, refused before any file is read.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(String);

fn usage<T>(message: impl Into<String>) -> Result<T, UsageError> {
    Err(UsageError(message.into()))
}

impl TryFrom<Cli> for Request {
    type Error = UsageError;

    fn try_from(cli: Cli) -> Result<Self, UsageError> {
        Ok(match cli.command {
            Command::Simulate(a) => Request::Simulate(commands::SimulateRequest {
                scenario: a.scenario,
                out: a.out,
                seed: a.seed,
                noise_free: a.noise_free,
                force: a.force,
            }),
            Command::Calibrate(a) => Request::Calibrate(a.try_into()?),
            Command::Localize(a) => Request::Localize(a.try_into()?),
            Command::Evaluate(a) => Request::Evaluate(commands::EvaluateRequest {
                capture: a.capture,
                poses: a.poses,
                truth: a.truth,
                json: a.json,
            }),
            Command::Bound(a) => Request::Bound(commands::BoundRequest {
                config: a.config,
                capture: a.capture,
                truth: a.truth,
                calibration: a.calibration,
                json: a.json,
            }),
            Command::Demo(a) => Request::Demo(commands::DemoRequest {
                scenario: a.scenario,
                out: a.out,
                seed: a.seed,
                offline: a.offline,
                markdown: a.markdown,
            }),
            Command::Report(a) => Request::Report { dir: a.dir },
            Command::Plan(p) => Request::Plan(p.try_into()?),
            Command::Sim(SimCommand::Serve(a)) => {
                if !(a.speed.is_finite() && a.speed >= 0.0) {
                    return usage(format!(
                        "--speed {}: expected 0 (as fast as possible) or a positive time scale",
                        a.speed
                    ));
                }
                Request::Serve(serve::ServeRequest {
                    scenario: a.scenario,
                    out: a.out,
                    speed: a.speed,
                    seed: a.seed,
                    noise_free: a.noise_free,
                    stop_at_eof: a.stop_at_eof,
                })
            }
            Command::Sim(SimCommand::FaultsReport(a)) => {
                Request::FaultsReport(faults_report::FaultsReportRequest {
                    scenario: a.scenario,
                    out: a.out,
                    points: a.points,
                    seed: a.seed,
                    json: a.json,
                    harsh: a.harsh,
                })
            }
            Command::Devices(a) => Request::Devices(a.into()),
            Command::Configure(a) => Request::Configure(a.into()),
            Command::CaptureCalibration(a) => {
                Request::Capture(capture_request(a, CaptureKind::Calibration))
            }
            Command::CaptureTrajectory(a) => {
                Request::Capture(capture_request(a, CaptureKind::Trajectory))
            }
            Command::Track(a) => Request::Track(a.try_into()?),
        })
    }
}

impl From<LinkArgs> for lab::capture::LinkMode {
    fn from(a: LinkArgs) -> Self {
        match (a.record, a.replay) {
            (_, Some(dir)) => Self::Replay(dir),
            (Some(dir), None) => Self::Record(dir),
            (None, None) => Self::Serial,
        }
    }
}

impl From<DevicesArgs> for commands::DevicesRequest {
    fn from(a: DevicesArgs) -> Self {
        Self {
            config: a.config,
            link: a.link.into(),
        }
    }
}

fn capture_request(a: CaptureArgs, kind: CaptureKind) -> commands::CaptureCommandRequest {
    commands::CaptureCommandRequest {
        kind,
        config: a.config,
        out: a.out,
        points: a.points,
        resume: a.resume,
        no_tachymeter: a.no_tachymeter,
        calibration: a.calibration,
        link: a.link.into(),
    }
}

impl From<ModelArg> for commands::Model {
    fn from(m: ModelArg) -> Self {
        match m {
            ModelArg::Dipole => Self::Dipole,
            ModelArg::Room => Self::Room,
        }
    }
}

impl TryFrom<CalibrateArgs> for commands::CalibrateRequest {
    type Error = UsageError;

    fn try_from(a: CalibrateArgs) -> Result<Self, UsageError> {
        use commands::{Method, Model};
        let model = a.model.map(Model::from);
        let method = match a.method {
            _ if a.anchors && a.method != MethodArg::SelfCal => {
                return usage("--anchors applies to --method self only");
            }
            MethodArg::SelfCal if a.anchors && model == Some(Model::Room) => {
                return usage(
                    "--anchors applies to the point-dipole self-calibration only (--model dipole): the room-aware self-calibration uses no reference",
                );
            }
            MethodArg::Paper if model == Some(Model::Room) => {
                return usage(
                    "--model room applies to --method joint and self only (the paper's calibration fits the point dipole)",
                );
            }
            MethodArg::Paper => Method::Paper,
            MethodArg::Joint => Method::Joint { model },
            MethodArg::SelfCal => Method::SelfCal {
                anchors: a.anchors,
                model,
            },
        };
        Ok(Self {
            config: a.config,
            capture: a.capture,
            out: a.out,
            force: a.force,
            method,
        })
    }
}

impl TryFrom<LocalizeArgs> for commands::LocalizeRequest {
    type Error = UsageError;

    fn try_from(a: LocalizeArgs) -> Result<Self, UsageError> {
        let tracked = a.filter || a.smooth;
        if tracked && !(a.interval_s.is_finite() && a.interval_s > 0.0) {
            return usage(format!(
                "--interval-s {}: expected a positive time between points",
                a.interval_s
            ));
        }
        Ok(Self {
            config: a.config,
            capture: a.capture,
            calibration: a.calibration,
            start: match a.start {
                StartArg::Recursive => StartMode::Recursive,
                StartArg::Reference => StartMode::Reference,
            },
            model: a.model.map(Into::into),
            track: tracked.then_some(lab::track::Tracked {
                smooth: a.smooth,
                interval_s: a.interval_s,
            }),
            out: a.out,
            force: a.force,
        })
    }
}

impl TryFrom<TrackArgs> for track::TrackCommandRequest {
    type Error = UsageError;

    fn try_from(a: TrackArgs) -> Result<Self, UsageError> {
        if let Some(d) = a.duration_s.filter(|d| !(d.is_finite() && *d > 0.0)) {
            return usage(format!("--duration-s {d}: expected a positive duration"));
        }
        Ok(Self {
            config: a.config,
            calibration: a.calibration,
            out: a.out,
            force: a.force,
            igtl_port: a.igtl,
            capture: a.capture,
            epochs: a.epochs,
            duration_s: a.duration_s,
        })
    }
}

impl TryFrom<PlanCommand> for plan::PlanRequest {
    type Error = UsageError;

    fn try_from(c: PlanCommand) -> Result<Self, UsageError> {
        Ok(match c {
            PlanCommand::Sensors(a) => plan::PlanRequest::Sensors(plan::SensorsPlanRequest {
                lab: a.lab.into(),
                target: a.target.try_into()?,
                count: a.count,
                out: a.out,
                force: a.force,
                surfaces: surfaces(&a.surfaces)?,
                offset: a.offset,
                spacing: a.spacing,
                min_distance: a.min_distance,
            }),
            PlanCommand::Calibration(a) => {
                if a.points < 3 {
                    return usage(format!(
                        "--points {}: at least 3 calibration poses are needed",
                        a.points
                    ));
                }
                plan::PlanRequest::Calibration(plan::CalibrationPlanRequest {
                    lab: a.lab.into(),
                    target: calibration_targets(a.target.as_deref(), a.grid)?,
                    points: a.points,
                    out: a.out,
                    force: a.force,
                    candidates: a.candidates,
                    margin: a.margin,
                    min_distance: a.min_distance,
                    calibration: a.calibration,
                    seed: a.seed,
                    passes: a.passes,
                    refine: a.refine,
                })
            }
            PlanCommand::Tx(a) => {
                if !(a.target_cm.is_finite() && a.target_cm > 0.0) {
                    return usage(format!(
                        "--target-cm {}: expected a positive bound",
                        a.target_cm
                    ));
                }
                plan::PlanRequest::Tx(plan::TxPlanRequest {
                    lab: a.lab.into(),
                    target: a.target.try_into()?,
                    target_cm: a.target_cm,
                })
            }
        })
    }
}

impl From<LabArgs> for plan::LabSource {
    fn from(a: LabArgs) -> Self {
        // clap requires exactly one of the two.
        match (a.scenario, a.config) {
            (Some(s), _) => Self::Scenario(s),
            (None, Some(c)) => Self::Config(c),
            (None, None) => unreachable!("clap requires --scenario or --config"),
        }
    }
}

impl TryFrom<TargetArgs> for plan::Targets {
    type Error = UsageError;

    fn try_from(a: TargetArgs) -> Result<Self, UsageError> {
        match (a.volume, a.trajectory) {
            (Some(v), _) => volume(&v, a.grid),
            (None, Some(t)) => Ok(Self::Trajectory(t)),
            (None, None) => Ok(Self::ScenarioTrajectory),
        }
    }
}

/// A box `x0,y0,z0,x1,y1,z1` as the grid of targets it stands for.
fn volume(v: &[f64], grid: usize) -> Result<plan::Targets, UsageError> {
    if v.len() != 6 {
        return usage(format!(
            "--volume: expected six numbers x0,y0,z0,x1,y1,z1, got {}",
            v.len()
        ));
    }
    let lo = Vector3::new(v[0], v[1], v[2]);
    let hi = Vector3::new(v[3], v[4], v[5]);
    if (0..3).any(|i| lo[i] > hi[i]) {
        return usage(format!("--volume {v:?}: expected x0,y0,z0 ≤ x1,y1,z1"));
    }
    Ok(plan::Targets::Volume { lo, hi, grid })
}

/// `--for`: a file, or a box of six numbers.
fn calibration_targets(target: Option<&str>, grid: usize) -> Result<plan::Targets, UsageError> {
    let Some(f) = target else {
        return Ok(plan::Targets::ScenarioTrajectory);
    };
    let parts: Vec<&str> = f.split(',').collect();
    if parts.len() == 1 {
        return Ok(plan::Targets::Trajectory(PathBuf::from(f)));
    }
    match parts
        .iter()
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
    {
        Ok(v) => volume(&v, grid),
        Err(e) => usage(format!(
            "--for {f:?}: expected a file or six numbers x0,y0,z0,x1,y1,z1: {e}"
        )),
    }
}

fn surfaces(names: &[String]) -> Result<Vec<localize::design::Surface>, UsageError> {
    use localize::design::Surface;
    let mut out = Vec::new();
    for n in names {
        match n.trim() {
            "walls" => out.extend(Surface::WALLS),
            "ceiling" => out.push(Surface::Ceiling),
            "floor" => out.push(Surface::Floor),
            other => {
                return usage(format!(
                    "--surfaces: unknown surface {other:?}; expected walls, ceiling, floor"
                ));
            }
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

#[cfg(test)]
pub(crate) mod tests;
