//! `rig sim serve`: the virtual lab's instruments on pseudo-terminals
//! (`fixtures::serve`), with a rig.toml beside them that names the ports, so
//! that every instrument command runs against it exactly as against the lab.

use crate::sim::with_comment;
use anyhow::{Context, Result};
use fixtures::scenario::Scenario;
use fixtures::serve::{DevicePorts, ServeOptions, VirtualLabServer};
use lab::config::{DevicesConfig, PortConfig, RigConfig};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

/// The host's configuration for a served lab: what a person in the lab
/// would know (nominal electronics) plus `[devices]` naming the ports.
pub fn rig_config(scenario: &Scenario, ports: &DevicePorts) -> RigConfig {
    let mut config = crate::sim::host_config(&scenario.host_view());
    let port = |path: &Path| PortConfig {
        path: path.to_owned(),
        baud: ports.baud,
    };
    config.devices = Some(DevicesConfig {
        gateway: port(&ports.gateway),
        tx: port(&ports.tx),
        tachymeter: Some(port(&ports.tachymeter)),
        positioner: Some(port(&ports.positioner)),
    });
    config
}

/// A running virtual lab and the rig.toml written for it.
#[derive(Debug)]
pub struct ServedLab {
    pub server: VirtualLabServer,
    pub config_path: PathBuf,
    pub config: RigConfig,
}

/// Starts the virtual lab serving `scenario` and writes `out/rig.toml`.
pub fn start(scenario: &Scenario, out: &Path, options: ServeOptions) -> Result<ServedLab> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let server = VirtualLabServer::start(scenario, out, options)
        .with_context(|| format!("cannot serve scenario {}", scenario.name()))?;
    let config = rig_config(scenario, server.ports());
    let config_path = out.join("rig.toml");
    // The file's ports are relative to its folder, as it is read.
    let mut written = config.clone();
    if let Some(devices) = written.devices.as_mut() {
        for port in devices.ports_mut() {
            if let Ok(relative) = port.path.strip_prefix(out) {
                port.path = relative.to_owned();
            } else if let Ok(absolute) = std::path::absolute(&port.path) {
                port.path = absolute;
            }
        }
    }
    std::fs::write(
        &config_path,
        with_comment(&written.to_toml(), scenario.name()),
    )
    .with_context(|| format!("cannot write {}", config_path.display()))?;
    crate::oracle::write_true_calibration(scenario, out)?;
    Ok(ServedLab {
        server,
        config_path,
        config,
    })
}

/// Waits for SIGINT, SIGTERM or, with `stop_at_eof`, the end of stdin (a
/// parent that goes away closes its pipe). A server started in the
/// background reads /dev/null, whose end is immediate: that alone must not
/// stop it.
async fn stopped(stop_at_eof: bool) -> Result<&'static str> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("cannot watch SIGTERM")?;
    let mut int = signal(SignalKind::interrupt()).context("cannot watch SIGINT")?;
    let stdin_eof = async {
        if !stop_at_eof || std::io::stdin().is_terminal() {
            std::future::pending::<()>().await;
        }
        // Reading stdin blocks; a thread of its own reports its end.
        let _ = tokio::task::spawn_blocking(|| {
            let mut sink = Vec::new();
            let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut sink);
        })
        .await;
    };
    Ok(tokio::select! {
        _ = term.recv() => "SIGTERM",
        _ = int.recv() => "SIGINT",
        () = stdin_eof => "end of standard input",
    })
}

/// `rig sim serve`.
#[derive(Debug)]
pub struct ServeRequest {
    pub scenario: PathBuf,
    /// Folder for rig.toml and the truth files.
    pub out: PathBuf,
    /// Time scale: 1 real time, 0 as fast as possible.
    pub speed: f64,
    pub seed: Option<u64>,
    pub noise_free: bool,
    /// Also stop when standard input ends.
    pub stop_at_eof: bool,
}

pub fn serve(a: &ServeRequest) -> Result<()> {
    let scenario = Scenario::load(&a.scenario)?;
    let seed = a.seed.unwrap_or(scenario.seed());
    let mut options = ServeOptions::new(seed);
    options.speed = a.speed;
    options.noise_free = a.noise_free;
    options.faults = scenario.faults();
    options.motion = ServeOptions::motion_of(&scenario)?;
    let moving = options.motion.as_ref().map(|w| w.duration_s());
    let lab = start(&scenario, &a.out, options)?;
    let p = lab.server.ports();
    println!(
        "serving scenario {} (noise seed {seed}, speed {})",
        scenario.name(),
        a.speed
    );
    println!("gateway    {} ({} Bd)", p.gateway.display(), p.baud);
    println!("tx         {}", p.tx.display());
    println!("tachymeter {}", p.tachymeter.display());
    println!("positioner {}", p.positioner.display());
    if let Some(d) = moving {
        println!(
            "the TX walks its [motion] ({d:.1} s at speed 1) from the first trigger; truth in {}",
            a.out.join(fixtures::serve::MOVING_TRUTH_FILE).display()
        );
    }
    let stop = if a.stop_at_eof {
        "Ctrl-C, SIGTERM or the end of standard input"
    } else {
        "Ctrl-C or SIGTERM"
    };
    println!("wrote {}; stop with {stop}", lab.config_path.display());
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    let why = rt.block_on(stopped(a.stop_at_eof))?;
    // The blocking stdin reader may still be parked; do not wait for it.
    rt.shutdown_background();
    let stats = lab
        .server
        .stop()
        .context("the virtual lab did not stop cleanly")?;
    println!(
        "stopped ({why}): {} triggers, {} results, {} moves, {} truth points",
        stats.triggers, stats.results_served, stats.moves, stats.truth_points
    );
    Ok(())
}
