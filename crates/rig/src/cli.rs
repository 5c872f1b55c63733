//! The command line of `rig`: one subcommand per step of the lab's work.

use clap::{Args, Parser, Subcommand, ValueEnum};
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
    Plan(crate::plan::PlanCommand),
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

impl DemoArgs {
    /// The command line that prints this demo's Markdown, as it names itself.
    pub fn markdown_command(&self) -> String {
        let scenario = self
            .scenario
            .as_ref()
            .map(|p| format!(" --scenario {}", p.display()));
        let seed = self.seed.map(|s| format!(" --seed {s}"));
        let offline = if self.offline { " --offline" } else { "" };
        let [scenario, seed] = [scenario, seed].map(Option::unwrap_or_default);
        format!("rig demo --markdown{offline}{scenario}{seed}")
    }
}
