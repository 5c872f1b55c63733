//! What the operator sees while a capture runs: a progress bar with rate
//! and ETA on a terminal, plain lines otherwise (logs, CI). Notes about
//! recoveries go through the bar so the two do not garble each other.

use super::nodes::NodeEvent;
use indicatif::{ProgressBar, ProgressStyle};
use localize::capture::CaptureKind;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// What happened during a capture that the operator should know: typed, so
/// that the counters and the tests need not read it back from text.
#[derive(Debug, Clone, PartialEq)]
pub enum CaptureEvent {
    /// A recovery of the sensor network during point `k`.
    Node { k: u32, event: NodeEvent },
    /// The TX had tripped (over-current, or its output was found off) and
    /// was switched on again.
    TxSwitchedOn {
        k: u32,
        device: String,
        over_current: bool,
    },
    /// An over-current during the acquisition: every node samples the
    /// point again.
    TxTrippedDuringAcquisition { k: u32 },
    /// A point written without some sensors (rig.toml allows it).
    MarkedMissing { k: u32, addresses: Vec<u8> },
    /// A node left out at set-up (rig.toml allows missing sensors).
    NodeLeftOut { reason: String },
    /// The capture resumed ends in a torn line, which is cut off.
    TornTail { path: PathBuf },
    /// The TX could not be switched off at the end (no data is lost).
    TxNotSwitchedOff { reason: String },
    /// The prisms of point `k` could not all be measured; the whole
    /// measurement is taken again.
    PrismsMeasuredAgain { k: u32, reason: String },
    /// No positioner: the operator moves the TX and presses Enter.
    MoveTx { kind: CaptureKind, k: u32 },
    /// A device's port vanished and was opened again after `after_s`.
    PortReopened { device: String, after_s: f64 },
}

impl std::fmt::Display for CaptureEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CaptureEvent::Node { k, event } => write!(f, "note: point k={k}: {event}"),
            CaptureEvent::TxSwitchedOn {
                k,
                device,
                over_current,
            } => {
                let why = if *over_current {
                    "over-current (the board switched its output off)"
                } else {
                    "output found off"
                };
                write!(f, "note: {device}: {why} at point k={k}; switched on again")
            }
            CaptureEvent::TxTrippedDuringAcquisition { k } => write!(
                f,
                "note: point k={k}: the TX tripped during the acquisition; every node samples \
                 the point again"
            ),
            CaptureEvent::MarkedMissing { k, addresses } => write!(
                f,
                "warning: point k={k} written without sensor(s) {addresses:?} (allow_missing_sensors)"
            ),
            CaptureEvent::NodeLeftOut { reason } => write!(f, "warning: {reason}"),
            CaptureEvent::TornTail { path } => write!(
                f,
                "warning: {}: the last line was incomplete (a write cut short) and is cut off; \
                 that point is taken again",
                path.display()
            ),
            CaptureEvent::TxNotSwitchedOff { reason } => {
                write!(f, "warning: could not switch the TX off: {reason}")
            }
            CaptureEvent::PrismsMeasuredAgain { k, reason } => write!(
                f,
                "note: point k={k}: {reason}; the prisms are measured again"
            ),
            CaptureEvent::PortReopened { device, after_s } => {
                write!(f, "note: {device}: port reopened after {after_s:.1} s")
            }
            CaptureEvent::MoveTx { kind, k } => write!(
                f,
                "{kind} point k={k}: put the TX at its next pose, then press Enter"
            ),
        }
    }
}

/// Where progress goes.
pub trait Progress: Send {
    fn start(&mut self, label: &str, total: u32, done: u32);
    fn point(&mut self, k: u32);
    fn event(&mut self, event: &CaptureEvent);
    fn finish(&mut self);
    /// The capture's counters as it ends, completed or stopped by an error
    /// (which returns the error, not the counters): for a report of the
    /// recoveries of a capture that stopped.
    fn ended(&mut self, _summary: &super::CaptureSummary) {}
}

/// A bar on a terminal, plain lines elsewhere.
pub fn for_stderr() -> Box<dyn Progress> {
    if std::io::stderr().is_terminal() {
        Box::new(Bar(None))
    } else {
        Box::new(Lines::default())
    }
}

/// Nothing at all (the demo, benchmarks).
#[derive(Debug, Default)]
pub struct Quiet;

impl Progress for Quiet {
    fn start(&mut self, _: &str, _: u32, _: u32) {}
    fn point(&mut self, _: u32) {}
    fn event(&mut self, _: &CaptureEvent) {}
    fn finish(&mut self) {}
}

#[derive(Debug)]
struct Bar(Option<ProgressBar>);

impl Progress for Bar {
    fn start(&mut self, label: &str, total: u32, done: u32) {
        let bar = ProgressBar::new(u64::from(total));
        let style = ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} points, {per_sec}, ETA {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
        bar.set_style(style);
        bar.set_prefix(label.to_owned());
        bar.set_position(u64::from(done));
        bar.reset_eta();
        self.0 = Some(bar);
    }
    fn point(&mut self, _k: u32) {
        if let Some(b) = &self.0 {
            b.inc(1);
        }
    }
    fn event(&mut self, event: &CaptureEvent) {
        match &self.0 {
            Some(b) => b.suspend(|| eprintln!("{event}")),
            None => eprintln!("{event}"),
        }
    }
    fn finish(&mut self) {
        if let Some(b) = self.0.take() {
            b.finish();
        }
    }
}

#[derive(Debug, Default)]
struct Lines {
    label: String,
    total: u32,
    done: u32,
    started: Option<Instant>,
    first: u32,
}

impl Progress for Lines {
    fn start(&mut self, label: &str, total: u32, done: u32) {
        self.label = label.to_owned();
        self.total = total;
        self.done = done;
        self.first = done;
        self.started = Some(Instant::now());
        eprintln!("{label}: {done} of {total} points already captured");
    }
    fn point(&mut self, k: u32) {
        self.done += 1;
        let elapsed = self.started.map_or(Duration::ZERO, |s| s.elapsed());
        let taken = self.done - self.first;
        let rate = f64::from(taken) / elapsed.as_secs_f64().max(1e-9);
        let eta = f64::from(self.total - self.done.min(self.total)) / rate.max(1e-9);
        eprintln!(
            "{}: point k={k} written ({}/{}, {rate:.2} points/s, ETA {eta:.0} s)",
            self.label, self.done, self.total
        );
    }
    fn event(&mut self, event: &CaptureEvent) {
        eprintln!("{event}");
    }
    fn finish(&mut self) {}
}
