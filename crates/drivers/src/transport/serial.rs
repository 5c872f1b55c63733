//! A transport on a serial port (a real UART, a USB adapter or a
//! pseudo-terminal served by an emulator), on the `serialport` crate.
//!
//! A port that goes away usually says so: a pulled adapter or a closed
//! pseudo-terminal master makes reads fail (EIO, or poll's hang-up), which
//! becomes [`TransportError::Closed`]. It does not when something else still
//! holds the device open (a pseudo-terminal master inherited by another
//! process keeps the old pair alive and silent): reads then merely time
//! out. So a port opened by path remembers the device the path named, and a
//! read or write that times out looks again; a path that is gone or names
//! another device is [`TransportError::Vanished`], which the rig reopens
//! like a closed port instead of spending its retry budget on timeouts.

use std::io::{self, Read, Write};
use std::path::PathBuf;
use std::time::Duration;

use serialport::{ClearBuffer, SerialPort};

use super::{Transport, TransportError};

/// A serial port opened by path.
///
/// Pseudo-terminals are not listed by `serialport::available_ports()`, so
/// ports are always named by path (from `rig.toml`).
pub struct SerialTransport {
    name: String,
    port: Box<dyn SerialPort>,
    write_timeout: Duration,
    /// The path opened and the device it named then; `None` for a port
    /// the caller opened itself.
    opened: Option<(PathBuf, Option<u64>)>,
}

impl std::fmt::Debug for SerialTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialTransport")
            .field("name", &self.name)
            .field("write_timeout", &self.write_timeout)
            .finish_non_exhaustive()
    }
}

impl SerialTransport {
    /// Opens `path` at `baud` (8N1, no flow control).
    ///
    /// `write_timeout` bounds a write to a device that stopped reading;
    /// reads take their own timeout per call. `role` names the device in
    /// error messages ("gateway", "tx", ...); the path is appended.
    pub fn open(
        role: &str,
        path: &str,
        baud: u32,
        write_timeout: Duration,
    ) -> Result<Self, TransportError> {
        let name = format!("{role} ({path})");
        // serialport's default timeout is zero, which turns every read into
        // a poll: always set one.
        let port = serialport::new(path, baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(write_timeout.max(Duration::from_millis(1)))
            .open()
            .map_err(|source| TransportError::Open {
                device: name.clone(),
                path: path.to_owned(),
                baud,
                source,
            })?;
        let path = PathBuf::from(path);
        let device = device_id(&path);
        let opened = Some((path, device));
        Ok(Self {
            name,
            port,
            write_timeout,
            opened,
        })
    }

    /// Wraps a port that the caller opened and configured itself.
    pub fn from_port(name: impl Into<String>, port: Box<dyn SerialPort>) -> Self {
        let write_timeout = port.timeout();
        Self {
            name: name.into(),
            port,
            write_timeout,
            opened: None,
        }
    }

    /// After a timeout: [`TransportError::Vanished`] if the path opened no
    /// longer names the device that was opened, else the timeout.
    fn timed_out(&self, timeout: Duration) -> TransportError {
        match &self.opened {
            Some((path, id)) if device_id(path) != *id => TransportError::Vanished {
                device: self.name.clone(),
                path: path.clone(),
            },
            _ => TransportError::timeout(&self.name, timeout),
        }
    }

    fn io_error(&self, op: &'static str, source: io::Error) -> TransportError {
        match source.kind() {
            // A pseudo-terminal whose other side went away reports EIO or a
            // broken pipe; both mean the device is gone, not a glitch.
            io::ErrorKind::BrokenPipe | io::ErrorKind::UnexpectedEof => TransportError::Closed {
                device: self.name.clone(),
            },
            _ if source.raw_os_error() == Some(5) => TransportError::Closed {
                device: self.name.clone(),
            },
            _ => TransportError::Io {
                device: self.name.clone(),
                op,
                source,
            },
        }
    }
}

/// The device a path names now (following links), `None` if it names
/// none. A device node's number on Unix; elsewhere only whether the path
/// exists.
fn device_id(path: &std::path::Path) -> Option<u64> {
    let meta = std::fs::metadata(path).ok()?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        Some(meta.rdev())
    }
    #[cfg(not(unix))]
    {
        let _ = meta;
        Some(0)
    }
}

impl Transport for SerialTransport {
    fn name(&self) -> &str {
        &self.name
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        let timeout = self.write_timeout.max(Duration::from_millis(1));
        self.port
            .set_timeout(timeout)
            .map_err(|e| self.io_error("setting the write timeout", e.into()))?;
        match self.port.write_all(bytes).and_then(|()| self.port.flush()) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == io::ErrorKind::TimedOut => Err(self.timed_out(timeout)),
            Err(e) => Err(self.io_error("writing", e)),
        }
    }

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        if buf.is_empty() {
            return Ok(0);
        }
        self.port
            .set_timeout(timeout)
            .map_err(|e| self.io_error("setting the read timeout", e.into()))?;
        loop {
            return match self.port.read(buf) {
                Ok(0) => Err(TransportError::Closed {
                    device: self.name.clone(),
                }),
                Ok(n) => Ok(n),
                // On POSIX a read timeout is an error, not Ok(0).
                Err(e) if e.kind() == io::ErrorKind::TimedOut => Err(self.timed_out(timeout)),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => Err(self.io_error("reading", e)),
            };
        }
    }

    fn clear_input(&mut self) -> Result<(), TransportError> {
        self.port
            .clear(ClearBuffer::Input)
            .map_err(|e| self.io_error("clearing the input buffer", e.into()))
    }
}
