//! `rig sim faults-report`: every fault of docs/reliability.md alone, at a modest rate,
//! and all at once, each injected by the virtual lab on pseudo-terminals
//! (`fixtures::serve`) while the rig's own capture path
//! ([`lab::capture::commands::run_capture`]: the drivers, the port
//! workers, the recovery and the capture writer of `rig capture-*`) takes a
//! calibration capture; each capture compared with a fault-free capture of
//! the same seed.
//!
//! The comparison is exact: the lab draws every value from per-point,
//! per-sensor random streams, so a value the rig accepted under a fault
//! that differs from the fault-free capture's is a value that was never
//! measured. A point is lost when the nodes were triggered for it (the
//! lab's truth file records every such point) and the final capture lacks
//! it.
//!
//! Where the rig answers a fault by stopping (a node silent at a point
//! longer than its retries allow, a port gone beyond the grace time), the
//! fault is cleared, as the operator would (a node's battery replaced, the
//! adapter plugged in again): the lab is served again with that fault
//! removed and the same seed, and the capture is continued with `--resume`.
//! The row then says that it stopped, with the error, and whether the
//! resumed capture holds the same points as the fault-free one.
//!
//! The rig's recovery counters are each run's [`CaptureSummary`], which a
//! run that stopped hands to its progress sink ([`Progress::ended`]) before
//! returning its error; a stopped-and-resumed row sums both runs, as it
//! sums the lab's counters of what it injected.
//!
//! It lives in the rig, not in the test suite, because it is a command an
//! operator runs (`rig sim faults-report`) before trusting a rig.toml; the
//! suite runs a reduced one. Its parts: `cases` (what is injected),
//! `comparison` (value by value against the fault-free capture), `table`
//! (the rows and the Markdown table); this module runs them.

mod cases;
mod comparison;
mod table;

pub use cases::{CaptureTweak, Case, cases, harsh_cases};
pub use comparison::{Comparison, compare, differences, not_whole};
pub use table::{Ending, Injected, LinkQuality, Recoveries, Report, Row};

use fixtures::faults::Faults;
use fixtures::scenario::{Scenario, ScenarioError};
use fixtures::serve::{ServeError, ServeOptions, ServeStats, VirtualLabServer};
use lab::capture::commands::run_capture;
use lab::capture::progress::{CaptureEvent, Progress};
use lab::capture::{CaptureError, CaptureRequest, CaptureSummary, LinkMode};
use localize::capture::{Capture, CaptureKind};
use localize::truth::{Truth, TruthError};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The fewest points a report can place its faults in (a fault at the
/// first point would leave nothing before it to check).
pub const MIN_POINTS: u32 = 4;

/// Why a faults report could not be made (a fault the rig did not survive
/// is a row of the report, not one of these), or why it failed.
#[derive(Debug, thiserror::Error)]
pub enum FaultsReportError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(
        "--points must be at least {MIN_POINTS} (the faults are placed between the points), found {0}"
    )]
    Points(u32),
    #[error("{case}: the virtual lab")]
    Serve { case: String, source: ServeError },
    #[error("{case}")]
    Capture {
        case: String,
        source: Box<CaptureError>,
    },
    #[error("{case}")]
    Read {
        case: String,
        source: localize::capture::CaptureError,
    },
    #[error("{case}")]
    Truth { case: String, source: TruthError },
    #[error("{}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write the report as JSON")]
    Json(#[from] serde_json::Error),
    #[error(
        "{0} of the rows broke a guarantee of docs/reliability.md (a point lost, a wrong value accepted, \
         a point not whole or the capture not complete); see the table"
    )]
    Failed(usize),
}

/// A progress sink that keeps only the counters a capture ends with.
#[derive(Debug, Default)]
struct Counters(Option<CaptureSummary>);

impl Progress for Counters {
    fn start(&mut self, _: &str, _: u32, _: u32) {}
    fn point(&mut self, _: u32) {}
    fn event(&mut self, _: &CaptureEvent) {}
    fn finish(&mut self) {}
    fn ended(&mut self, summary: &CaptureSummary) {
        self.0 = Some(summary.clone());
    }
}

/// What one run through a lab gave.
struct Run {
    result: Result<CaptureSummary, CaptureError>,
    /// The counters it ended with, stopped or not.
    summary: Option<CaptureSummary>,
    wall_s: f64,
    stats: ServeStats,
    /// The points the lab's nodes were triggered for.
    triggered: BTreeSet<u32>,
}

