//! `rig track`: the TX tracked live. The nodes are triggered and read
//! continuously, epoch after epoch, as fast as the radio allows; each epoch
//! updates the tracker of `localize::track` (the iterated EKF over each
//! sensor's phasor with its phase removed as in eq. (42), the search of
//! eq. (38) to start and to recover) with every node at the time of its own
//! acquisition window, and the pose is written at once as a JSON line,
//! served over OpenIGTLink, and the raw readings kept as a capture that
//! `rig localize --filter` re-runs offline.
//!
//! The trigger and the reads are the capture's own ([`nodes::acquire`]:
//! retries, re-triggers, lost settings put back); a node that reboots is
//! re-configured by it or by the status read of one node per second, and
//! the track goes on. docs/live.md has the timing and the rate.

use crate::capture::CaptureError;
use crate::capture::instruments::Instruments;
use crate::capture::link::LinkMode;
use crate::capture::nodes::{
    self, AcquireParams, Acquisition, NodeEvent, NodeHealth, TriggerTime, WireSettings,
};
use crate::capture::session::{header, reading};
use crate::config::RigConfig;
use calib::CalibrationFile;
use drivers::sensornet::{BROADCAST_ADDRESS, Reply, Request};
use localize::capture::{CaptureKind, CaptureRecord, CaptureWriter};
use localize::localizer::Localizer;
use localize::track::{
    Reacquisition, TimedObservation, TrackEpoch, TrackState, TrackStatus, Tracker, settings_for,
};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

/// The radio's air rate and framing (docs/live.md): 38 400 bit/s, ten
/// bits on air per byte.
pub const AIR_S_PER_BYTE: f64 = 10.0 / 38_400.0;
/// A node's time from the end of a request to the start of its reply.
pub const NODE_TURNAROUND_S: f64 = 0.002;
/// A node's DFT and bookkeeping after its samples are in.
pub const NODE_COMPUTE_S: f64 = 0.001;
/// Waited beyond the acquisition before the first read, so that the read
/// does not reach a node a hair before its result is ready.
pub const READ_MARGIN_S: f64 = 0.0005;
/// A node's sampling time is known to lie between what the host saw leave
/// and what came back; a reading whose interval is wider than this (the
/// gateway or the host held up, a trigger sent again) is left out of the
/// track and the capture rather than taken at a wrong time (1.5 ms: 0.75 mm
/// at 0.5 m/s).
pub const TIMING_TOLERANCE_S: f64 = 0.0015;
/// A result reply on air: 52 bytes (docs/live.md).
const RESULT_BYTES: f64 = 52.0;
/// How often one node's status is read (round robin) to notice a reboot
/// that left no other trace.
pub const STATUS_EVERY: Duration = Duration::from_secs(1);
/// How often the status line is redrawn.
const STATUS_LINE_EVERY: Duration = Duration::from_millis(250);

/// How a track runs.
#[derive(Debug)]
pub struct TrackRequest {
    /// JSON lines go here; `None`: standard output.
    pub out: Option<PathBuf>,
    /// The raw readings as a capture (trajectory kind).
    pub capture: Option<PathBuf>,
    pub calibration: Option<CalibrationFile>,
    /// Poses are sent to this server's clients.
    pub igtl: Option<igtl::server::Server>,
    pub epochs: Option<u32>,
    pub duration_s: Option<f64>,
    /// Set (by a signal, a test) to stop after the epoch under way.
    pub stop: Arc<AtomicBool>,
    /// Draw a live status line on standard error.
    pub status_line: bool,
}

/// The node timing a track assumes, from rig.toml's node settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadioTiming {
    /// Trial and real acquisition and the DFT, s.
    pub acquisition_s: f64,
    /// From a node starting to sample to its real window's centre, s.
    pub window_centre_s: f64,
}

impl RadioTiming {
    pub fn new(config: &RigConfig) -> Self {
        let n = f64::from(config.node.dft_length);
        let fs = config.node.sample_rate_hz;
        Self {
            acquisition_s: 2.0 * n / fs + NODE_COMPUTE_S,
            window_centre_s: 1.5 * n / fs,
        }
    }
}

