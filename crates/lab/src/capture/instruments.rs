//! The four instruments of rig.toml's `[devices]`, each driver on its own
//! port worker thread (`drivers::port`), reached from async code. The same
//! code drives a real serial port, a pseudo-terminal of the virtual lab and
//! a replayed transcript: only the [`LinkMode`] differs.

use super::error::CaptureError;
use super::link::{LinkFault, LinkMode, PortSpec, Reconnecting, SharedReplay, open_link};
use crate::config::{CaptureConfig, DevicesConfig, PortConfig};
use drivers::geocom::{GeoCom, GeoComConfig};
use drivers::port::PortWorker;
use drivers::positioner::{Positioner, PositionerConfig};
use drivers::scpi::{TxBoard, TxBoardConfig};
use drivers::sensornet::{SensorNetConfig, SensorNetwork};
use drivers::transport::BoxTransport;
use std::sync::{Arc, Mutex};
use std::time::Duration;

pub type Gateway = SensorNetwork<BoxTransport>;
pub type Tx = TxBoard<BoxTransport>;
pub type TachymeterDriver = GeoCom<BoxTransport>;
pub type Stage = Positioner<BoxTransport>;

/// One instrument on its worker thread.
pub struct Instrument<D> {
    worker: PortWorker<Reconnecting<D>>,
    label: String,
    /// Reopenings of the port not yet told to the operator.
    reopened: Mutex<Vec<Duration>>,
}

impl<D> std::fmt::Debug for Instrument<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Instrument")
            .field("label", &self.label)
            .finish_non_exhaustive()
    }
}

impl<D: Send + 'static> Instrument<D> {
    /// `role (path)`, as in every message about it.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// Runs `f` on the driver on its thread, reopening the port if it
    /// vanished (see [`Reconnecting::run`]).
    pub async fn run<R, E>(
        &self,
        f: impl FnMut(&mut D) -> Result<R, E> + Send + 'static,
    ) -> Result<R, CaptureError>
    where
        R: Send + 'static,
        E: LinkFault + Into<CaptureError> + 'static,
    {
        let (r, reopened) = self
            .worker
            .call(move |dev| {
                let r = dev.run(f);
                (r, dev.take_reopened())
            })
            .await?;
        if !reopened.is_empty() {
            if let Ok(mut v) = self.reopened.lock() {
                v.extend(reopened);
            }
        }
        r
    }

    /// How long each reopening of the port took since the last call.
    pub fn take_reopened(&self) -> Vec<Duration> {
        self.reopened
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default()
    }

    /// How often the port was reopened.
    pub async fn reopens(&self) -> u32 {
        self.worker.call(|d| d.reopens()).await.unwrap_or(0)
    }

    fn shutdown(self) {
        // The driver (and its port) closes when its thread ends.
        let _ = self.worker.shutdown();
    }
}

impl Instrument<Tx> {
    /// Identifies the TX, clears its status, and drives the coil at
    /// `frequency_hz`: how a capture and a track start.
    pub async fn switch_on(&self, frequency_hz: f64) -> Result<(), CaptureError> {
        self.run(move |t| {
            t.identify()?;
            t.clear_status()?;
            t.set_frequency(frequency_hz)?;
            t.set_output(true)
        })
        .await
    }
}

/// The instruments of one session.
#[derive(Debug)]
pub struct Instruments {
    pub gateway: Instrument<Gateway>,
    pub tx: Instrument<Tx>,
    pub tachymeter: Option<Instrument<TachymeterDriver>>,
    pub positioner: Option<Instrument<Stage>>,
    replays: Arc<Mutex<Vec<SharedReplay>>>,
    mode: LinkMode,
}

