//! One capture: per point move the TX, check it drives the coil, trigger
//! and read every node, check the TX again, measure the prisms, and append
//! the record, flushed and synced. `--resume` continues after the last
//! complete record of an existing capture.
//!
//! Where the TX moves in small steps (a trajectory), the tachymeter measures
//! the prisms, aimed from the last reference, while the nodes acquire: the
//! two devices work at once on their own port threads, and each sees the
//! traffic it would have seen in turn (`[capture] early_prisms`).
//!
//! A point is written only whole: every configured sensor (unless rig.toml
//! allows a marked point without some), the reference where a tachymeter is
//! configured, and a TX that was on throughout. Nothing is filled in: each
//! `v_rx` is a node's reply for this point divided by the configured gain of
//! the path it names.

use super::aim::{self, AimError, AimParams, Prior, PrismMeasurement};
use super::error::CaptureError;
use super::instruments::{Instrument, Instruments, TachymeterDriver};
use super::nodes::{self, AcquireParams, Acquisition, NodeEvent, NodeHealth, WireSettings};
use super::progress::{CaptureEvent, Progress};
use crate::config::{CaptureConfig, RigConfig};
use drivers::positioner::Plan;
use drivers::scpi::TxBoardError;
use drivers::sensornet::{NodeLinkStats, PointResult};
use localize::capture::{
    Capture, CaptureHeader, CaptureKind, CaptureRecord, CaptureWriter, HeaderSensor, Reference,
    SensorReading, SignalPath,
};
use localize::{Complex64, SensorAddress};
use nalgebra::{Rotation3, Vector3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How often a point's prisms are measured before the capture stops: a
/// failed round is dropped whole and the prisms are measured again.
const PRISM_ROUNDS: u32 = 3;

use localize::capture::MIRROR_KEY;

/// What to capture.
#[derive(Debug, Clone)]
pub struct CaptureRequest {
    pub kind: CaptureKind,
    pub out: PathBuf,
    /// How many points; default: the positioner's plan.
    pub points: Option<u32>,
    pub resume: bool,
    /// A calibration whose G judges the labelling of unnamed prisms; without
    /// it the nominal G does (weakly; `rig calibrate` resolves the rest).
    pub calibration: Option<calib::CalibrationFile>,
}

/// Recoveries and where time went, for the operator and the fault tests.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CaptureSummary {
    pub kind: Option<CaptureKind>,
    /// Points in the file at the end.
    pub points: u32,
    /// Points written by this run.
    pub written: u32,
    /// Points found in the file when resuming.
    pub resumed_from: u32,
    pub node_reboots: u32,
    pub retriggers: u32,
    pub point_rounds: u32,
    pub prism_searches: u32,
    /// Points whose last prism was found by aiming where the other two and
    /// the field's normal put it (measured there, never computed).
    pub prisms_aimed_from_two: u32,
    /// Prism measurements taken again from the start after one failed.
    pub prism_rounds: u32,
    pub tx_recoveries: u32,
    pub port_reopens: u32,
    /// Radio requests the gateway's driver sent again (a lost or corrupted
    /// frame) while acquiring the points.
    pub radio_retries: u64,
    /// The link quality the rig saw, per node address: requests, frames
    /// sent, retries, requests lost (set-up and points, this run).
    pub link: BTreeMap<u8, NodeLinkStats>,
    /// Points written with a sensor missing (allowed by rig.toml).
    pub marked_missing: u32,
    /// Points whose prisms were measured while the nodes acquired, aimed
    /// from the last reference.
    pub prisms_measured_early: u32,
    /// Early prism measurements not used, because the field then placed the
    /// TX more than a metre from the last reference (measured again).
    pub early_prisms_dropped: u32,
    pub elapsed_s: f64,
}

impl CaptureSummary {
    pub fn points_per_second(&self) -> f64 {
        f64::from(self.written) / self.elapsed_s.max(1e-9)
    }