fn wire_bytes(frame: Result<Vec<u8>, drivers::sensornet::FrameError>) -> f64 {
    frame.map_or(14.0, |w| w.len() as f64)
}

/// Air time of a trigger request (or read request, the same size), s.
fn trigger_air_s(point: u32) -> f64 {
    let f = Request::Trigger { point }.to_frame(BROADCAST_ADDRESS, 0, 0);
    wire_bytes(f.encode()) * AIR_S_PER_BYTE
}

/// Air time of a unicast trigger's acknowledgement, s.
fn ack_air_s(point: u32, address: u8) -> f64 {
    let f = Reply::Triggered { point }
        .to_frame(0, address, 0)
        .map(|f| f.encode());
    match f {
        Ok(w) => wire_bytes(w) * AIR_S_PER_BYTE,
        Err(_) => 14.0 * AIR_S_PER_BYTE,
    }
}

/// The epoch the radio allows for `nodes` nodes: one broadcast trigger on
/// air, the acquisition, then for each node a read, the turnaround and the
/// 52-byte result, the first read sent so that it reaches its node as the
/// acquisition ends (docs/live.md).
pub fn radio_epoch_s(config: &RigConfig, nodes: usize) -> f64 {
    let t = RadioTiming::new(config);
    let read = trigger_air_s(0);
    let result = 52.0 * AIR_S_PER_BYTE;
    let per_node = read + NODE_TURNAROUND_S + result;
    read + t.acquisition_s + NODE_TURNAROUND_S + result + per_node * (nodes.max(1) - 1) as f64
}

/// One epoch as a JSON line.
#[derive(Debug, Clone, Serialize)]
pub struct EpochLine {
    pub k: u32,
    /// The pose's time, s since the track started (the mean of the nodes'
    /// window centres).
    pub t_s: f64,
    /// The same time, s since the Unix epoch.
    pub t_unix_s: f64,
    pub status: &'static str,
    pub position_m: Option<[f64; 3]>,
    pub normal: Option<[f64; 3]>,
    pub elevation_rad: Option<f64>,
    pub azimuth_rad: Option<f64>,
    pub velocity_m_s: Option<[f64; 3]>,
    /// Covariance of the position, m², room frame.
    pub position_covariance_m2: Option<[[f64; 3]; 3]>,
    /// Covariance of the normal (rank 2: tangent to it), room frame.
    pub normal_covariance: Option<[[f64; 3]; 3]>,
    pub position_sigma_m: Option<f64>,
    pub angle_sigma_rad: Option<f64>,
    /// `P(χ²)` of the innovations (of the search at an acquisition).
    pub chi2_p: Option<f64>,
    pub sensors_used: usize,
    /// Configured sensors without a result this epoch.
    pub missing: Vec<u8>,
    /// This epoch (re)started the track from a search.
    pub acquired: bool,
    /// From the last node's reply to this line being written, ms.
    pub latency_ms: Option<f64>,
}

/// What a track did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackSummary {
    pub epochs: u32,
    pub ok: u32,
    pub partial: u32,
    pub lost: u32,
    pub elapsed_s: f64,
    /// From the first trigger to the last pose.
    pub tracking_s: f64,
    /// Last node's reply to the pose's line written and flushed, ms, per
    /// epoch with a reply.
    pub latencies_ms: Vec<f64>,
    pub reacquisitions: Vec<Reacquisition>,
    pub node_reboots: u32,
    pub settings_lost: u32,
    pub retriggers: u32,
    pub radio_retries: u64,
    /// Readings left out because their sampling time was not known to
    /// [`TIMING_TOLERANCE_S`].
    pub untimed: u32,
    /// Messages a slow OpenIGTLink client missed.
    pub igtl_dropped: u64,
    /// The radio's epoch for the nodes tracked (`radio_epoch_s`).
    pub radio_epoch_s: f64,
    /// Every recovery, as told on standard error.
    pub events: Vec<String>,
}

