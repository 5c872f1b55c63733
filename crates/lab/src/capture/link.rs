//! Links to the instruments: how a port is opened (a serial port by path,
//! optionally recorded into a transcript, or a transcript replayed), and a
//! [`Reconnecting`] that owns one driver on its port's worker thread and reopens
//! the port when it vanishes and comes back within the grace time.
//!
//! The capture code never knows which kind of link it drives: a real USB
//! adapter, a pseudo-terminal of the virtual lab and a replayed session all
//! arrive as a [`BoxTransport`].

use super::error::CaptureError;
use drivers::geocom::GeoComError;
use drivers::line::LineError;
use drivers::positioner::PositionerError;
use drivers::scpi::TxBoardError;
use drivers::sensornet::SensorNetError;
use drivers::transport::{
    BoxTransport, Recorder, Replay, ReplayError, SerialTransport, Transport, TransportError,
};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Connects to an instrument in this process by its role (`gateway`,
/// `tx`, …): `None` while it is not there (a port pulled out), which a
/// reopen waits out like a serial port's absent path.
#[derive(Clone)]
pub struct Connector(Arc<ConnectFn>);

type ConnectFn = dyn Fn(&str) -> Option<BoxTransport> + Send + Sync;

impl Connector {
    pub fn new(connect: impl Fn(&str) -> Option<BoxTransport> + Send + Sync + 'static) -> Self {
        Connector(Arc::new(connect))
    }
}

impl std::fmt::Debug for Connector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Connector")
    }
}

/// Two connectors are the same when they are one (a closure has no value
/// to compare).
impl PartialEq for Connector {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

impl Eq for Connector {}

/// How the instruments' ports are reached.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkMode {
    /// The serial ports named in `[devices]`.
    Serial,
    /// The serial ports, each one's traffic written to `DIR/<role>.jsonl`
    /// (after a reopen, `DIR/<role>.<n>.jsonl`).
    Record(PathBuf),
    /// No ports: `DIR/<role>.jsonl` played back, failing at the first byte
    /// the rig sends that the recorded session did not.
    Replay(PathBuf),
    /// No ports: links made in this process (the virtual lab's emulators
    /// over in-memory pipes, `fixtures::serve::InProcessPorts`), for tests
    /// of the capture's recovery that need no pseudo-terminals.
    InProcess(Connector),
}

/// The transcript file of a role's `segment`-th connection.
pub(crate) fn transcript_path(dir: &Path, role: &str, segment: u32) -> PathBuf {
    if segment == 0 {
        dir.join(format!("{role}.jsonl"))
    } else {
        dir.join(format!("{role}.{segment}.jsonl"))
    }
}

/// A [`Replay`] shared between its driver and the code that checks, at the
/// end, that the whole recorded session was played.
#[derive(Debug, Clone)]
pub struct SharedReplay {
    name: String,
    inner: Arc<Mutex<Replay>>,
}

impl SharedReplay {
    pub fn open(path: &Path) -> Result<Self, ReplayError> {
        let replay = Replay::open(path)?;
        Ok(SharedReplay {
            name: replay.name().to_owned(),
            inner: Arc::new(Mutex::new(replay)),
        })
    }

    /// Fails if records of the session were not replayed.
    pub fn finish(&self) -> Result<(), ReplayError> {
        match self.inner.lock() {
            Ok(r) => r.finish(),
            Err(poisoned) => poisoned.into_inner().finish(),
        }
    }

    fn with<R>(&self, f: impl FnOnce(&mut Replay) -> R) -> R {
        match self.inner.lock() {
            Ok(mut r) => f(&mut r),
            Err(poisoned) => f(&mut poisoned.into_inner()),
        }
    }
}

impl Transport for SharedReplay {
    fn name(&self) -> &str {
        &self.name
    }
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.with(|r| r.write_all(bytes))
    }
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        self.with(|r| r.read(buf, timeout))
    }
    fn clear_input(&mut self) -> Result<(), TransportError> {
        self.with(|r| r.clear_input())
    }
}

