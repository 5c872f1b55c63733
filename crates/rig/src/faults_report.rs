//! `rig sim faults-report`: every fault of docs/reliability.md alone, at a modest rate,
//! and all at once, each injected by the virtual lab on pseudo-terminals
//! (`fixtures::serve`) while the rig's own capture path
//! ([`crate::capture::commands::run_capture`]: the drivers, the port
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

use crate::capture::commands::run_capture;
use crate::capture::progress::{CaptureEvent, Progress};
use crate::capture::{CaptureError, CaptureRequest, CaptureSummary, LinkMode};
use crate::cli::FaultsReportArgs;
use crate::config::RigConfig;
use drivers::sensornet::NodeLinkStats;
use fixtures::faults::{Device, Faults, PlanFilter, PortDrop, RebootNode, SilentNode, TxFault};
use fixtures::scenario::{Scenario, ScenarioError};
use fixtures::serve::{ServeError, ServeOptions, ServeStats, VirtualLabServer};
use localize::capture::{Capture, CaptureKind};
use localize::truth::{Truth, TruthError};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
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
    #[error("{case}: the virtual lab: {source}")]
    Serve { case: String, source: ServeError },
    #[error("{case}: {source}")]
    Capture {
        case: String,
        source: Box<CaptureError>,
    },
    #[error("{case}: {source}")]
    Read {
        case: String,
        source: localize::capture::CaptureError,
    },
    #[error("{case}: {source}")]
    Truth { case: String, source: TruthError },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write the report as JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error(
        "{0} of the rows broke a guarantee of docs/reliability.md (a point lost, a wrong value accepted, \
         a point not whole or the capture not complete); see the table"
    )]
    Failed(usize),
}

/// rig.toml settings a case changes from what `rig sim serve` writes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct CaptureTweak {
    /// `[capture] port_grace_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub port_grace_s: Option<f64>,
    /// `[capture] reply_timeout_ms` (a shorter one makes a lossy radio
    /// cheaper in wall time: the reduced report of the test suite).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reply_timeout_ms: Option<u64>,
    /// `[capture] radio_budget_ms` (with a shorter reply timeout, a silent
    /// node is given up on sooner).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radio_budget_ms: Option<u64>,
}

impl CaptureTweak {
    fn apply(&self, config: &mut RigConfig) {
        let c = config.capture.get_or_insert_with(Default::default);
        if let Some(g) = self.port_grace_s {
            c.port_grace_s = g;
        }
        if let Some(t) = self.reply_timeout_ms {
            c.reply_timeout_ms = t;
        }
        if let Some(b) = self.radio_budget_ms {
            c.radio_budget_ms = b;
        }
    }

    /// `self` with what `over` sets.
    fn and(self, over: CaptureTweak) -> CaptureTweak {
        CaptureTweak {
            port_grace_s: over.port_grace_s.or(self.port_grace_s),
            reply_timeout_ms: over.reply_timeout_ms.or(self.reply_timeout_ms),
            radio_budget_ms: over.radio_budget_ms.or(self.radio_budget_ms),
        }
    }
}

/// One row to run: a fault (or all), how it is set, the rig.toml change.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    pub fault: String,
    pub setting: String,
    pub faults: Faults,
    pub tweak: CaptureTweak,
    /// The faults of the lab `--resume` runs against if the capture stops:
    /// these faults without the one the rig cannot recover from.
    pub cleared: Faults,
}

/// A point of `n` at `fraction` of the way, never the first or past the
/// last (so there are points before it to check and it is captured).
fn at(n: u32, fraction: f64) -> u32 {
    ((f64::from(n) * fraction) as u32).clamp(1, n - 1)
}