    /// Every node's link summed: what the gateway carried.
    pub fn link_total(&self) -> NodeLinkStats {
        let mut t = NodeLinkStats::default();
        for n in self.link.values() {
            t.add(n);
        }
        t
    }

    /// One line per node: frames sent, retries, requests lost, and the
    /// fraction of frames answered.
    pub fn link_report(&self) -> String {
        let mut s = String::new();
        for (a, n) in &self.link {
            s.push_str(&format!(
                "  node {a:>3}: {} requests, {} frames sent, {} retries, {} lost, {:.1} % of frames answered\n",
                n.requests,
                n.frames_sent,
                n.retries,
                n.lost,
                100.0 * n.success_rate()
            ));
        }
        s
    }

    fn add_link(&mut self, delta: BTreeMap<u8, NodeLinkStats>) {
        for (a, d) in delta {
            self.link.entry(a).or_default().add(&d);
        }
    }
}

/// Each node's link counters since `before` (the driver counts since its
/// port was opened; a reopened port starts from zero).
fn link_since(
    before: &BTreeMap<u8, NodeLinkStats>,
    now: &BTreeMap<u8, NodeLinkStats>,
) -> BTreeMap<u8, NodeLinkStats> {
    now.iter()
        .map(|(a, n)| (*a, n.since(&before.get(a).copied().unwrap_or_default())))
        .collect()
}

fn plan(kind: CaptureKind) -> Plan {
    match kind {
        CaptureKind::Calibration => Plan::Calibration,
        CaptureKind::Trajectory => Plan::Trajectory,
    }
}

/// The capture header rig.toml gives.
pub fn header(config: &RigConfig, kind: CaptureKind) -> CaptureHeader {
    CaptureHeader::new(
        kind,
        config.frequency_hz,
        config
            .sensors
            .iter()
            .map(|s| HeaderSensor {
                address: s.sensor_address(),
                position_m: s.position_m,
                rotation_deg: s.rotation_deg,
            })
            .collect(),
    )
}

/// An existing capture, cut after its last complete line.
#[derive(Debug)]
pub struct Existing {
    pub capture: Capture,
    /// Bytes up to and including the last line end.
    pub valid_len: u64,
    /// The torn tail that will be cut off, if any.
    pub torn: bool,
}

/// Reads a capture to resume: whatever follows the last line end (a record
/// cut short by a crash or a power loss) is not part of it.
pub fn read_existing(path: &Path) -> Result<Existing, CaptureError> {
    let bytes = std::fs::read(path).map_err(|source| CaptureError::Io {
        path: path.to_owned(),
        source,
    })?;
    let valid = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let (capture, _warnings) = Capture::from_reader(&bytes[..valid], path)?;
    Ok(Existing {
        capture,
        valid_len: valid as u64,
        torn: valid < bytes.len(),
    })
}

/// Converts a node's DFT value to `V_RX` by the configured path gain.
pub fn reading(
    config: &RigConfig,
    address: u8,
    r: &PointResult,
) -> Result<SensorReading, CaptureError> {
    let sensor = config.sensor(SensorAddress(address)).ok_or_else(|| {
        CaptureError::Setup(format!("node {address} answered but is not in rig.toml"))
    })?;
    let mut v_rx = [[0.0; 2]; 3];
    let mut path = [SignalPath::Amp; 3];
    let mut saturated = [false; 3];
    for (i, c) in r.coils.iter().enumerate() {
        let p = c.path;
        let v = Complex64::new(f64::from(c.re), f64::from(c.im)) / sensor.path_gain(p, i);
        if !(v.re.is_finite() && v.im.is_finite()) {
            return Err(CaptureError::Setup(format!(
                "node {address}: coil {i} gives a non-finite V_RX with the configured gain"
            )));
        }
        v_rx[i] = [v.re, v.im];
        path[i] = p;
        saturated[i] = c.saturated;
    }
    Ok(SensorReading {
        address: SensorAddress(address),
        v_rx,
        path,
        saturated,
    })
}

