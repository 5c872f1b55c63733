//! The sensor network's share of a point: settings pushed and read back,
//! reboot detection, the broadcast trigger and the reading of every node's
//! result, as blocking functions over a [`SensorNetwork`] that run on the
//! gateway's worker thread.
//!
//! Every value returned comes from a reply that passed the CRC, came from
//! the node asked, carries the sequence number of the request and the point
//! asked for (the driver checks all four). A node that does not deliver is
//! reported as missing with the reason, never filled in.

use super::error::CaptureError;
use super::link::LinkFault;
use crate::config::RigConfig;
use drivers::sensornet::{
    DftLength, Identity, NodeErrorCode, PathMode, PointResult, ResultPoll, SensorNetError,
    SensorNetwork, Status,
};
use drivers::transport::Transport;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// The node settings of rig.toml, as the wire carries them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WireSettings {
    pub mux_threshold: f32,
    pub dft_length: DftLength,
    pub path_mode: PathMode,
}

impl WireSettings {
    pub fn from_config(config: &RigConfig) -> Result<Self, CaptureError> {
        let dft_length = DftLength::from_samples(config.node.dft_length).ok_or_else(|| {
            CaptureError::Setup(format!(
                "node.dft_length {} is not a length the nodes support",
                config.node.dft_length
            ))
        })?;
        Ok(WireSettings {
            mux_threshold: config.node.mux_threshold as f32,
            dft_length,
            path_mode: config.node.path_mode,
        })
    }
}

/// What `rig devices` reports of a node.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeReport {
    pub address: u8,
    pub identity: Identity,
    pub status: Status,
    pub mux_threshold: f32,
    pub dft_length: DftLength,
    pub path_mode: PathMode,
}

/// Identity, status and settings of one node.
pub(crate) fn describe<T: Transport>(
    net: &mut SensorNetwork<T>,
    address: u8,
) -> Result<NodeReport, SensorNetError> {
    Ok(NodeReport {
        address,
        identity: net.identify(address)?,
        status: net.status(address)?,
        mux_threshold: net.mux_threshold(address)?,
        dft_length: net.dft_length(address)?,
        path_mode: net.path_mode(address)?,
    })
}

/// How often a node's set-up (identify, settings, status) is tried when it
/// does not answer within the radio budget.
const SETUP_ROUNDS: u32 = 3;

/// A node's set-up: identity, settings pushed and read back, status. A node
/// that stays silent through one request's budget on a poor link is asked
/// again: nothing is measured yet, and stopping here costs a whole session.
pub(crate) fn set_up_node<T: Transport>(
    net: &mut SensorNetwork<T>,
    address: u8,
    s: &WireSettings,
) -> Result<NodeHealth, CaptureError> {
    let mut round = 0;
    loop {
        round += 1;
        let r = net
            .identify(address)
            .map_err(CaptureError::from)
            .and_then(|_| apply_settings(net, address, s))
            .and_then(|()| Ok(net.status(address)?));
        match r {
            Err(CaptureError::SensorNet(SensorNetError::NoReply { .. }))
                if round < SETUP_ROUNDS => {}
            r => {
                return r.map(|st| NodeHealth {
                    uptime_ms: Some(st.uptime_ms),
                    reboots: 0,
                });
            }
        }
    }
}

/// Pushes the settings to a node and reads each one back; any difference
/// is an error naming the address.
pub(crate) fn apply_settings<T: Transport>(
    net: &mut SensorNetwork<T>,
    address: u8,
    s: &WireSettings,
) -> Result<(), CaptureError> {
    let device = net.transport().name().to_owned();
    let mismatch = |setting, wanted: String, got: String| CaptureError::SettingMismatch {
        device: device.clone(),
        address,
        setting,
        wanted,
        got,
    };
    net.set_dft_length(address, s.dft_length)?;
    net.set_mux_threshold(address, s.mux_threshold)?;
    net.set_path_mode(address, s.path_mode)?;
    // Read back with the getters: the value the node reports now, not the
    // echo of the setter, is what it will measure with.
    let d = net.dft_length(address)?;
    if d != s.dft_length {
        return Err(mismatch(
            "DFT length",
            s.dft_length.to_string(),
            d.to_string(),
        ));
    }
    let m = net.mux_threshold(address)?;
    // f32 on the wire both ways; allow for a node that rounds to its DAC.
    if (m - s.mux_threshold).abs() > 1e-4 {
        return Err(mismatch(
            "MUX threshold",
            s.mux_threshold.to_string(),
            m.to_string(),
        ));
    }
    let p = net.path_mode(address)?;
    if p != s.path_mode {
        return Err(mismatch(
            "path mode",
            s.path_mode.as_str().into(),
            p.as_str().into(),
        ));
    }
    Ok(())
}

/// What the host knows of a node's health across points.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NodeHealth {
    /// The latest uptime read; a smaller one later means a reboot.
    pub uptime_ms: Option<u32>,
    pub reboots: u32,
}