/// The cases of the report for `n` points of `scenario`: each fault of
/// docs/reliability.md alone at a modest rate, a port drop of each device within the
/// grace time and one beyond it, a silent node, and all at once.
pub fn cases(scenario: &Scenario, n: u32) -> Vec<Case> {
    let addresses: Vec<u8> = scenario.sensors.iter().map(|s| s.address.0).collect();
    let pick = |i: usize| addresses.get(i.min(addresses.len().saturating_sub(1)));
    let (Some(&reboot_address), Some(&silent_address)) =
        (pick(addresses.len() / 2), pick(addresses.len()))
    else {
        return Vec::new();
    };
    let mid = at(n, 0.4);
    let alone = |fault: &str, setting: String, faults: Faults| Case {
        fault: fault.into(),
        setting,
        cleared: faults.clone(),
        faults,
        tweak: CaptureTweak::default(),
    };
    let mut out = vec![
        alone(
            "frame_loss",
            "0.05 per frame and receiver".into(),
            Faults {
                frame_loss: 0.05,
                ..Faults::none()
            },
        ),
        alone(
            "byte_corruption",
            "0.005 per byte".into(),
            Faults {
                byte_corruption: 0.005,
                ..Faults::none()
            },
        ),
        alone(
            "duplicate_replies",
            "0.1 per reply".into(),
            Faults {
                duplicate_replies: 0.1,
                ..Faults::none()
            },
        ),
        alone(
            "reply_delay_ms",
            "20 ms every node reply".into(),
            Faults {
                reply_delay_ms: 20,
                ..Faults::none()
            },
        ),
        alone(
            "reboot_node",
            format!("node {reboot_address} at k={mid}"),
            Faults {
                reboot_node: Some(RebootNode {
                    address: reboot_address,
                    at_point: mid,
                    plan: PlanFilter::Any,
                }),
                ..Faults::none()
            },
        ),
        alone(
            "no_target",
            "0.1 per fine-adjust".into(),
            Faults {
                no_target: 0.1,
                ..Faults::none()
            },
        ),
        alone(
            "tx_fault",
            format!("over-current at k={mid}"),
            Faults {
                tx_fault: Some(TxFault {
                    at_point: mid,
                    plan: PlanFilter::Any,
                }),
                ..Faults::none()
            },
        ),
    ];
    for device in Device::ALL {
        out.push(alone(
            "port_drop",
            format!("{device} gone 1 s at k={mid} (grace 10 s)"),
            Faults {
                port_drop: Some(PortDrop {
                    device,
                    at_point: mid,
                    seconds: 1.0,
                    plan: PlanFilter::Any,
                }),
                ..Faults::none()
            },
        ));
    }
    out.push(Case {
        fault: "port_drop".into(),
        setting: format!("tx gone 3 s at k={mid}, port_grace_s = 1"),
        faults: Faults {
            port_drop: Some(PortDrop {
                device: Device::Tx,
                at_point: mid,
                seconds: 3.0,
                plan: PlanFilter::Any,
            }),
            ..Faults::none()
        },
        tweak: CaptureTweak {
            port_grace_s: Some(1.0),
            ..CaptureTweak::default()
        },
        cleared: Faults::none(),
    });
    out.push(Case {
        fault: "silent_node".into(),
        setting: format!("node {silent_address} silent at k={mid}..{}", mid + 1),
        faults: Faults {
            silent_node: Some(SilentNode {
                address: silent_address,
                from_point: mid,
                points: 2,
                plan: PlanFilter::Any,
            }),
            ..Faults::none()
        },
        tweak: CaptureTweak::default(),
        cleared: Faults::none(),
    });
    let (reboot_at, tx_at, drop_at, silent_at) = (at(n, 0.2), at(n, 0.4), at(n, 0.6), at(n, 0.8));
    let all = Faults {
        frame_loss: 0.05,
        byte_corruption: 0.005,
        duplicate_replies: 0.05,
        reply_delay_ms: 5,
        no_target: 0.05,
        reboot_node: Some(RebootNode {
            address: reboot_address,
            at_point: reboot_at,
            plan: PlanFilter::Any,
        }),
        tx_fault: Some(TxFault {
            at_point: tx_at,
            plan: PlanFilter::Any,
        }),
        port_drop: Some(PortDrop {
            device: Device::Tachymeter,
            at_point: drop_at,
            seconds: 1.0,
            plan: PlanFilter::Any,
        }),
        silent_node: Some(SilentNode {
            address: silent_address,
            from_point: silent_at,
            points: 1,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    out.push(Case {
        fault: "all at once".into(),
        setting: format!(
            "loss 0.05, corruption 0.005, duplicates 0.05, delay 5 ms, no_target 0.05, \
             reboot k={reboot_at}, tx_fault k={tx_at}, tachymeter gone 1 s k={drop_at}, \
             node {silent_address} silent k={silent_at}"
        ),
        cleared: Faults {
            silent_node: None,
            ..all.clone()
        },
        faults: all,
        tweak: CaptureTweak::default(),
    });
    out
}

/// How a capture compares with the fault-free one.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Comparison {
    /// Distinct points in the capture.
    pub captured: u32,
    /// Records of a point already in the file.
    pub duplicates: u32,
    /// Records without every configured sensor, without a reference, or
    /// marked with missing sensors.
    pub not_whole: u32,
    /// Sensor readings and references that differ from the fault-free
    /// capture's of the same point (or have no counterpart there).
    pub wrong_values: u32,
    /// Where they differ: `k=3 sensor 5`, `k=4 reference`.
    pub differences: Vec<String>,
}

/// The values of `got` that differ from the fault-free `baseline`'s of the
/// same point, or have no counterpart there: `k=3 sensor 5`,
/// `k=4 reference`. Empty when every value was measured.
pub fn differences(baseline: &Capture, got: &Capture) -> Vec<String> {
    let mut out = Vec::new();
    for r in &got.records {
        let base = baseline.records.iter().find(|b| b.k == r.k);
        for s in &r.sensors {
            if base.and_then(|b| b.reading(s.address)) != Some(s) {
                out.push(format!("k={} sensor {}", r.k, s.address.0));
            }
        }
        if r.reference.is_some() && base.map(|b| &b.reference) != Some(&r.reference) {
            out.push(format!("k={} reference", r.k));
        }
    }
    out
}

/// The points of `got` that are not whole: without every sensor of
/// `config` (or with one it lacks), without a reference, or marked with
/// missing sensors.
pub fn not_whole(got: &Capture, config: &RigConfig) -> Vec<u32> {
    let mut want: Vec<u8> = config.sensors.iter().map(|s| s.address).collect();
    want.sort_unstable();
    got.records
        .iter()
        .filter(|r| {
            let mut have: Vec<u8> = r.sensors.iter().map(|s| s.address.0).collect();
            have.sort_unstable();
            have != want || r.reference.is_none() || r.extra.contains_key("missing")
        })
        .map(|r| r.k)
        .collect()
}

/// Compares `got` with the fault-free `baseline` value by value; `config`
/// says which sensors a whole point holds.
pub fn compare(baseline: &Capture, got: &Capture, config: &RigConfig) -> Comparison {
    let mut seen = BTreeSet::new();
    let duplicates = got.records.iter().filter(|r| !seen.insert(r.k)).count();
    let differences = differences(baseline, got);
    Comparison {
        captured: seen.len() as u32,
        duplicates: duplicates as u32,
        not_whole: not_whole(got, config).len() as u32,
        wrong_values: differences.len() as u32,
        differences,
    }
}

/// What the lab injected, summed over the runs of a row.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Injected {
    pub frames_lost: u64,
    pub frames_corrupted: u64,
    pub duplicate_replies: u64,
    pub delayed_replies: u64,
    pub silent_ignored: u64,
    pub reboots: u64,
    pub no_targets: u64,
    pub tx_faults: u64,
    pub port_drops: u64,
}

impl Injected {
    fn add(&mut self, s: &ServeStats) {
        self.frames_lost += s.frames_lost;
        self.frames_corrupted += s.frames_corrupted;
        self.duplicate_replies += s.duplicate_replies;
        self.delayed_replies += s.delayed_replies;
        self.silent_ignored += s.silent_ignored;
        self.reboots += s.reboots;
        self.no_targets += s.no_targets;
        self.tx_faults += s.tx_faults;
        self.port_drops += s.port_drops;
    }

    fn describe(&self) -> String {
        list(&[
            (self.frames_lost, "frames lost"),
            (self.frames_corrupted, "frames corrupted"),
            (self.duplicate_replies, "duplicates"),
            (self.delayed_replies, "replies delayed"),
            (self.silent_ignored, "frames ignored by the silent node"),
            (self.reboots, "reboot"),
            (self.no_targets, "prisms not found"),
            (self.tx_faults, "over-current"),
            (self.port_drops, "port drop"),
        ])
    }
}

/// The rig's recoveries, summed over the runs of a row that completed.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Recoveries {
    pub radio_retries: u64,
    pub retriggers: u64,
    pub settings_reapplied: u64,
    pub prism_searches: u64,
    pub prisms_aimed_from_two: u64,
    pub prism_rounds: u64,
    pub tx_restarts: u64,
    pub port_reopens: u64,
}