/// Serves `scenario` with `faults` in `dir` at full speed, runs the
/// capture of `req` through it with rig.toml as `rig sim serve` writes it
/// (changed by `tweak`), and stops the lab.
fn run_once(
    case: &str,
    scenario: &Scenario,
    seed: u64,
    faults: &Faults,
    tweak: CaptureTweak,
    dir: &Path,
    req: &CaptureRequest,
) -> Result<Run, FaultsReportError> {
    let serve_err = |source| FaultsReportError::Serve {
        case: case.to_owned(),
        source,
    };
    let mut options = ServeOptions::new(seed);
    options.speed = 0.0;
    options.faults = faults.clone();
    let server = VirtualLabServer::start(scenario, dir, options).map_err(serve_err)?;
    let mut config = crate::serve::rig_config(scenario, server.ports());
    tweak.apply(&mut config);
    let started = Instant::now();
    let mut counters = Counters::default();
    let result = run_capture(&config, &LinkMode::Serial, req, &mut counters);
    let wall_s = started.elapsed().as_secs_f64();
    let truth_path = server.truth_paths()[0].to_owned();
    let stats = server.stop().map_err(serve_err)?;
    let truth = Truth::read(&truth_path).map_err(|source| FaultsReportError::Truth {
        case: case.to_owned(),
        source,
    })?;
    Ok(Run {
        result,
        summary: counters.0,
        wall_s,
        stats,
        triggered: truth.points.iter().map(|p| p.k).collect(),
    })
}

fn request(out: PathBuf, points: u32, resume: bool) -> CaptureRequest {
    CaptureRequest {
        kind: CaptureKind::Calibration,
        out,
        points: Some(points),
        resume,
        calibration: None,
    }
}

fn read_capture(case: &str, path: &Path) -> Result<Capture, FaultsReportError> {
    Capture::read(path)
        .map(|(c, _warnings)| c)
        .map_err(|source| FaultsReportError::Read {
            case: case.to_owned(),
            source,
        })
}

/// A folder of the report's own, emptied of a previous report's capture
/// (a capture never overwrites one).
fn case_dir(out: &Path, slug: &str) -> Result<PathBuf, FaultsReportError> {
    let dir = out.join(slug);
    std::fs::create_dir_all(&dir).map_err(|source| FaultsReportError::Io {
        path: dir.clone(),
        source,
    })?;
    let capture = dir.join("calibration.jsonl");
    if capture.exists() {
        std::fs::remove_file(&capture).map_err(|source| FaultsReportError::Io {
            path: capture.clone(),
            source,
        })?;
    }
    Ok(dir)
}

/// Runs the report: a fault-free capture, then every case of [`cases`],
/// with rig.toml as `rig sim serve` writes it changed by `tweak` (every
/// run, the fault-free one included) and by the case's own. `on_row` sees
/// each row as it is done (progress for a person waiting).
pub fn run(
    scenario: &Scenario,
    seed: u64,
    points: u32,
    out: &Path,
    tweak: CaptureTweak,
    on_row: impl FnMut(&Row),
) -> Result<Report, FaultsReportError> {
    let cases = cases(scenario, points);
    run_cases(scenario, seed, points, out, tweak, cases, on_row)
}