/// Where one instrument is plugged in.
#[derive(Debug, Clone, PartialEq)]
pub struct PortSpec {
    /// `gateway`, `tx`, `tachymeter` or `positioner`: names the device in
    /// messages and its transcript file.
    pub role: &'static str,
    pub path: PathBuf,
    pub baud: u32,
    /// Bounds a write to a device that stopped reading.
    pub write_timeout: Duration,
}

impl PortSpec {
    /// `role (path)`, the name the serial transport gives itself.
    pub fn label(&self) -> String {
        format!("{} ({})", self.role, self.path.display())
    }
}

/// Opens the `segment`-th connection of a port.
pub(crate) fn open_link(
    spec: &PortSpec,
    mode: &LinkMode,
    segment: u32,
) -> Result<(BoxTransport, Option<SharedReplay>), CaptureError> {
    let serial = || {
        SerialTransport::open(
            spec.role,
            &spec.path.to_string_lossy(),
            spec.baud,
            spec.write_timeout,
        )
    };
    match mode {
        LinkMode::Serial => Ok((Box::new(serial()?), None)),
        LinkMode::Record(dir) => {
            std::fs::create_dir_all(dir).map_err(|source| CaptureError::Io {
                path: dir.clone(),
                source,
            })?;
            let port = serial()?;
            let rec = Recorder::create(port, &transcript_path(dir, spec.role, segment))?;
            Ok((Box::new(rec), None))
        }
        LinkMode::Replay(dir) => {
            if segment > 0 {
                return Err(CaptureError::ReplayReopen {
                    device: spec.label(),
                });
            }
            let replay = SharedReplay::open(&transcript_path(dir, spec.role, 0))?;
            Ok((Box::new(replay.clone()), Some(replay)))
        }
        LinkMode::InProcess(connect) => match (connect.0)(spec.role) {
            Some(t) => Ok((t, None)),
            None => Err(CaptureError::Transport(TransportError::Closed {
                device: spec.label(),
            })),
        },
    }
}

/// Whether a driver error means the port itself is gone (closed, its path
/// gone, or an OS error), as opposed to a device that did not answer or answered wrong.
pub trait LinkFault {
    fn transport_error(&self) -> Option<&TransportError>;

    fn link_lost(&self) -> bool {
        matches!(
            self.transport_error(),
            Some(
                TransportError::Closed { .. }
                    | TransportError::Vanished { .. }
                    | TransportError::Io { .. }
            )
        )
    }
}

fn line_transport(e: &LineError) -> Option<&TransportError> {
    match e {
        LineError::Transport(t) => Some(t),
        _ => None,
    }
}

impl LinkFault for SensorNetError {
    fn transport_error(&self) -> Option<&TransportError> {
        match self {
            SensorNetError::Transport(t) => Some(t),
            _ => None,
        }
    }
}

impl LinkFault for TxBoardError {
    fn transport_error(&self) -> Option<&TransportError> {
        match self {
            TxBoardError::Line(l) => line_transport(l),
            _ => None,
        }
    }
}

impl LinkFault for GeoComError {
    fn transport_error(&self) -> Option<&TransportError> {
        match self {
            GeoComError::Line(l) => line_transport(l),
            _ => None,
        }
    }
}

impl LinkFault for PositionerError {
    fn transport_error(&self) -> Option<&TransportError> {
        match self {
            PositionerError::Line(l) => line_transport(l),
            _ => None,
        }
    }
}

impl LinkFault for CaptureError {
    fn transport_error(&self) -> Option<&TransportError> {
        match self {
            CaptureError::SensorNet(e) => e.transport_error(),
            CaptureError::TxBoard(e) => e.transport_error(),
            CaptureError::GeoCom(e) => e.transport_error(),
            CaptureError::Positioner(e) => e.transport_error(),
            CaptureError::Transport(t) => Some(t),
            _ => None,
        }
    }
}