impl TrackSummary {
    pub fn rate_hz(&self) -> f64 {
        if self.epochs < 2 {
            return 0.0;
        }
        f64::from(self.epochs - 1) / self.tracking_s.max(1e-9)
    }

    pub fn median_latency_ms(&self) -> f64 {
        median(&self.latencies_ms)
    }
}

pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        0.5 * (s[m - 1] + s[m])
    }
}

/// How far the wall clock may drift from the monotonic one before a track
/// says it stepped, s.
pub const WALL_STEP_S: f64 = 0.5;

fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The track clock: seconds since the start, and their wall-clock time.
#[derive(Debug, Clone, Copy)]
struct Clock {
    start: Instant,
    unix_start_s: f64,
}

impl Clock {
    fn now() -> Self {
        Self {
            start: Instant::now(),
            unix_start_s: unix_now_s(),
        }
    }

    /// The wall clock's step since the last look, s, where it moved by
    /// more than [`WALL_STEP_S`] against the monotonic clock (an NTP step,
    /// a person setting the time): `t_s` and `t_unix_s` keep counting from
    /// the start on the monotonic clock, and the step is told, not followed.
    fn wall_step(&self, offset_s: &mut f64, wall_unix_s: f64, now: Instant) -> Option<f64> {
        let offset = wall_unix_s - (self.unix_start_s + self.s(now));
        let step = offset - *offset_s;
        (step.abs() > WALL_STEP_S).then(|| {
            *offset_s = offset;
            step
        })
    }

    /// Seconds since the start (negative before it).
    fn s(&self, t: Instant) -> f64 {
        match t.checked_duration_since(self.start) {
            Some(d) => d.as_secs_f64(),
            None => -(self.start - t).as_secs_f64(),
        }
    }
}

/// When each node started sampling, s on the track clock, as the interval
/// the host's own instants allow: not before its trigger could reach it,
/// not after its acknowledgement (or, for the broadcast, the first result
/// of the epoch) says. A node that heard the broadcast sampled when all of
/// them did.
fn sampling_intervals(
    clock: &Clock,
    timing: &RadioTiming,
    k: u32,
    acq: &Acquisition,
) -> BTreeMap<u8, (f64, f64)> {
    let air = trigger_air_s(k);
    let result_air = RESULT_BYTES * AIR_S_PER_BYTE;
    // Its result was asked for after the acquisition ended.
    let broadcast_hi = acq
        .triggered_at
        .iter()
        .filter(|(_, t)| matches!(t, TriggerTime::Broadcast(_)))
        .filter_map(|(a, _)| acq.replied_at.get(a))
        .map(|r| clock.s(*r) - result_air - NODE_TURNAROUND_S - timing.acquisition_s)
        .fold(f64::INFINITY, f64::min);
    acq.triggered_at
        .iter()
        .map(|(&a, t)| {
            let interval = match *t {
                TriggerTime::Broadcast(sent) => (clock.s(sent) + air, broadcast_hi),
                TriggerTime::Acknowledged { sent, acked } => (
                    clock.s(sent) + air,
                    clock.s(acked) - ack_air_s(k, a) - NODE_TURNAROUND_S,
                ),
            };
            (a, interval)
        })
        .collect()
}

fn room_frame(s: &TrackState) -> ([[f64; 3]; 3], [[f64; 3]; 3]) {
    let c = s.pose_covariance();
    let (u, v) = localize::pose::tangent_basis(&s.pose.normal);
    let j = nalgebra::Matrix3x2::from_columns(&[u, v]);
    let cn = j * c.fixed_view::<2, 2>(3, 3) * j.transpose();
    let cp = c.fixed_view::<3, 3>(0, 0).into_owned();
    let rows = |m: &nalgebra::Matrix3<f64>| [0, 1, 2].map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]]);
    (rows(&cp), rows(&cn))
}