/// [`run`] with the cases given.
pub fn run_cases(
    scenario: &Scenario,
    seed: u64,
    points: u32,
    out: &Path,
    tweak: CaptureTweak,
    cases: Vec<Case>,
    mut on_row: impl FnMut(&Row),
) -> Result<Report, FaultsReportError> {
    if points < MIN_POINTS {
        return Err(FaultsReportError::Points(points));
    }
    let started = Instant::now();
    let dir = case_dir(out, "fault-free")?;
    let path = dir.join("calibration.jsonl");
    let base = run_once(
        "fault-free",
        scenario,
        seed,
        &Faults::none(),
        tweak,
        &dir.join("lab"),
        &request(path.clone(), points, false),
    )?;
    let mut baseline_recoveries = Recoveries::default();
    baseline_recoveries.add(&base.result.map_err(|e| FaultsReportError::Capture {
        case: "fault-free".into(),
        source: Box::new(e),
    })?);
    let baseline = read_capture("fault-free", &path)?;
    let baseline_s = base.wall_s;
    // Which sensors a whole point holds: the scenario's, as rig.toml names them.
    let config = crate::sim::host_config(&scenario.host_view());
    let mut rows = Vec::new();
    for (i, case) in cases.into_iter().enumerate() {
        let slug = format!("{:02}-{}", i + 1, case.fault.replace(' ', "-"));
        let dir = case_dir(out, &slug)?;
        let path = dir.join("calibration.jsonl");
        let first = run_once(
            &slug,
            scenario,
            seed,
            &case.faults,
            tweak.and(case.tweak),
            &dir.join("lab"),
            &request(path.clone(), points, false),
        )?;
        let mut injected = Injected::default();
        injected.add(&first.stats);
        let mut recoveries = Recoveries::default();
        let mut link = LinkQuality::default();
        if let Some(s) = &first.summary {
            link.add(s);
        }
        let mut triggered = first.triggered.clone();
        let mut wall_s = first.wall_s;
        let ending = match first.result {
            Ok(s) => {
                recoveries.add(&s);
                Ending::Complete
            }
            Err(e) => {
                let error = vocab::error_chain(&e);
                if let Some(s) = &first.summary {
                    recoveries.add(s);
                }
                let again = run_once(
                    &slug,
                    scenario,
                    seed,
                    &case.cleared,
                    tweak.and(case.tweak),
                    &dir.join("lab-after"),
                    &request(path.clone(), points, true),
                )?;
                injected.add(&again.stats);
                if let Some(s) = &again.summary {
                    link.add(s);
                }
                triggered.extend(&again.triggered);
                wall_s += again.wall_s;
                match again.result {
                    Ok(s) => {
                        recoveries.add(&s);
                        Ending::Resumed {
                            error,
                            resumed_from: s.resumed_from,
                            resume_error: None,
                        }
                    }
                    Err(e2) => {
                        if let Some(s) = &again.summary {
                            recoveries.add(s);
                        }
                        Ending::Resumed {
                            error,
                            resumed_from: 0,
                            resume_error: Some(vocab::error_chain(&e2)),
                        }
                    }
                }
            }
        };
        let capture = if path.exists() {
            read_capture(&slug, &path)?
        } else {
            Capture {
                header: baseline.header.clone(),
                records: Vec::new(),
            }
        };
        let comparison = compare(&baseline, &capture, &config);
        let have: BTreeSet<u32> = capture.records.iter().map(|r| r.k).collect();
        let lost = triggered
            .iter()
            .filter(|k| **k < points && !have.contains(k))
            .count() as u32;
        let row = Row {
            fault: case.fault,
            setting: case.setting,
            tweak: tweak.and(case.tweak),
            asked: points,
            captured: comparison.captured,
            lost,
            comparison,
            injected,
            recoveries,
            link,
            wall_s,
            time_lost_s: wall_s - baseline_s,
            ending,
        };
        on_row(&row);
        rows.push(row);
    }
    Ok(Report {
        scenario: scenario.name().to_owned(),
        seed,
        points,
        baseline_s,
        baseline_recoveries,
        rows,
        total_s: started.elapsed().as_secs_f64(),
    })
}

/// `rig sim faults-report`: runs the report, prints the table (or JSON)
/// and fails if any row broke a guarantee.
/// `rig sim faults-report`.
#[derive(Debug)]
pub struct FaultsReportRequest {
    /// `None`: the office shipped with the rig.
    pub scenario: Option<PathBuf>,
    /// Folder for each case's lab and capture.
    pub out: PathBuf,
    pub points: u32,
    pub seed: Option<u64>,
    pub json: bool,
    /// Also the harsher rows.
    pub harsh: bool,
}

pub fn command(a: &FaultsReportRequest) -> Result<(), FaultsReportError> {
    let scenario = match &a.scenario {
        Some(p) => Scenario::load(p)?,
        None => Scenario::office()?,
    };
    let seed = a.seed.unwrap_or(scenario.seed());
    let mut all = cases(&scenario, a.points);
    if a.harsh {
        all.extend(harsh_cases(&scenario, a.points));
    }
    let report = run_cases(
        &scenario,
        seed,
        a.points,
        &a.out,
        CaptureTweak::default(),
        all,
        |r| {
            eprintln!(
                "{} ({}): {} of {} points, {:.1} s",
                r.fault, r.setting, r.captured, r.asked, r.wall_s
            );
        },
    )?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.table());
    }
    match report.failures() {
        0 => Ok(()),
        n => Err(FaultsReportError::Failed(n)),
    }
}