/// How one point is acquired.
#[derive(Debug, Clone)]
pub struct AcquireParams {
    pub addresses: Vec<u8>,
    /// The point number sent in the trigger and asked for in the reads.
    pub trigger: u32,
    pub settings: WireSettings,
    /// How long an acquisition takes (trial and measurement), waited once
    /// after the trigger before the first read.
    pub acquisition: Duration,
    pub polls: u32,
    pub poll_interval: Duration,
    pub rounds: u32,
    pub check_status: bool,
    /// Make every node sample the point again (a unicast trigger of a point
    /// a node has finished re-samples it), e.g. after the TX tripped during
    /// the first acquisition. Otherwise one broadcast, which a node that
    /// already holds the point ignores.
    pub resample: bool,
}

/// A recovery of the sensor network worth telling the operator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NodeEvent {
    /// Its uptime went back before the trigger: rebooted since the last
    /// point; its settings were applied again.
    Rebooted { address: u8 },
    /// Rebooted between the trigger and its read; settings applied again.
    RebootedDuring { address: u8, point: u32 },
    /// Its result came with another DFT length than rig.toml's (it lost its
    /// settings); the result was dropped and the settings applied again.
    SettingsLost { address: u8, dft_length: DftLength },
    /// It had not sampled the point (missed the broadcast): triggered alone.
    Retriggered { address: u8, point: u32 },
}

impl NodeEvent {
    /// Whether it tells of a reboot the host saw (by the uptime).
    pub fn is_reboot(&self) -> bool {
        matches!(
            self,
            NodeEvent::Rebooted { .. } | NodeEvent::RebootedDuring { .. }
        )
    }
}

impl std::fmt::Display for NodeEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NodeEvent::Rebooted { address } => {
                write!(
                    f,
                    "node {address} had rebooted; its settings were applied again"
                )
            }
            NodeEvent::RebootedDuring { address, point } => write!(
                f,
                "node {address} rebooted during point {point}; settings applied again"
            ),
            NodeEvent::SettingsLost {
                address,
                dft_length,
            } => write!(
                f,
                "node {address} measured with DFT length {dft_length}; settings applied again"
            ),
            NodeEvent::Retriggered { address, point } => write!(
                f,
                "node {address} missed the trigger of point {point}; triggered alone"
            ),
        }
    }
}

/// What the host knows of when a node started sampling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TriggerTime {
    /// The broadcast it heard was handed to the gateway then (sent once:
    /// with repeats, which copy a node heard is unknown).
    Broadcast(Instant),
    /// Its own trigger was handed to the gateway at `sent` (the first
    /// attempt) and acknowledged at `acked`: the node sampled when the last
    /// attempt reached it, one turnaround and one reply before `acked`.
    Acknowledged { sent: Instant, acked: Instant },
}

/// The sensor network's result of one point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Acquisition {
    pub results: BTreeMap<u8, PointResult>,
    /// Nodes without a result, with the last reason.
    pub missing: BTreeMap<u8, String>,
    /// Recoveries worth telling the operator (reboots, re-triggers).
    pub events: Vec<NodeEvent>,
    /// When the trigger each result comes from left or was acknowledged,
    /// for a tracker that takes each node at its own time.
    pub triggered_at: BTreeMap<u8, TriggerTime>,
    /// When each result arrived.
    pub replied_at: BTreeMap<u8, Instant>,
}

/// Reads a node's status and re-applies the settings if it rebooted.
/// Returns whether it did.
pub(crate) fn check_reboot<T: Transport>(
    net: &mut SensorNetwork<T>,
    address: u8,
    settings: &WireSettings,
    health: &mut NodeHealth,
) -> Result<bool, CaptureError> {
    let status = net.status(address)?;
    let rebooted = health.uptime_ms.is_some_and(|u| status.uptime_ms < u);
    if rebooted {
        apply_settings(net, address, settings)?;
        health.reboots += 1;
        // The settle reads above took time; read the new uptime again so
        // the next comparison starts from after the re-apply.
        health.uptime_ms = Some(net.status(address)?.uptime_ms);
    } else {
        health.uptime_ms = Some(status.uptime_ms);
    }
    Ok(rebooted)
}

/// Errors that say nothing about the node but about the link to the
/// gateway (closed port, replay deviation): they end the point at once.
fn is_link_error(e: &CaptureError) -> bool {
    e.link_lost()
        || matches!(
            e,
            CaptureError::SensorNet(SensorNetError::Transport(_)) | CaptureError::Transport(_)
        )
}