fn epoch_line(k: u32, clock: &Clock, e: &TrackEpoch, missing: Vec<u8>) -> EpochLine {
    let st = e.state.as_ref();
    let cov = st.map(room_frame);
    EpochLine {
        k,
        t_s: e.t_s,
        t_unix_s: clock.unix_start_s + e.t_s,
        status: e.status.as_str(),
        position_m: st.map(|s| s.pose.position_m.into()),
        normal: st.map(|s| s.pose.normal.into_inner().into()),
        elevation_rad: st.map(|s| s.pose.elevation_rad()),
        azimuth_rad: st.map(|s| s.pose.azimuth_rad()),
        velocity_m_s: st.map(|s| s.velocity_m_s.into()),
        position_covariance_m2: cov.map(|c| c.0),
        normal_covariance: cov.map(|c| c.1),
        position_sigma_m: st.map(TrackState::position_sigma_m),
        angle_sigma_rad: st.map(TrackState::angle_sigma_rad),
        chi2_p: e.chi2_p.is_finite().then_some(e.chi2_p),
        sensors_used: e.sensors_used,
        missing,
        acquired: e.acquired,
        latency_ms: None,
    }
}

/// The OpenIGTLink messages of an epoch: version 1 only with a pose, and
/// version 2 always, its status in the metadata (a lost epoch repeats the
/// last pose as INVALID).
fn igtl_messages(
    e: &TrackEpoch,
    last: Option<&TrackState>,
    t_unix_s: f64,
    id: u32,
) -> (Option<Vec<u8>>, Vec<u8>) {
    let pose = e.state.as_ref().or(last).map(|s| s.pose);
    let t = pose.map_or_else(
        || igtl::Transform::from_pose([0.0; 3], 0.0, 0.0),
        |p| igtl::Transform::from_pose(p.position_m.into(), p.elevation_rad(), p.azimuth_rad()),
    );
    let valid = e.state.is_some();
    let sigma_mm = e.state.map_or(String::new(), |s| {
        format!("{:.4}", s.position_sigma_m() * 1e3)
    });
    let sigma_deg = e.state.map_or(String::new(), |s| {
        format!("{:.4}", s.angle_sigma_rad().to_degrees())
    });
    let used = e.sensors_used.to_string();
    let meta = [
        ("TransformStatus", if valid { "OK" } else { "INVALID" }),
        ("Status", e.status.as_str()),
        ("PositionSigmaMm", sigma_mm.as_str()),
        ("AngleSigmaDeg", sigma_deg.as_str()),
        ("SensorsUsed", used.as_str()),
    ];
    let v2 = t.message_v2("TX", t_unix_s, id, &meta);
    (valid.then(|| t.message("TX", t_unix_s)), v2)
}

/// The capture file, written on a thread of its own: each record is synced
/// to disk, which must not hold up the next trigger.
struct CaptureSink {
    tx: Option<std::sync::mpsc::Sender<CaptureRecord>>,
    thread: Option<std::thread::JoinHandle<Result<(), localize::capture::CaptureError>>>,
    failed: Arc<AtomicBool>,
}

impl CaptureSink {
    fn open(path: Option<&PathBuf>, config: &RigConfig) -> Result<Self, CaptureError> {
        let failed = Arc::new(AtomicBool::new(false));
        let Some(path) = path else {
            return Ok(Self {
                tx: None,
                thread: None,
                failed,
            });
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| CaptureError::Io {
                path: dir.to_owned(),
                source,
            })?;
        }
        let mut w = CaptureWriter::create(path, &header(config, CaptureKind::Trajectory))?;
        let (tx, rx) = std::sync::mpsc::channel::<CaptureRecord>();
        let f = Arc::clone(&failed);
        let thread = std::thread::Builder::new()
            .name("track-capture".into())
            .spawn(move || {
                for r in rx {
                    if let Err(e) = w.write_record(&r) {
                        f.store(true, Ordering::Relaxed);
                        return Err(e);
                    }
                }
                Ok(())
            })
            .map_err(|source| CaptureError::Io {
                path: path.clone(),
                source,
            })?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            failed,
        })
    }

    fn send(&self, r: CaptureRecord) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(r);
        }
    }

    fn finish(mut self) -> Result<(), CaptureError> {
        drop(self.tx.take());
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => Ok(r?),
            Some(Err(_)) => Err(CaptureError::Setup("the capture writer panicked".into())),
            None => Ok(()),
        }
    }
}