/// A session's state between points.
struct Session<'a> {
    config: &'a RigConfig,
    settings: CaptureConfig,
    node_settings: WireSettings,
    inst: &'a Instruments,
    kind: CaptureKind,
    addresses: Vec<u8>,
    health: BTreeMap<u8, NodeHealth>,
    /// The last fitted reference: rotation (with roll) and position.
    last: Option<(Rotation3<f64>, Vector3<f64>)>,
    localizer: localize::localizer::Localizer,
    aim: Option<AimParams>,
    /// The mirror labelling of the reference just measured, if ambiguous.
    pending_mirror: Option<[[f64; 3]; 3]>,
    /// The last point's prisms were aimed from the reference before it (the
    /// TX moved less than a metre): the capture moves in small steps.
    small_steps: bool,
    summary: CaptureSummary,
}

/// Runs a capture to its end (or to the first error it cannot recover
/// from, leaving every point taken so far in the file).
pub async fn capture(
    config: &RigConfig,
    inst: &Instruments,
    req: &CaptureRequest,
    progress: &mut dyn Progress,
) -> Result<CaptureSummary, CaptureError> {
    let started = Instant::now();
    let settings = config.capture_settings();
    let header = header(config, req.kind);
    let (mut writer, done, last_reference) = open_output(&header, req, progress)?;
    let total = match (req.points, &inst.positioner) {
        (Some(n), _) => n,
        (None, Some(p)) => {
            let plan = plan(req.kind);
            p.run(move |s| s.plan_count(plan)).await?
        }
        (None, None) => {
            return Err(CaptureError::Setup(
                "without a positioner in [devices], --points says how many points to take".into(),
            ));
        }
    };
    let tachymeter = config.tachymeter.as_ref();
    if inst.tachymeter.is_some() && tachymeter.is_none() {
        return Err(CaptureError::Setup(
            "[devices] names a tachymeter but rig.toml has no [tachymeter] (station, prisms)"
                .into(),
        ));
    }
    let mut s = Session {
        config,
        node_settings: WireSettings::from_config(config)?,
        inst,
        kind: req.kind,
        addresses: config.sensors.iter().map(|s| s.address).collect(),
        health: BTreeMap::new(),
        last: last_reference.as_ref().and_then(|r| {
            let t = tachymeter?;
            let body = t.prisms_m.map(Vector3::from);
            let measured = r.prisms_m.map(Vector3::from);
            localize::prisms::fit_reference(&body, &measured)
                .map(|f| (f.rotation, f.pose.position_m))
        }),
        localizer: crate::pipeline::localizer(config, req.calibration.as_ref())
            .map_err(|e| CaptureError::Setup(vocab::error_chain(&e)))?,
        aim: inst.tachymeter.as_ref().and(tachymeter).map(|t| AimParams {
            station_m: Vector3::from(t.station_m),
            prisms_body_m: t.prisms_m.map(Vector3::from),
            fine_adjust_rad: settings.fine_adjust_rad,
            search_rad: settings.search_rad,
            attempts: settings.prism_attempts,
        }),
        settings,
        pending_mirror: None,
        small_steps: false,
        summary: CaptureSummary {
            kind: Some(req.kind),
            resumed_from: done,
            ..Default::default()
        },
    };
    progress.start(&req.kind.to_string(), total, done.min(total));
    let outcome = if done < total {
        s.points(done, total, &mut writer, progress).await
    } else {
        Ok(())
    };
    progress.finish();
    s.summary.points = if outcome.is_ok() {
        total.max(done)
    } else {
        done + s.summary.written
    };
    s.summary.port_reopens = inst.gateway.reopens().await + inst.tx.reopens().await;
    if let Some(t) = &inst.tachymeter {
        s.summary.port_reopens += t.reopens().await;
    }
    if let Some(p) = &inst.positioner {
        s.summary.port_reopens += p.reopens().await;
    }
    s.summary.elapsed_s = started.elapsed().as_secs_f64();
    progress.ended(&s.summary);
    outcome.map(|()| s.summary)
}