/// Triggers every node for `p.trigger` and reads every result, re-reading
/// and re-triggering the missing ones for `p.rounds` rounds.
pub fn acquire<T: Transport>(
    net: &mut SensorNetwork<T>,
    p: &AcquireParams,
    health: &mut BTreeMap<u8, NodeHealth>,
) -> Result<Acquisition, CaptureError> {
    let mut out = Acquisition::default();
    let mut pending: Vec<u8> = p.addresses.clone();
    if p.check_status {
        for &a in &pending {
            match check_reboot(net, a, &p.settings, health.entry(a).or_default()) {
                Ok(true) => out.events.push(NodeEvent::Rebooted { address: a }),
                Ok(false) => {}
                Err(e) if is_link_error(&e) => return Err(e),
                // A node that does not answer now may still deliver below;
                // if it does not, it is missing with the reason of then.
                Err(_) => {}
            }
        }
    }
    let first = u32::from(p.resample);
    if !p.resample {
        let sent = Instant::now();
        net.trigger_all(p.trigger)?;
        out.triggered_at = pending
            .iter()
            .map(|&a| (a, TriggerTime::Broadcast(sent)))
            .collect();
        std::thread::sleep(p.acquisition);
    }
    for round in first..first + p.rounds.max(1) {
        let mut still = Vec::new();
        for &a in &pending {
            if round > 0 {
                // A node that missed every broadcast is triggered alone (a
                // node that has the point samples it again, at the same pose:
                // a new measurement, never a copy).
                let sent = Instant::now();
                if let Err(e) = net.trigger_node(a, p.trigger) {
                    let e = CaptureError::from(e);
                    if is_link_error(&e) {
                        return Err(e);
                    }
                    out.missing.insert(a, e.to_string());
                    still.push(a);
                    continue;
                }
                let acked = Instant::now();
                out.triggered_at
                    .insert(a, TriggerTime::Acknowledged { sent, acked });
                std::thread::sleep(p.acquisition);
            }
            let health = health.entry(a).or_default();
            match read_node(net, a, p, health, &mut out.events, &mut out.triggered_at)? {
                Ok(r) => {
                    out.replied_at.insert(a, Instant::now());
                    out.missing.remove(&a);
                    out.results.insert(a, r);
                }
                Err(reason) => {
                    out.missing.insert(a, reason);
                    still.push(a);
                }
            }
        }
        pending = still;
        if pending.is_empty() {
            break;
        }
    }
    Ok(out)
}

/// Polls one node's result until it is ready (a bounded count of polls).
/// `Ok(Err(reason))` when the node did not deliver.
fn read_node<T: Transport>(
    net: &mut SensorNetwork<T>,
    address: u8,
    p: &AcquireParams,
    health: &mut NodeHealth,
    events: &mut Vec<NodeEvent>,
    triggered_at: &mut BTreeMap<u8, TriggerTime>,
) -> Result<Result<PointResult, String>, CaptureError> {
    let mut polls = 0u32;
    let mut retriggers = 0u32;
    loop {
        let reply = net.read_result(address, p.trigger);
        match reply {
            Ok(ResultPoll::Ready(r)) => {
                if r.dft_length != p.settings.dft_length {
                    // Measured with other settings than rig.toml's: the node
                    // lost them (a reboot between status and trigger). Not a
                    // value to keep; put the settings back.
                    let got = r.dft_length;
                    apply_settings(net, address, &p.settings)?;
                    events.push(NodeEvent::SettingsLost {
                        address,
                        dft_length: got,
                    });
                    return Ok(Err(format!(
                        "measured point {} with DFT length {got} instead of {} (settings lost)",
                        p.trigger, p.settings.dft_length
                    )));
                }
                return Ok(Ok(r));
            }
            Ok(ResultPoll::NotReady)
            | Err(SensorNetError::Node {
                code: NodeErrorCode::Busy,
                ..
            }) => {
                polls += 1;
                if polls >= p.polls {
                    return Ok(Err(format!(
                        "point {} still not ready after {polls} polls",
                        p.trigger
                    )));
                }
                std::thread::sleep(p.poll_interval);
            }
            Err(SensorNetError::Node {
                code: NodeErrorCode::NeverSampled,
                ..
            }) => {
                if retriggers >= 2 {
                    return Ok(Err(format!(
                        "never sampled point {} after {retriggers} unicast triggers",
                        p.trigger
                    )));
                }
                retriggers += 1;
                // Missed the broadcast, or rebooted since (then its settings
                // are defaults and must be put back before it samples).
                match check_reboot(net, address, &p.settings, health) {
                    Ok(true) => events.push(NodeEvent::RebootedDuring {
                        address,
                        point: p.trigger,
                    }),
                    Ok(false) => {}
                    Err(e) if is_link_error(&e) => return Err(e),
                    Err(e) => return Ok(Err(e.to_string())),
                }
                let sent = Instant::now();
                if let Err(e) = net.trigger_node(address, p.trigger) {
                    let e = CaptureError::from(e);
                    if is_link_error(&e) {
                        return Err(e);
                    }
                    return Ok(Err(e.to_string()));
                }
                let acked = Instant::now();
                triggered_at.insert(address, TriggerTime::Acknowledged { sent, acked });
                events.push(NodeEvent::Retriggered {
                    address,
                    point: p.trigger,
                });
                std::thread::sleep(p.acquisition);
            }
            Err(e) => {
                let e = CaptureError::from(e);
                if is_link_error(&e) {
                    return Err(e);
                }
                return Ok(Err(e.to_string()));
            }
        }
    }
}