/// The live status line on a terminal.
#[derive(Debug, Default)]
struct StatusLine {
    enabled: bool,
    last_draw: Option<Instant>,
    recent: std::collections::VecDeque<Instant>,
}

impl StatusLine {
    fn draw(&mut self, k: u32, line: &EpochLine, reacquired: usize) {
        if !self.enabled {
            return;
        }
        let now = Instant::now();
        self.recent.push_back(now);
        while self
            .recent
            .front()
            .is_some_and(|t| now - *t > Duration::from_secs(2))
        {
            self.recent.pop_front();
        }
        if self.last_draw.is_some_and(|t| now - t < STATUS_LINE_EVERY) {
            return;
        }
        self.last_draw = Some(now);
        let rate = match (self.recent.front(), self.recent.len()) {
            (Some(first), n) if n > 1 => (n - 1) as f64 / (now - *first).as_secs_f64(),
            _ => 0.0,
        };
        let sigma = line
            .position_sigma_m
            .map_or_else(|| "-".into(), |s| format!("{:.2} mm", s * 1e3));
        let latency = line
            .latency_ms
            .map_or_else(|| "-".into(), |l| format!("{l:.2} ms"));
        eprint!(
            "\r\x1b[Kepoch {k}: {rate:.2} Hz, latency {latency}, {} ({} sensors), σ {sigma}, {reacquired} re-acquisitions",
            line.status, line.sensors_used
        );
    }

    fn finish(&self) {
        if self.enabled && self.last_draw.is_some() {
            eprintln!();
        }
    }
}

/// Tells an event on standard error (after the status line) and keeps it.
fn tell(summary: &mut TrackSummary, status_line: bool, message: String) {
    if status_line {
        eprint!("\r\x1b[K");
    }
    eprintln!("{message}");
    summary.events.push(message);
}

/// The node setup: identity, settings read back, status. A node that does
/// not answer is left out of the track (told), the others are tracked.
async fn set_up(
    inst: &Instruments,
    addresses: Vec<u8>,
    settings: WireSettings,
) -> Result<(BTreeMap<u8, NodeHealth>, Vec<String>), CaptureError> {
    inst.gateway
        .run(move |net| {
            let mut health = BTreeMap::new();
            let mut left_out = Vec::new();
            for &a in &addresses {
                match nodes::set_up_node(net, a, &settings) {
                    Ok(h) => {
                        health.insert(a, h);
                    }
                    Err(e @ (CaptureError::Transport(_) | CaptureError::Replay(_))) => {
                        return Err(e);
                    }
                    Err(e) => left_out.push(format!("node {a} left out of the track: {e}")),
                }
            }
            Ok::<_, CaptureError>((health, left_out))
        })
        .await
}