impl Recoveries {
    fn add(&mut self, s: &CaptureSummary) {
        self.radio_retries += s.radio_retries;
        self.retriggers += u64::from(s.retriggers);
        self.settings_reapplied += u64::from(s.node_reboots);
        self.prism_searches += u64::from(s.prism_searches);
        self.prisms_aimed_from_two += u64::from(s.prisms_aimed_from_two);
        self.prism_rounds += u64::from(s.prism_rounds);
        self.tx_restarts += u64::from(s.tx_recoveries);
        self.port_reopens += u64::from(s.port_reopens);
    }

    fn describe(&self) -> String {
        list(&[
            (self.radio_retries, "radio retries"),
            (self.retriggers, "re-triggers"),
            (self.settings_reapplied, "settings re-applied"),
            (self.prism_searches, "prism searches"),
            (self.prisms_aimed_from_two, "third prisms aimed from two"),
            (self.prism_rounds, "prisms measured again"),
            (self.tx_restarts, "TX restarts"),
            (self.port_reopens, "port reopens"),
        ])
    }
}

fn list(items: &[(u64, &str)]) -> String {
    let parts: Vec<String> = items
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, what)| format!("{n} {what}"))
        .collect();
    if parts.is_empty() {
        "none".into()
    } else {
        parts.join(", ")
    }
}

