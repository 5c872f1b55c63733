//! The report's rows and its Markdown table: what the lab injected, what
//! the rig recovered and the link it saw, how each capture ended.

use super::cases::CaptureTweak;
use super::comparison::Comparison;
use drivers::sensornet::NodeLinkStats;
use fixtures::serve::ServeStats;
use lab::capture::CaptureSummary;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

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
    pub(super) fn add(&mut self, s: &ServeStats) {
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
    pub(super) fn add(&mut self, s: &CaptureSummary) {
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
    pub(super) fn add(&mut self, s: &CaptureSummary) {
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
