//! The instrument subcommands as library functions (the binary and the
//! hardware-in-the-loop tests call the same ones): `rig devices`,
//! `rig configure` and `rig capture-calibration` / `capture-trajectory`.

use super::error::CaptureError;
use super::instruments::Instruments;
use super::link::LinkMode;
use super::nodes::{self, NodeReport, WireSettings};
use super::progress::Progress;
use super::session::{self, CaptureRequest, CaptureSummary};
use crate::config::{DevicesConfig, RigConfig};
use drivers::geocom::SwVersion;
use drivers::positioner::Plan;
use drivers::scpi::Identity;
use std::fmt::Write as _;

/// A runtime for the async orchestration; the ports have their own threads.
pub(crate) fn runtime() -> Result<tokio::runtime::Runtime, CaptureError> {
    tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
        .map_err(|source| CaptureError::Io {
            path: "tokio runtime".into(),
            source,
        })
}

fn devices(config: &RigConfig) -> Result<&DevicesConfig, CaptureError> {
    config.devices.as_ref().ok_or_else(|| {
        CaptureError::Setup(
            "rig.toml has no [devices] table naming the instruments' serial ports".into(),
        )
    })
}

/// Opens the instruments, runs `f` and closes them again (checking, for a
/// replay, that the whole recorded session was used).
pub(crate) fn with_instruments<R>(
    config: &RigConfig,
    mode: &LinkMode,
    f: impl AsyncFnOnce(&Instruments) -> Result<R, CaptureError>,
) -> Result<R, CaptureError> {
    let rt = runtime()?;
    let inst = Instruments::open(devices(config)?, &config.capture_settings(), mode)?;
    let r = rt.block_on(f(&inst));
    let closed = inst.close();
    let r = r?;
    closed?;
    Ok(r)
}

/// The tachymeter's name, serial number and firmware, or why not.
pub type TachymeterIdentity = Result<(String, i64, SwVersion), String>;
/// The positioner's identity and plan sizes (CAL, TRAJ), or why not.
pub type PositionerIdentity = Result<(Identity, u32, u32), String>;

/// What `rig devices` found.
#[derive(Debug, Clone)]
pub struct DevicesReport {
    pub gateway: String,
    /// Per configured address: what it said, or why it did not.
    pub nodes: Vec<(u8, Result<NodeReport, String>)>,
    pub tx: (String, Result<Identity, String>),
    pub tachymeter: Option<(String, TachymeterIdentity)>,
    pub positioner: Option<(String, PositionerIdentity)>,
}

impl std::fmt::Display for DevicesReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut s = String::new();
        let _ = writeln!(s, "{}:", self.gateway);
        for (a, r) in &self.nodes {
            match r {
                Ok(n) => {
                    let _ = writeln!(
                        s,
                        "  node {a:>3}: firmware {:?}, up {:.1} s, last point {}, MUX threshold {}, DFT length {}, path mode {}",
                        n.identity.firmware,
                        f64::from(n.status.uptime_ms) / 1e3,
                        n.status
                            .last_point
                            .map_or_else(|| "none".to_owned(), |p| p.to_string()),
                        n.mux_threshold,
                        n.dft_length,
                        n.path_mode.as_str()
                    );
                }
                Err(e) => {
                    let _ = writeln!(s, "  node {a:>3}: no answer: {e}");
                }
            }
        }
        let (label, id) = &self.tx;
        match id {
            Ok(i) => {
                let _ = writeln!(
                    s,
                    "{label}: {} {}, serial {}, firmware {}",
                    i.manufacturer, i.model, i.serial, i.firmware
                );
            }
            Err(e) => {
                let _ = writeln!(s, "{label}: {e}");
            }
        }
        if let Some((label, t)) = &self.tachymeter {
            match t {
                Ok((name, serial, v)) => {
                    let _ = writeln!(
                        s,
                        "{label}: {name}, serial {serial}, firmware {}.{}.{}",
                        v.release, v.version, v.subversion
                    );
                }
                Err(e) => {
                    let _ = writeln!(s, "{label}: {e}");
                }
            }
        }
        if let Some((label, p)) = &self.positioner {
            match p {
                Ok((i, cal, traj)) => {
                    let _ = writeln!(
                        s,
                        "{label}: {} {}, plans CAL {cal} poses, TRAJ {traj} poses",
                        i.manufacturer, i.model
                    );
                }
                Err(e) => {
                    let _ = writeln!(s, "{label}: {e}");
                }
            }
        }
        f.write_str(&s)
    }
}