fn spawn<D: Send + 'static>(
    role: &'static str,
    port: &PortConfig,
    settings: &CaptureConfig,
    mode: &LinkMode,
    replays: &Arc<Mutex<Vec<SharedReplay>>>,
    build: impl Fn(BoxTransport) -> D + Send + 'static,
) -> Result<Instrument<D>, CaptureError> {
    let spec = PortSpec {
        role,
        path: port.path.clone(),
        baud: port.baud,
        write_timeout: Duration::from_millis(settings.tx_timeout_ms.max(1)),
    };
    let label = spec.label();
    let mode = mode.clone();
    let replays = replays.clone();
    let open = Box::new(move |segment: u32| {
        let (mut t, replay) = open_link(&spec, &mode, segment)?;
        // Nothing is asked yet on a port just opened, so whatever waits in
        // its input answers a host before this one (a capture killed
        // between a query and its reply): it must not answer ours. A
        // replay has nothing to drop and records nothing for it.
        t.clear_input()?;
        if let Some(r) = replay {
            if let Ok(mut v) = replays.lock() {
                v.push(r);
            }
        }
        Ok(t)
    });
    let grace = Duration::from_secs_f64(settings.port_grace_s.max(0.0));
    let device = Reconnecting::new(label.clone(), open, Box::new(build), grace)?;
    let worker = PortWorker::spawn(role, device)?;
    Ok(Instrument {
        worker,
        label,
        reopened: Mutex::new(Vec::new()),
    })
}

impl Instruments {
    /// Opens every configured port (no grace at start: a port that is not
    /// there is an error the operator should see at once).
    pub fn open(
        devices: &DevicesConfig,
        settings: &CaptureConfig,
        mode: &LinkMode,
    ) -> Result<Self, CaptureError> {
        let replays = Arc::new(Mutex::new(Vec::new()));
        let net_cfg = SensorNetConfig {
            timeout: Duration::from_millis(settings.reply_timeout_ms),
            budget: Duration::from_millis(settings.radio_budget_ms),
            backoff: Duration::from_millis(settings.radio_backoff_ms),
            broadcast_repeats: settings.broadcast_repeats.max(1),
        };
        let gateway = spawn("gateway", &devices.gateway, settings, mode, &replays, {
            move |t| SensorNetwork::new(t, net_cfg.clone())
        })?;
        let tx_cfg = TxBoardConfig {
            timeout: Duration::from_millis(settings.tx_timeout_ms),
        };
        let tx = spawn("tx", &devices.tx, settings, mode, &replays, move |t| {
            TxBoard::new(t, tx_cfg.clone())
        })?;
        let geo_cfg = GeoComConfig {
            timeout: Duration::from_millis(settings.tachymeter_timeout_ms),
            motion_timeout: Duration::from_secs_f64(settings.motion_timeout_s),
        };
        let tachymeter = devices
            .tachymeter
            .as_ref()
            .map(|p| {
                spawn("tachymeter", p, settings, mode, &replays, move |t| {
                    GeoCom::new(t, geo_cfg.clone())
                })
            })
            .transpose()?;
        let pos_cfg = PositionerConfig {
            timeout: Duration::from_millis(settings.tx_timeout_ms),
            move_timeout: Duration::from_secs_f64(settings.move_timeout_s),
        };
        let positioner = devices
            .positioner
            .as_ref()
            .map(|p| {
                spawn("positioner", p, settings, mode, &replays, move |t| {
                    Positioner::new(t, pos_cfg.clone())
                })
            })
            .transpose()?;
        Ok(Instruments {
            gateway,
            tx,
            tachymeter,
            positioner,
            replays,
            mode: mode.clone(),
        })
    }

    pub fn mode(&self) -> &LinkMode {
        &self.mode
    }

    /// Whether the links are replayed (no wall-clock pauses are needed).
    pub fn is_replay(&self) -> bool {
        matches!(self.mode, LinkMode::Replay(_))
    }

    /// Closes every port. For a replay, checks that every recorded
    /// exchange was replayed: a session that stops early deviated too.
    pub fn close(self) -> Result<(), CaptureError> {
        let Instruments {
            gateway,
            tx,
            tachymeter,
            positioner,
            replays,
            ..
        } = self;
        gateway.shutdown();
        tx.shutdown();
        if let Some(t) = tachymeter {
            t.shutdown();
        }
        if let Some(p) = positioner {
            p.shutdown();
        }
        let replays = replays.lock().map(|v| v.clone()).unwrap_or_default();
        for r in replays {
            r.finish()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