/// Runs a track until `req` says stop, over instruments already open.
pub async fn track_with(
    config: &RigConfig,
    inst: &Instruments,
    localizer: &Localizer,
    req: &TrackRequest,
) -> Result<TrackSummary, CaptureError> {
    let started = Instant::now();
    let settings = config.capture_settings();
    let wire = WireSettings::from_config(config)?;
    let timing = RadioTiming::new(config);
    let mut summary = TrackSummary::default();
    let mut out: Box<dyn Write> = match &req.out {
        Some(p) => Box::new(std::io::BufWriter::new(std::fs::File::create(p).map_err(
            |source| CaptureError::Io {
                path: p.clone(),
                source,
            },
        )?)),
        None => Box::new(std::io::stdout()),
    };
    let sink = CaptureSink::open(req.capture.as_ref(), config)?;
    let configured: Vec<u8> = config.sensors.iter().map(|s| s.address).collect();
    let (mut health, left_out) = set_up(inst, configured.clone(), wire).await?;
    for m in left_out {
        tell(&mut summary, req.status_line, m);
    }
    let addresses: Vec<u8> = configured
        .iter()
        .copied()
        .filter(|a| health.contains_key(a))
        .collect();
    if addresses.is_empty() {
        return Err(CaptureError::Setup("no sensor node answered".into()));
    }
    summary.radio_epoch_s = radio_epoch_s(config, addresses.len());
    inst.tx.switch_on(config.frequency_hz).await?;
    let mut tracker = Tracker::new(settings_for(localizer));
    let clock = Clock::now();
    let mut status_line = StatusLine {
        enabled: req.status_line,
        ..Default::default()
    };
    let mut last_state: Option<TrackState> = None;
    let mut last_status = Instant::now();
    let mut next_status = 0usize;
    let mut first_pose_t: Option<f64> = None;
    let mut last_pose_t = 0.0;
    let io = |e: std::io::Error| CaptureError::Io {
        path: req
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from("standard output")),
        source: e,
    };
    let mut k = 0u32;
    let mut wall_offset_s = 0.0;
    let outcome: Result<(), CaptureError> = loop {
        if req.stop.load(Ordering::Relaxed)
            || req.epochs.is_some_and(|n| k >= n)
            || req
                .duration_s
                .is_some_and(|d| clock.start.elapsed().as_secs_f64() >= d)
        {
            break Ok(());
        }
        if sink.failed.load(Ordering::Relaxed) {
            break Err(CaptureError::Setup(
                "the capture file could not be written; the track stopped".into(),
            ));
        }
        let params = AcquireParams {
            addresses: addresses.clone(),
            trigger: k,
            settings: wire,
            acquisition: Duration::from_secs_f64(timing.acquisition_s + READ_MARGIN_S),
            polls: settings.result_polls,
            poll_interval: Duration::from_millis(settings.poll_interval_ms),
            // One round: a node that does not deliver this epoch is a
            // smaller update, and the next epoch asks it again.
            rounds: 1,
            check_status: false,
            resample: false,
        };
        let mut h = std::mem::take(&mut health);
        let r = inst
            .gateway
            .run(move |net| {
                let before = net.stats().retries;
                let r = nodes::acquire(net, &params, &mut h)?;
                Ok::<_, CaptureError>((r, h.clone(), net.stats().retries - before))
            })
            .await;
        let (acq, h, retries) = match r {
            Ok(x) => x,
            Err(e) => break Err(e),
        };
        health = h;
        summary.radio_retries += retries;
        note_events(&mut summary, req.status_line, &acq);
        let now = Instant::now();
        if let Some(step) = clock.wall_step(&mut wall_offset_s, unix_now_s(), now) {
            let t = clock.s(now);
            tell(
                &mut summary,
                req.status_line,
                format!(
                    "the wall clock stepped by {step:+.3} s at t = {t:.1} s; t_s and t_unix_s keep the monotonic clock from the start"
                ),
            );
        }
        // The epoch: each result at its node's window centre.
        let mut record = CaptureRecord {
            k,
            reference: None,
            sensors: Vec::with_capacity(addresses.len()),
            extra: Default::default(),
        };
        let mut times = serde_json::Map::new();
        let mut sensor_t = Vec::with_capacity(addresses.len());
        let intervals = sampling_intervals(&clock, &timing, k, &acq);
        for &a in &addresses {
            let (Some(r), Some(&(lo, hi))) = (acq.results.get(&a), intervals.get(&a)) else {
                continue;
            };
            if hi - lo > TIMING_TOLERANCE_S {
                summary.untimed += 1;
                continue;
            }
            let reading = match reading(config, a, r) {
                Ok(x) => x,
                Err(e) => {
                    tell(&mut summary, req.status_line, format!("epoch {k}: {e}"));
                    continue;
                }
            };
            // The trigger reaches a node promptly unless something held it
            // up, which the interval's width bounds.
            let t = lo + timing.window_centre_s;
            times.insert(a.to_string(), t.into());
            sensor_t.push((reading.any_saturated(), t));
            record.sensors.push(reading);
        }
        let missing: Vec<u8> = configured
            .iter()
            .copied()
            .filter(|a| !times.contains_key(&a.to_string()))
            .collect();
        // The pose is reported at the median window: the nodes that heard
        // the broadcast sampled together, and a node triggered alone later
        // is the one taken away from the epoch's time, not all of them.
        let t_epoch = if sensor_t.is_empty() {
            // Nothing came: the epoch is when its reads ended.
            clock.s(Instant::now())
        } else {
            median(&sensor_t.iter().map(|(_, t)| *t).collect::<Vec<_>>())
        };
        let observed = if record.sensors.is_empty() {
            Ok(localize::localizer::PointObservations {
                observations: Vec::new(),
                dropped: 0,
            })
        } else {
            localizer.observations(&record)
        };
        let measurements: Vec<TimedObservation> = match observed {
            Ok(po) => sensor_t
                .iter()
                .filter(|(saturated, _)| !saturated)
                .zip(&po.observations)
                .map(|((_, t), o)| TimedObservation {
                    t_s: *t,
                    observation: *o,
                })
                .collect(),
            Err(e) => {
                tell(&mut summary, req.status_line, format!("epoch {k}: {e}"));
                Vec::new()
            }
        };
        let e = tracker.epoch(t_epoch, &measurements);
        let last_reply = acq.replied_at.values().max().copied();
        let mut line = epoch_line(k, &clock, &e, missing.clone());
        line.latency_ms = last_reply.map(|t| t.elapsed().as_secs_f64() * 1e3);
        let text = match serde_json::to_string(&line) {
            Ok(t) => t,
            Err(e) => break Err(io(std::io::Error::other(e))),
        };
        if let Err(e) = writeln!(out, "{text}").and_then(|()| out.flush()) {
            break Err(io(e));
        }
        if let Some(t) = last_reply {
            summary.latencies_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        if let Some(server) = &req.igtl {
            let (v1, v2) = igtl_messages(&e, last_state.as_ref(), line.t_unix_s, k);
            server.publish_versions(v1, v2);
        }
        if e.state.is_some() {
            last_state = e.state;
        }
        match e.status {
            TrackStatus::Ok => summary.ok += 1,
            TrackStatus::Partial => summary.partial += 1,
            TrackStatus::Lost => summary.lost += 1,
        }
        summary.epochs += 1;
        last_pose_t = clock.s(Instant::now());
        first_pose_t.get_or_insert(last_pose_t);
        status_line.draw(k, &line, tracker.reacquisitions().len());
        // The raw readings, for `rig localize --filter` offline.
        record.extra.insert("t_s".into(), t_epoch.into());
        record.extra.insert("sensor_t_s".into(), times.into());
        record
            .extra
            .insert("t_unix_s".into(), (clock.unix_start_s + t_epoch).into());
        if !missing.is_empty() {
            record.extra.insert("missing".into(), missing.into());
        }
        sink.send(record);
        // One node's status now and then: a reboot that showed nowhere
        // else (settings equal to its defaults) is seen and re-applied.
        if last_status.elapsed() >= STATUS_EVERY {
            last_status = Instant::now();
            let a = addresses[next_status % addresses.len()];
            next_status += 1;
            let mut h = health.remove(&a).unwrap_or_default();
            let status = inst.gateway.run(move |net| {
                let r = nodes::check_reboot(net, a, &wire, &mut h);
                Ok::<_, CaptureError>((r, h.clone()))
            });
            // The TX on its own port meanwhile: a coil that tripped is
            // switched on again (its epochs showed no field: lost, not a
            // wrong pose).
            let tx = inst.tx.run(|t| {
                let tripped = t.over_current()? || !t.output()?;
                if tripped {
                    t.clear_status()?;
                    t.set_output(true)?;
                }
                Ok::<_, drivers::scpi::TxBoardError>(tripped)
            });
            let (r, tx) = tokio::join!(status, tx);
            match tx {
                Ok(true) => tell(
                    &mut summary,
                    req.status_line,
                    format!("epoch {k}: the TX had switched off; switched on again"),
                ),
                Ok(false) => {}
                Err(e) => break Err(e),
            }
            match r {
                Ok((Ok(true), h)) => {
                    health.insert(a, h);
                    summary.node_reboots += 1;
                    let m = NodeEvent::Rebooted { address: a }.to_string();
                    tell(&mut summary, req.status_line, format!("epoch {k}: {m}"));
                }
                Ok((_, h)) => {
                    // Not answering now is no reason to stop: the next
                    // epochs show whether it delivers.
                    health.insert(a, h);
                }
                Err(e) => break Err(e),
            }
        }
        k += 1;
    };
    status_line.finish();
    summary.tracking_s = last_pose_t - first_pose_t.unwrap_or(last_pose_t);
    summary.reacquisitions = tracker.reacquisitions().to_vec();
    if let Some(s) = &req.igtl {
        summary.igtl_dropped = s.dropped();
    }
    // Leave the coil cold; a failure here costs no data.
    if let Err(e) = inst.tx.run(|t| t.set_output(false)).await {
        tell(
            &mut summary,
            req.status_line,
            format!("the TX could not be switched off: {e}"),
        );
    }
    let written = sink.finish();
    summary.elapsed_s = started.elapsed().as_secs_f64();
    outcome?;
    written?;
    Ok(summary)
}