/// Creates the capture, or opens it for appending when resuming. Returns
/// the writer, the number of points already in it and the last reference.
fn open_output(
    header: &CaptureHeader,
    req: &CaptureRequest,
    progress: &mut dyn Progress,
) -> Result<(CaptureWriter, u32, Option<Reference>), CaptureError> {
    let exists = req.out.exists();
    if exists && !req.resume {
        return Err(CaptureError::Resume {
            path: req.out.clone(),
            reason: "the file exists; --resume continues it (or move it away to start anew)".into(),
        });
    }
    if !exists {
        if let Some(dir) = req.out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| CaptureError::Io {
                path: dir.to_owned(),
                source,
            })?;
        }
        return Ok((CaptureWriter::create(&req.out, header)?, 0, None));
    }
    let existing = read_existing(&req.out)?;
    let bad = |reason: String| CaptureError::Resume {
        path: req.out.clone(),
        reason,
    };
    let h = &existing.capture.header;
    if h.kind != header.kind {
        return Err(bad(format!(
            "it is a {} capture, not {}",
            h.kind, header.kind
        )));
    }
    if h.sensors != header.sensors || h.frequency_hz != header.frequency_hz {
        return Err(bad(
            "its header (sensors, frequency) differs from what rig.toml gives now".into(),
        ));
    }
    for (i, r) in existing.capture.records.iter().enumerate() {
        if r.k as usize != i {
            return Err(bad(format!(
                "record {} has k={}, expected {i} (points are taken in order from 0)",
                i + 1,
                r.k
            )));
        }
    }
    if existing.torn {
        progress.event(&CaptureEvent::TornTail {
            path: req.out.clone(),
        });
    }
    let done = existing.capture.records.len() as u32;
    let last = existing
        .capture
        .records
        .last()
        .and_then(|r| r.reference.clone());
    Ok((
        CaptureWriter::append(&req.out, existing.valid_len)?,
        done,
        last,
    ))
}

