//! `rig devices`, `rig configure`, `rig capture-calibration` and
//! `rig capture-trajectory`: the instruments of rig.toml's `[devices]`.

use crate::inputs::read_config;
use anyhow::Result;
use calib::CalibrationFile;
use lab::capture::commands as instrument;
use lab::capture::progress;
use lab::capture::{CaptureError, CaptureRequest, LinkMode};
use localize::capture::CaptureKind;
use std::path::PathBuf;

/// `rig devices` and `rig configure`.
#[derive(Debug)]
pub struct DevicesRequest {
    pub config: PathBuf,
    pub link: LinkMode,
}

/// `rig capture-calibration` and `rig capture-trajectory`.
#[derive(Debug)]
pub struct CaptureCommandRequest {
    pub kind: CaptureKind,
    pub config: PathBuf,
    pub out: PathBuf,
    pub points: Option<u32>,
    pub resume: bool,
    pub no_tachymeter: bool,
    pub calibration: Option<PathBuf>,
    pub link: LinkMode,
}

pub(super) fn devices(a: &DevicesRequest) -> Result<()> {
    let config = read_config(&a.config)?;
    let report = instrument::devices_report(&config, &a.link)?;
    print!("{report}");
    anyhow::ensure!(
        report.all_answered(),
        "not every device in {} answered",
        a.config.display()
    );
    Ok(())
}

pub(super) fn configure(a: &DevicesRequest) -> Result<()> {
    let config = read_config(&a.config)?;
    let nodes = instrument::configure(&config, &a.link)?;
    for n in &nodes {
        println!(
            "node {:>3}: MUX threshold {}, DFT length {}, path mode {} (read back)",
            n.address,
            n.mux_threshold,
            n.dft_length,
            n.path_mode.as_str()
        );
    }
    Ok(())
}

pub(super) fn capture(a: &CaptureCommandRequest) -> Result<()> {
    let mut config = read_config(&a.config)?;
    if a.no_tachymeter {
        // The instruments the capture opens are those [devices] names.
        if let Some(d) = config.devices.as_mut() {
            d.tachymeter = None;
        }
    }
    let req = CaptureRequest {
        kind: a.kind,
        out: a.out.clone(),
        points: a.points,
        resume: a.resume,
        calibration: a
            .calibration
            .as_deref()
            .map(|path| {
                crate::inputs::read_calibration(
                    path,
                    &config,
                    &a.config,
                    CalibrationFile::read_without_covariances,
                )
            })
            .transpose()?,
    };
    let mut bar = progress::for_stderr();
    let existed = a.out.exists();
    let s = instrument::run_capture(&config, &a.link, &req, bar.as_mut()).map_err(|e| {
        // The hint only where it is true: a file this capture wrote, or
        // one it was resuming, is what --resume continues.
        let resumable =
            a.out.exists() && (a.resume || !existed) && !matches!(e, CaptureError::Resume { .. });
        let context = if resumable {
            format!("capture {} stopped; --resume continues it", a.out.display())
        } else {
            format!("capture {} did not start", a.out.display())
        };
        anyhow::Error::new(e).context(context)
    })?;
    println!(
        "{} points in {} ({} taken now in {:.1} s, {:.2} points/s); recoveries: {} node reboots, {} re-triggers, {} prism searches ({} third prisms aimed from two, {} measured again), {} TX restarts, {} port reopens; {} points marked with missing sensors",
        s.points,
        a.out.display(),
        s.written,
        s.elapsed_s,
        s.points_per_second(),
        s.node_reboots,
        s.retriggers,
        s.prism_searches,
        s.prisms_aimed_from_two,
        s.prism_rounds,
        s.tx_recoveries,
        s.port_reopens,
        s.marked_missing
    );
    let t = s.link_total();
    println!(
        "radio link: {} frames sent, {} retries, {} requests lost, {:.1} % of frames answered",
        t.frames_sent,
        t.retries,
        t.lost,
        100.0 * t.success_rate()
    );
    print!("{}", s.link_report());
    Ok(())
}