fn note_events(summary: &mut TrackSummary, status_line: bool, acq: &Acquisition) {
    for e in &acq.events {
        match e {
            NodeEvent::Rebooted { .. } | NodeEvent::RebootedDuring { .. } => {
                summary.node_reboots += 1;
            }
            NodeEvent::SettingsLost { .. } => summary.settings_lost += 1,
            NodeEvent::Retriggered { .. } => {
                summary.retriggers += 1;
                // Routine under frame loss: counted, not told.
                continue;
            }
        }
        tell(summary, status_line, e.to_string());
    }
}

/// Opens the gateway and the TX of rig.toml's `[devices]` (the track needs
/// no tachymeter or positioner) and runs the track.
pub fn track(
    config: &RigConfig,
    mode: &LinkMode,
    req: &TrackRequest,
    handle_signals: bool,
) -> Result<TrackSummary, CaptureError> {
    if let Some(path) = req.capture.as_ref().filter(|p| p.exists()) {
        return Err(CaptureError::Exists { path: path.clone() });
    }
    let devices = config.devices.as_ref().ok_or_else(|| {
        CaptureError::Setup(
            "rig.toml has no [devices] table naming the instruments' serial ports".into(),
        )
    })?;
    let mut devices = devices.clone();
    devices.tachymeter = None;
    devices.positioner = None;
    let mut settings = config.capture_settings();
    // Sent once: a node's sampling time is then known to the air time of
    // one frame, not left open between two copies (3.65 ms, 1.8 mm at
    // 0.5 m/s); a node that missed it is triggered alone.
    settings.broadcast_repeats = 1;
    // A silent node must cost an epoch a few reply timeouts, not seconds.
    settings.radio_budget_ms = settings
        .radio_budget_ms
        .min(4 * settings.reply_timeout_ms.max(1));
    let localizer = crate::pipeline::localizer(config, req.calibration.as_ref())
        .map_err(|e| CaptureError::Setup(vocab::error_chain(&e)))?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|source| CaptureError::Io {
            path: "tokio runtime".into(),
            source,
        })?;
    let inst = Instruments::open(&devices, &settings, mode)?;
    let r = rt.block_on(async {
        if handle_signals {
            let stop = Arc::clone(&req.stop);
            use tokio::signal::unix::{SignalKind, signal};
            let mut term = signal(SignalKind::terminate()).map_err(|source| CaptureError::Io {
                path: "SIGTERM".into(),
                source,
            })?;
            let mut int = signal(SignalKind::interrupt()).map_err(|source| CaptureError::Io {
                path: "SIGINT".into(),
                source,
            })?;
            tokio::spawn(async move {
                tokio::select! {
                    _ = term.recv() => {}
                    _ = int.recv() => {}
                }
                stop.store(true, Ordering::Relaxed);
            });
        }
        track_with(config, &inst, &localizer, req).await
    });
    let closed = inst.close();
    let r = r?;
    closed?;
    Ok(r)
}

#[cfg(test)]
mod tests;