impl Session<'_> {
    /// Sets up and takes points `from..to`, each appended as it is taken.
    async fn points(
        &mut self,
        from: u32,
        to: u32,
        writer: &mut CaptureWriter,
        progress: &mut dyn Progress,
    ) -> Result<(), CaptureError> {
        self.set_up(progress).await?;
        for k in from..to {
            let record = match self.point(k, progress).await {
                Ok(r) => r,
                Err(e) => {
                    self.tell_reopened(progress);
                    return Err(e.at_point(self.kind, k));
                }
            };
            writer.write_record(&record)?;
            self.summary.written += 1;
            self.tell_reopened(progress);
            progress.point(k);
        }
        // Leave the coil cold; a failure here costs no data.
        if let Err(e) = self.inst.tx.run(|t| t.set_output(false)).await {
            progress.event(&CaptureEvent::TxNotSwitchedOff {
                reason: e.to_string(),
            });
        }
        Ok(())
    }

    /// Tells the operator of every port reopened since the last point.
    fn tell_reopened(&self, progress: &mut dyn Progress) {
        let inst = self.inst;
        let mut told = |label: &str, reopened: Vec<Duration>| {
            for d in reopened {
                progress.event(&CaptureEvent::PortReopened {
                    device: label.to_owned(),
                    after_s: d.as_secs_f64(),
                });
            }
        };
        told(inst.gateway.label(), inst.gateway.take_reopened());
        told(inst.tx.label(), inst.tx.take_reopened());
        if let Some(t) = &inst.tachymeter {
            told(t.label(), t.take_reopened());
        }
        if let Some(p) = &inst.positioner {
            told(p.label(), p.take_reopened());
        }
    }

    fn acquisition_time(&self) -> Duration {
        if self.inst.is_replay() {
            return Duration::ZERO;
        }
        // A trial acquisition and the measurement, DFT length samples each.
        let n = f64::from(self.config.node.dft_length);
        Duration::from_secs_f64(2.0 * n / self.config.node.sample_rate_hz)
    }

    fn poll_interval(&self) -> Duration {
        if self.inst.is_replay() {
            Duration::ZERO
        } else {
            Duration::from_millis(self.settings.poll_interval_ms)
        }
    }

    /// Node settings pushed and read back, TX on at the configured
    /// frequency, the station set up.
    async fn set_up(&mut self, progress: &mut dyn Progress) -> Result<(), CaptureError> {
        let addresses = self.addresses.clone();
        let ns = self.node_settings;
        let allow = self.settings.allow_missing_sensors;
        let (health, left_out, link) = self
            .inst
            .gateway
            .run(move |net| {
                let before = net.stats().nodes.clone();
                let mut health = BTreeMap::new();
                let mut left_out = Vec::new();
                for &a in &addresses {
                    match nodes::set_up_node(net, a, &ns) {
                        Ok(h) => {
                            health.insert(a, h);
                        }
                        Err(e) if allow && !is_fatal(&e) => left_out.push(e.to_string()),
                        Err(e) => return Err(e),
                    }
                }
                Ok::<_, CaptureError>((health, left_out, link_since(&before, &net.stats().nodes)))
            })
            .await?;
        self.summary.add_link(link);
        for reason in left_out {
            progress.event(&CaptureEvent::NodeLeftOut { reason });
        }
        self.health = health;
        self.inst.tx.switch_on(self.config.frequency_hz).await?;
        if let (Some(geo), Some(a)) = (&self.inst.tachymeter, &self.aim) {
            let station = a.station_m;
            geo.run(move |g| aim::set_up(g, &station)).await?;
        }
        Ok(())
    }

    /// Checks that the TX drives the coil. `Ok(false)` when it had tripped
    /// (over-current, output off) and was switched on again.
    async fn check_tx(
        &mut self,
        k: u32,
        progress: &mut dyn Progress,
    ) -> Result<bool, CaptureError> {
        let min = self.settings.min_tx_current_a;
        let (over, on) = self
            .inst
            .tx
            .run(|t| Ok::<_, TxBoardError>((t.over_current()?, t.output()?)))
            .await?;
        if over || !on {
            self.summary.tx_recoveries += 1;
            // *CLS empties the error queue (the -300 entry) so that the
            // setter's error check sees only its own result.
            self.inst
                .tx
                .run(|t| {
                    t.clear_status()?;
                    t.set_output(true)
                })
                .await?;
            progress.event(&CaptureEvent::TxSwitchedOn {
                k,
                device: self.inst.tx.label().to_owned(),
                over_current: over,
            });
            return Ok(false);
        }
        let current = self.inst.tx.run(|t| t.current_a()).await?;
        if !(current.is_finite() && current >= min) {
            return Err(CaptureError::TxFault {
                kind: self.kind,
                k,
                device: self.inst.tx.label().to_owned(),
                message: format!(
                    "coil current {current} A is below [capture] min_tx_current_a = {min} A"
                ),
            });
        }
        Ok(true)
    }

    async fn move_to(&mut self, k: u32, progress: &mut dyn Progress) -> Result<(), CaptureError> {
        match &self.inst.positioner {
            Some(p) => {
                let plan = plan(self.kind);
                p.run(move |s| s.move_to(plan, k)).await
            }
            None => {
                progress.event(&CaptureEvent::MoveTx { kind: self.kind, k });
                tokio::task::spawn_blocking(move || {
                    let mut line = String::new();
                    match std::io::stdin().read_line(&mut line) {
                        Ok(0) | Err(_) => Err(CaptureError::Interrupted),
                        Ok(_) => Ok(()),
                    }
                })
                .await
                .map_err(|_| CaptureError::Interrupted)?
            }
        }
    }

    async fn acquire(&mut self, k: u32, resample: bool) -> Result<Acquisition, CaptureError> {
        let params = AcquireParams {
            addresses: self.addresses.clone(),
            trigger: k,
            resample,
            settings: self.node_settings,
            acquisition: self.acquisition_time(),
            polls: self.settings.result_polls,
            poll_interval: self.poll_interval(),
            rounds: self.settings.point_attempts,
            check_status: self.settings.check_status,
        };
        let mut health = std::mem::take(&mut self.health);
        let (acq, health, link) = self
            .inst
            .gateway
            .run(move |net| {
                // The driver counts since its port was opened; the
                // difference is this point's share.
                let before = net.stats().nodes.clone();
                // An error goes to the port's recovery (a lost link is
                // reopened and the job run again); its traffic is not counted.
                let r = nodes::acquire(net, &params, &mut health)?;
                let link = link_since(&before, &net.stats().nodes);
                Ok::<_, CaptureError>((r, health.clone(), link))
            })
            .await?;
        self.health = health;
        self.summary.radio_retries += link.values().map(|n| n.retries).sum::<u64>();
        self.summary.add_link(link);
        Ok(acq)
    }

    /// Triggers and reads every node with the TX checked before and after;
    /// an acquisition during which the TX tripped is dropped and taken again.
    async fn acquire_checked(
        &mut self,
        k: u32,
        progress: &mut dyn Progress,
    ) -> Result<Acquisition, CaptureError> {
        let mut attempt = 0u32;
        loop {
            // A TX that tripped before the trigger is switched on again and
            // checked once more before anything is sampled.
            if !self.check_tx(k, progress).await? && !self.check_tx(k, progress).await? {
                return Err(CaptureError::TxFault {
                    kind: self.kind,
                    k,
                    device: self.inst.tx.label().to_owned(),
                    message: "tripped again right after switching on".into(),
                });
            }
            let acq = self.acquire(k, attempt > 0).await?;
            // The recoveries of an acquisition whose values are dropped
            // below happened all the same (a reboot's settings re-applied).
            self.note_events(k, &acq, progress);
            // Sampled with the coil driven throughout? An over-current in
            // between latches the questionable register, which tells; the
            // values of that acquisition are dropped, never written.
            if self.check_tx(k, progress).await? {
                return Ok(acq);
            }
            attempt += 1;
            if attempt > self.settings.tx_fault_retries {
                return Err(CaptureError::TxFault {
                    kind: self.kind,
                    k,
                    device: self.inst.tx.label().to_owned(),
                    message: format!(
                        "over-current during the acquisition, {attempt} time(s); \
                         the point was not written"
                    ),
                });
            }
            progress.event(&CaptureEvent::TxTrippedDuringAcquisition { k });
        }
    }

    /// Takes point `k` whole.
    async fn point(
        &mut self,
        k: u32,
        progress: &mut dyn Progress,
    ) -> Result<CaptureRecord, CaptureError> {
        self.move_to(k, progress).await?;
        // In small steps the prisms will be aimed from the last reference,
        // which is known now: the tachymeter measures them while the nodes
        // acquire. Where the field agrees, every device sees the traffic the
        // point would have had in turn; where the field puts the TX more than
        // a metre away, that round is dropped and the prisms are aimed from
        // the field as usual.
        let early_prior = match (self.small_steps && self.settings.early_prisms, self.last) {
            (true, Some((r, t))) => Some(Prior::Named(r, t)),
            _ => None,
        };
        let inst = self.inst;
        let early_params = self.aim.clone();
        let early = async move {
            match (early_prior, &inst.tachymeter, early_params) {
                (Some(prior), Some(geo), Some(params)) => {
                    Some(prism_round(geo, params, prior).await)
                }
                _ => None,
            }
        };
        let (acq, early) = tokio::join!(self.acquire_checked(k, progress), early);
        let acq = acq?;
        if !acq.missing.is_empty() && !self.settings.allow_missing_sensors {
            if let Some((&address, reason)) = acq.missing.iter().next() {
                return Err(CaptureError::MissingSensor {
                    kind: self.kind,
                    k,
                    device: self.inst.gateway.label().to_owned(),
                    address,
                    reason: reason.clone(),
                });
            }
        }
        let mut sensors = Vec::with_capacity(self.addresses.len());
        for &a in &self.addresses {
            if let Some(r) = acq.results.get(&a) {
                sensors.push(reading(self.config, a, r)?);
            }
        }
        let mut record = CaptureRecord {
            k,
            reference: None,
            sensors,
            extra: Default::default(),
        };
        if !acq.missing.is_empty() {
            self.summary.marked_missing += 1;
            record.extra.insert(
                "missing".into(),
                serde_json::Value::from(acq.missing.keys().copied().collect::<Vec<u8>>()),
            );
            progress.event(&CaptureEvent::MarkedMissing {
                k,
                addresses: acq.missing.keys().copied().collect(),
            });
        }
        if self.aim.is_some() {
            record.reference = Some(self.reference(k, &record, early, progress).await?);
            if let Some(m) = self.pending_mirror.take() {
                record.extra.insert(MIRROR_KEY.into(), serde_json::json!(m));
            }
        }
        Ok(record)
    }

    /// Tells the operator of an acquisition's recoveries and counts them.
    fn note_events(&mut self, k: u32, acq: &Acquisition, progress: &mut dyn Progress) {
        for event in &acq.events {
            if event.is_reboot() {
                self.summary.node_reboots += 1;
            }
            if matches!(event, NodeEvent::Retriggered { .. }) {
                self.summary.retriggers += 1;
            }
            progress.event(&CaptureEvent::Node {
                k,
                event: event.clone(),
            });
        }
    }

    /// The cost of the point's field measurement at `pose` with the nominal
    /// G (infinite when it cannot be computed).
    fn field_cost(&self, record: &CaptureRecord, pose: &localize::Pose) -> f64 {
        let Ok(po) = self.localizer.observations(record) else {
            return f64::INFINITY;
        };
        let problem = localize::solver::FitProblem {
            observations: &po.observations,
            moment_am2: self.localizer.moment_am2,
            sigma_a_per_m: self.localizer.sigma_a_per_m,
        };
        let c = localize::solver::cost(&problem, pose);
        if c.is_finite() { c } else { f64::INFINITY }
    }

    /// The prisms measured and the reference fitted; `early` is a round
    /// measured while the nodes acquired, aimed from the last reference.
    async fn reference(
        &mut self,
        k: u32,
        record: &CaptureRecord,
        early: Option<PrismRound>,
        progress: &mut dyn Progress,
    ) -> Result<Reference, CaptureError> {
        let (Some(geo), Some(params)) = (&self.inst.tachymeter, self.aim.clone()) else {
            return Err(CaptureError::Setup("no tachymeter".into()));
        };
        // Where the field says the TX is (nominal G: about half a metre).
        let size = Vector3::from(self.config.room.size_m);
        let coarse = self
            .localizer
            .locate(record, None)
            .ok()
            .filter(|row| row.pose.position_m.iter().all(|v| v.is_finite()))
            .map(|mut row| {
                // The TX is in the room, wherever a poor fit puts it.
                row.pose.position_m = row.pose.position_m.zip_map(&size, |p, s| p.clamp(0.0, s));
                row
            });
        let prior = match (self.last, &coarse) {
            (Some((r, t)), Some(c)) if (c.pose.position_m - t).norm() < 1.0 => Prior::Named(r, t),
            (_, Some(c)) => Prior::Coarse {
                position_m: c.pose.position_m,
                normal: c.pose.normal.into_inner(),
            },
            (Some((r, t)), None) => Prior::Named(r, t),
            (None, None) => Prior::Coarse {
                position_m: size / 2.0,
                normal: Vector3::z(),
            },
        };
        self.small_steps = matches!(prior, Prior::Named(..));
        // The early round was aimed from the last reference: it is this
        // point's first round exactly when the field agrees.
        let mut early = match early {
            Some(round) if self.small_steps => {
                self.summary.prisms_measured_early += 1;
                Some(round)
            }
            Some(_) => {
                self.summary.early_prisms_dropped += 1;
                None
            }
            None => None,
        };
        let label = geo.label().to_owned();
        let mut round = 0;
        let m = loop {
            let m = match early.take() {
                Some(m) => m?,
                None => prism_round(geo, params.clone(), prior).await?,
            };
            round += 1;
            match m {
                // A prism missed at every aim (a lock that failed where it
                // was, a reflection taken for it): the whole measurement is
                // taken again, nothing of the failed round kept.
                Err(e @ (AimError::NotFound { .. } | AimError::Degenerate { .. }))
                    if round < PRISM_ROUNDS =>
                {
                    self.summary.prism_rounds += 1;
                    progress.event(&CaptureEvent::PrismsMeasuredAgain {
                        k,
                        reason: match &e {
                            AimError::NotFound { reason, .. }
                            | AimError::Degenerate { reason, .. } => reason.clone(),
                            AimError::Device(d) => d.to_string(),
                        },
                    });
                }
                m => break m,
            }
        };
        let m = match m {
            Ok(m) => m,
            Err(AimError::NotFound { prism, reason }) => {
                return Err(CaptureError::PrismNotFound {
                    kind: self.kind,
                    k,
                    device: label,
                    prism,
                    reason,
                });
            }
            Err(AimError::Degenerate { prisms, reason }) => {
                return Err(CaptureError::BadPrisms {
                    kind: self.kind,
                    k,
                    device: label,
                    prisms,
                    reason,
                });
            }
            Err(AimError::Device(e)) => return Err(*e),
        };
        self.summary.prism_searches += m.searches;
        if m.third_from_two {
            self.summary.prisms_aimed_from_two += 1;
        }
        let mut m = m;
        let mut mirror_m = None;
        if let Some((mirror_prisms, mirror_fit)) = m.mirror.take() {
            // Unnamed prisms of a symmetric mount fit two ways, 2·0.08 m
            // apart along the TX axis with the normal flipped. The field
            // through the nominal G is a weak judge; the other labelling is
            // kept in the record (`prisms_mirror_m`) for the calibration,
            // whose G can tell them apart (see `calib::host::resolve_labels`).
            let score = |pose: &localize::Pose| self.field_cost(record, pose);
            if score(&mirror_fit.pose) < score(&m.fit.pose) {
                mirror_m = Some(m.prisms_m);
                m.prisms_m = mirror_prisms;
                m.fit = mirror_fit;
            } else {
                mirror_m = Some(mirror_prisms);
            }
        }
        self.pending_mirror = mirror_m.map(|p| p.map(Into::into));
        self.last = Some((m.fit.rotation, m.fit.pose.position_m));
        Ok(Reference {
            position_m: m.fit.pose.position_m.into(),
            elevation_rad: m.fit.pose.elevation_rad(),
            azimuth_rad: m.fit.pose.azimuth_rad(),
            prisms_m: m.prisms_m.map(Into::into),
        })
    }
}

/// One round of a point's prism measurement: a device error, or what the
/// aiming found.
type PrismRound = Result<Result<PrismMeasurement, AimError>, CaptureError>;

/// Measures the prisms once, aimed from `prior`.
async fn prism_round(
    geo: &Instrument<TachymeterDriver>,
    params: AimParams,
    prior: Prior,
) -> PrismRound {
    geo.run(move |g| match aim::measure_prisms(g, &params, &prior) {
        Ok(m) => Ok(Ok(m)),
        Err(AimError::Device(e)) => Err(*e),
        Err(other) => Ok(Err(other)),
    })
    .await
}

/// Errors that must stop a capture even where missing sensors are allowed:
/// the link to the gateway itself, or a replay that deviated.
fn is_fatal(e: &CaptureError) -> bool {
    use super::link::LinkFault;
    e.link_lost() || matches!(e, CaptureError::Transport(_) | CaptureError::Replay(_))
}