/// The link quality the rig saw over a row's runs, per node address.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct LinkQuality {
    pub nodes: BTreeMap<u8, NodeLinkStats>,
}

impl LinkQuality {
    fn add(&mut self, s: &CaptureSummary) {
        for (a, n) in &s.link {
            self.nodes.entry(*a).or_default().add(n);
        }
    }

    /// Every node summed.
    pub fn total(&self) -> NodeLinkStats {
        let mut t = NodeLinkStats::default();
        for n in self.nodes.values() {
            t.add(n);
        }
        t
    }

    /// The node with the lowest fraction of frames answered.
    pub fn worst(&self) -> Option<(u8, NodeLinkStats)> {
        self.nodes
            .iter()
            .min_by(|a, b| a.1.success_rate().total_cmp(&b.1.success_rate()))
            .map(|(a, n)| (*a, *n))
    }

    fn describe(&self) -> String {
        let t = self.total();
        let worst = self.worst().map_or_else(String::new, |(a, n)| {
            format!(" (node {a}: {:.0} %)", 100.0 * n.success_rate())
        });
        format!(
            "{} frames, {} retries, {} lost, {:.0} % answered{worst}",
            t.frames_sent,
            t.retries,
            t.lost,
            100.0 * t.success_rate()
        )
    }
}

/// How a row's capture ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "ended", rename_all = "snake_case")]
pub enum Ending {
    /// It ran to its last point.
    Complete,
    /// It stopped with `error`; `--resume` against the lab with the fault
    /// cleared continued it from `resumed_from` points.
    Resumed {
        error: String,
        resumed_from: u32,
        /// The resumed run's own error, if it did not complete either.
        resume_error: Option<String>,
    },
}

/// One row of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub fault: String,
    pub setting: String,
    pub tweak: CaptureTweak,
    pub asked: u32,
    /// Points in the final capture that hold exactly its fault-free values.
    pub captured: u32,
    /// Points the nodes were triggered for that the final capture lacks.
    pub lost: u32,
    pub comparison: Comparison,
    pub injected: Injected,
    pub recoveries: Recoveries,
    /// The radio link the rig saw (every run of the row, stopped or not).
    pub link: LinkQuality,
    /// Wall time of the capture runs (lab start and restart excluded).
    pub wall_s: f64,
    /// `wall_s` less the fault-free capture's.
    pub time_lost_s: f64,
    pub ending: Ending,
}