type Opener = Box<dyn FnMut(u32) -> Result<BoxTransport, CaptureError> + Send>;
type Builder<D> = Box<dyn Fn(BoxTransport) -> D + Send>;

/// One instrument's driver with what it takes to reopen its port. Lives on
/// the port's worker thread.
pub struct Reconnecting<D> {
    label: String,
    driver: Option<D>,
    open: Opener,
    build: Builder<D>,
    grace: Duration,
    segment: u32,
    reopens: u32,
    /// How long each reopening took, not yet told.
    reopened: Vec<Duration>,
}

impl<D> std::fmt::Debug for Reconnecting<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reconnecting")
            .field("label", &self.label)
            .field("open", &self.driver.is_some())
            .field("reopens", &self.reopens)
            .finish_non_exhaustive()
    }
}

impl<D> Reconnecting<D> {
    /// Opens the port now and keeps `open` for reopening it.
    pub fn new(
        label: String,
        mut open: Opener,
        build: Builder<D>,
        grace: Duration,
    ) -> Result<Self, CaptureError> {
        let transport = open(0)?;
        Ok(Reconnecting {
            label,
            driver: Some(build(transport)),
            open,
            build,
            grace,
            segment: 0,
            reopens: 0,
            reopened: Vec::new(),
        })
    }

    pub fn label(&self) -> &str {
        &self.label
    }

    /// How often the port was reopened.
    pub fn reopens(&self) -> u32 {
        self.reopens
    }

    /// How long each reopening since the last call took, for the
    /// operator's progress (this runs on the port's thread, which has none).
    pub fn take_reopened(&mut self) -> Vec<Duration> {
        std::mem::take(&mut self.reopened)
    }

    /// The driver, for code that does not want recovery.
    pub fn driver(&mut self) -> Option<&mut D> {
        self.driver.as_mut()
    }

    /// Runs `f` on the driver. When the port is gone (closed, OS error), it
    /// is reopened at the same path, trying until the grace time is over,
    /// and `f` runs again. Every job given here is idempotent (settings,
    /// reads, triggers of the same point, moves to the same pose), so
    /// running it again after a reconnect is safe.
    pub fn run<R, E>(
        &mut self,
        mut f: impl FnMut(&mut D) -> Result<R, E>,
    ) -> Result<R, CaptureError>
    where
        E: LinkFault + Into<CaptureError>,
    {
        loop {
            let Some(driver) = self.driver.as_mut() else {
                self.reopen(None)?;
                continue;
            };
            match f(driver) {
                Ok(r) => return Ok(r),
                Err(e) if e.link_lost() => {
                    let e: CaptureError = e.into();
                    self.reopen(Some(e.to_string()))?;
                }
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// Drops the driver (closing the port) and opens it again, polling the
    /// path until the grace time is over.
    fn reopen(&mut self, why: Option<String>) -> Result<(), CaptureError> {
        self.driver = None;
        let started = Instant::now();
        let why = why.unwrap_or_else(|| "the port is closed".into());
        loop {
            self.segment += 1;
            match (self.open)(self.segment) {
                Ok(t) => {
                    self.driver = Some((self.build)(t));
                    self.reopens += 1;
                    self.reopened.push(started.elapsed());
                    return Ok(());
                }
                // A replay cannot lose its link: nothing to wait for.
                Err(e @ CaptureError::ReplayReopen { .. }) => return Err(e),
                Err(e) => {
                    // Only successful opens use up a transcript segment.
                    self.segment -= 1;
                    if started.elapsed() >= self.grace {
                        return Err(CaptureError::PortLost {
                            device: self.label.clone(),
                            grace_s: self.grace.as_secs_f64(),
                            last: format!("{why}; reopening: {e}"),
                        });
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}