impl DevicesReport {
    /// Every configured device answered.
    pub fn all_answered(&self) -> bool {
        self.nodes.iter().all(|(_, r)| r.is_ok())
            && self.tx.1.is_ok()
            && self.tachymeter.as_ref().is_none_or(|t| t.1.is_ok())
            && self.positioner.as_ref().is_none_or(|p| p.1.is_ok())
    }
}

/// Asks every configured device who it is and, for the nodes, their
/// settings. A device that does not answer is reported, not an error.
pub fn devices_report(config: &RigConfig, mode: &LinkMode) -> Result<DevicesReport, CaptureError> {
    let addresses: Vec<u8> = config.sensors.iter().map(|s| s.address).collect();
    with_instruments(config, mode, async move |inst| {
        let nodes = inst
            .gateway
            .run(move |net| {
                Ok::<_, CaptureError>(
                    addresses
                        .iter()
                        .map(|&a| (a, nodes::describe(net, a).map_err(|e| e.to_string())))
                        .collect::<Vec<_>>(),
                )
            })
            .await?;
        let tx = inst
            .tx
            .run(|t| Ok::<_, CaptureError>(t.identify().map_err(|e| e.to_string())));
        let tx = (inst.tx.label().to_owned(), tx.await?);
        let tachymeter = match &inst.tachymeter {
            Some(g) => {
                let r = g
                    .run(|g| {
                        let r = (|| {
                            Ok::<_, drivers::geocom::GeoComError>((
                                g.instrument_name()?,
                                g.instrument_no()?,
                                g.sw_version()?,
                            ))
                        })();
                        Ok::<_, CaptureError>(r.map_err(|e| e.to_string()))
                    })
                    .await?;
                Some((g.label().to_owned(), r))
            }
            None => None,
        };
        let positioner = match &inst.positioner {
            Some(p) => {
                let r = p
                    .run(|p| {
                        let r = (|| {
                            Ok::<_, drivers::positioner::PositionerError>((
                                p.identify()?,
                                p.plan_count(Plan::Calibration)?,
                                p.plan_count(Plan::Trajectory)?,
                            ))
                        })();
                        Ok::<_, CaptureError>(r.map_err(|e| e.to_string()))
                    })
                    .await?;
                Some((p.label().to_owned(), r))
            }
            None => None,
        };
        Ok(DevicesReport {
            gateway: inst.gateway.label().to_owned(),
            nodes,
            tx,
            tachymeter,
            positioner,
        })
    })
}

/// Pushes rig.toml's node settings to every node and reads them back; the
/// first node that does not take them is an error naming its address.
pub fn configure(config: &RigConfig, mode: &LinkMode) -> Result<Vec<NodeReport>, CaptureError> {
    let addresses: Vec<u8> = config.sensors.iter().map(|s| s.address).collect();
    let settings = WireSettings::from_config(config)?;
    with_instruments(config, mode, async move |inst| {
        inst.gateway
            .run(move |net| {
                let mut out = Vec::new();
                for &a in &addresses {
                    nodes::apply_settings(net, a, &settings)?;
                    out.push(nodes::describe(net, a)?);
                }
                Ok::<_, CaptureError>(out)
            })
            .await
    })
}

/// Takes a capture through the instruments.
pub fn run_capture(
    config: &RigConfig,
    mode: &LinkMode,
    req: &CaptureRequest,
    progress: &mut dyn Progress,
) -> Result<CaptureSummary, CaptureError> {
    with_instruments(config, mode, async |inst| {
        session::capture(config, inst, req, progress).await
    })
}