impl Row {
    /// The guarantees of docs/reliability.md hold for this row: nothing lost, no
    /// wrong value, every point whole and once, the capture complete.
    pub fn holds(&self) -> bool {
        let c = &self.comparison;
        let complete = match &self.ending {
            Ending::Complete => true,
            Ending::Resumed { resume_error, .. } => resume_error.is_none(),
        };
        complete
            && self.lost == 0
            && c.wrong_values == 0
            && c.duplicates == 0
            && c.not_whole == 0
            && c.captured == self.asked
    }
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub scenario: String,
    pub seed: u64,
    pub points: u32,
    /// Wall time of the fault-free capture.
    pub baseline_s: f64,
    /// What the rig did in the fault-free capture too (the prisms'
    /// search is part of aiming, faults or not).
    pub baseline_recoveries: Recoveries,
    pub rows: Vec<Row>,
    /// Wall time of the whole report.
    pub total_s: f64,
}

impl Report {
    /// The rows that broke a guarantee.
    pub fn failures(&self) -> usize {
        self.rows.iter().filter(|r| !r.holds()).count()
    }

    /// A Markdown table (docs/reliability.md holds one), with the errors
    /// of the captures that stopped as notes below it.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Faults report: scenario {}, seed {}, {} calibration points per capture, \
             through the virtual lab on pseudo-terminals at full speed; the fault-free capture took {:.2} s \
             (its recoveries: {}).",
            self.scenario,
            self.seed,
            self.points,
            self.baseline_s,
            self.baseline_recoveries.describe()
        );
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "| fault | setting | asked | captured | lost | wrong values | injected (lab) | recoveries (rig) | radio link (rig) | time lost | ended |"
        );
        let _ = writeln!(s, "|---|---|---:|---:|---:|---:|---|---|---|---:|---|");
        let mut notes = Vec::new();
        for r in &self.rows {
            let ended = match &r.ending {
                Ending::Complete => "complete".to_owned(),
                Ending::Resumed {
                    error,
                    resumed_from,
                    resume_error,
                } => {
                    notes.push(format!("{}: {error}", r.fault));
                    let n = notes.len();
                    match resume_error {
                        None => format!(
                            "stopped [{n}]; after the fault cleared, `--resume` at k={resumed_from}: complete"
                        ),
                        Some(e) => {
                            notes.push(format!("{} (resumed): {e}", r.fault));
                            format!("stopped [{n}]; `--resume` stopped too [{}]", notes.len())
                        }
                    }
                }
            };
            let flag = if r.holds() { "" } else { " **FAILED**" };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {:+.2} s | {ended}{flag} |",
                r.fault,
                r.setting,
                r.asked,
                r.captured,
                r.lost,
                r.comparison.wrong_values,
                r.injected.describe(),
                r.recoveries.describe(),
                r.link.describe(),
                r.time_lost_s,
            );
        }
        if !notes.is_empty() {
            let _ = writeln!(s);
            for (i, n) in notes.iter().enumerate() {
                let _ = writeln!(s, "[{}] {n}", i + 1);
            }
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "{} rows, {} broke a guarantee; the report took {:.1} s.",
            self.rows.len(),
            self.failures(),
            self.total_s
        );
        s
    }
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
    let config = RigConfig::from_host_view(&scenario.host_view());
    let mut rows = Vec::new();
    for (i, case) in cases(scenario, points).into_iter().enumerate() {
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
                let error = e.to_string();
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
                            resume_error: Some(e2.to_string()),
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
pub fn command(a: &FaultsReportArgs) -> Result<(), FaultsReportError> {
    let scenario = match &a.scenario {
        Some(p) => Scenario::load(p)?,
        None => Scenario::office()?,
    };
    let seed = a.seed.unwrap_or(scenario.seed());
    let report = run(
        &scenario,
        seed,
        a.points,
        &a.out,
        CaptureTweak::default(),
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
