//! Byte transports: the one seam between the protocol drivers and the world.
//!
//! Every driver in this crate talks to its device through a [`Transport`],
//! so the same driver code runs against a real serial port
//! ([`SerialTransport`]), a pseudo-terminal served by an emulator (also
//! [`SerialTransport`], opened by path), an in-memory pipe for unit tests
//! ([`MemoryTransport`]), or a recorded session ([`Replay`]). A
//! [`Recorder`] wraps any of them and writes a transcript that [`Replay`]
//! plays back byte for byte.
//!
//! The contract of [`Transport::read`] is the same for all of them: it
//! returns at least one byte, or [`TransportError::Timeout`] when nothing
//! arrived in time. Drivers treat a timeout from a read that was given the
//! whole remaining wait as "the wait is over"; that is what lets a replay
//! answer a read instantly with a timeout and stay independent of timing.

mod memory;
mod serial;
mod transcript;

use std::io;
use std::path::PathBuf;
use std::time::Duration;

pub use memory::MemoryTransport;
pub use serial::SerialTransport;
pub use transcript::{
    Direction, Record, Recorder, Replay, ReplayError, TRANSCRIPT_FORMAT, TRANSCRIPT_VERSION,
    Transcript,
};

/// Moves bytes to and from one device, with timeouts.
///
/// `Send` is a supertrait because every port ends up owned by its own worker
/// thread (see [`crate::port`]).
pub trait Transport: Send {
    /// A human-readable name of the link (device role and port path), used in
    /// every error message about it.
    fn name(&self) -> &str;

    /// Writes all of `bytes` or fails.
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError>;

    /// Reads at least one byte into `buf`, waiting at most `timeout`.
    ///
    /// Returns the number of bytes read (always `> 0` for a non-empty
    /// `buf`), [`TransportError::Timeout`] when nothing arrived in time, or
    /// [`TransportError::Closed`] when the other side is gone (a serial
    /// port also [`TransportError::Vanished`] when its path did).
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError>;

    /// Discards input that has arrived but not been read yet.
    ///
    /// Drivers call it to resynchronise after a timeout, so that a late
    /// reply is not taken as the answer to the next request.
    fn clear_input(&mut self) -> Result<(), TransportError>;
}

/// A box or a borrow of a transport is the transport it points to.
macro_rules! forward_transport {
    ($($pointer:ty),*) => {$(
        impl<T: Transport + ?Sized> Transport for $pointer {
            fn name(&self) -> &str {
                (**self).name()
            }
            fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
                (**self).write_all(bytes)
            }
            fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
                (**self).read(buf, timeout)
            }
            fn clear_input(&mut self) -> Result<(), TransportError> {
                (**self).clear_input()
            }
        }
    )*};
}
forward_transport!(Box<T>, &mut T);

/// A boxed transport, for code that picks the kind of link at run time
/// (serial port, recorder, replay).
pub type BoxTransport = Box<dyn Transport>;

/// Why moving bytes failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// Nothing arrived within the timeout. Normal on a lossy link.
    #[error("{device}: nothing received within {timeout:?}")]
    Timeout { device: String, timeout: Duration },

    /// The serial port could not be opened or configured.
    #[error("{device}: cannot open serial port {path} at {baud} Bd")]
    Open {
        device: String,
        path: String,
        baud: u32,
        #[source]
        source: serialport::Error,
    },

    /// An operating-system error on an open link.
    #[error("{device}: I/O error while {op}")]
    Io {
        device: String,
        op: &'static str,
        #[source]
        source: io::Error,
    },

    /// The other end closed the link (a pulled USB adapter, a stopped
    /// emulator, a dropped memory peer).
    #[error("{device}: the link is closed")]
    Closed { device: String },

    /// A wait timed out on a port whose path no longer names the device
    /// that was opened (gone, or another device now): the port was pulled
    /// out even though the old device still answers reads with silence.
    #[error("{device}: the port is gone: {} no longer names the device that was opened", path.display())]
    Vanished { device: String, path: PathBuf },

    /// The transcript of a [`Recorder`] could not be written; the recording
    /// would be incomplete, so the exchange fails rather than go on silently.
    #[error("{device}: cannot write transcript {path}")]
    TranscriptWrite {
        device: String,
        path: PathBuf,
        #[source]
        source: io::Error,
    },

    /// A [`Replay`] saw the driver deviate from the recorded session.
    #[error(transparent)]
    Replay(#[from] ReplayError),
}

impl TransportError {
    /// True for [`TransportError::Timeout`], which drivers treat as a lost
    /// frame rather than a broken link.
    pub fn is_timeout(&self) -> bool {
        matches!(self, TransportError::Timeout { .. })
    }

    pub(crate) fn timeout(device: &str, timeout: Duration) -> Self {
        TransportError::Timeout {
            device: device.to_owned(),
            timeout,
        }
    }
}

/// Lower-case hex of `bytes`, as used in transcripts and in the examples of
/// `docs/protocols.md`.
pub fn to_hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for &b in bytes {
        s.push(DIGITS[usize::from(b >> 4)] as char);
        s.push(DIGITS[usize::from(b & 0x0f)] as char);
    }
    s
}

/// Parses hex (either case, no separators) back into bytes.
pub(crate) fn from_hex(hex: &str) -> Result<Vec<u8>, String> {
    fn nibble(c: u8) -> Option<u8> {
        match c {
            b'0'..=b'9' => Some(c - b'0'),
            b'a'..=b'f' => Some(c - b'a' + 10),
            b'A'..=b'F' => Some(c - b'A' + 10),
            _ => None,
        }
    }
    let raw = hex.as_bytes();
    if raw.len() % 2 != 0 {
        return Err(format!("odd number of hex digits ({})", raw.len()));
    }
    raw.chunks_exact(2)
        .enumerate()
        .map(|(i, pair)| match (nibble(pair[0]), nibble(pair[1])) {
            (Some(h), Some(l)) => Ok(h << 4 | l),
            _ => Err(format!("not a hex digit at position {}", 2 * i)),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn hex_round_trips(bytes in proptest::collection::vec(any::<u8>(), 0..64)) {
            prop_assert_eq!(from_hex(&to_hex(&bytes)).unwrap(), bytes);
        }

        #[test]
        fn hex_parser_never_panics(s in ".{0,40}") {
            let _ = from_hex(&s);
        }
    }

    #[test]
    fn hex_rejects_bad_digits() {
        assert!(from_hex("0g").is_err());
        assert!(from_hex("abc").is_err());
        assert_eq!(from_hex("00FFa5").unwrap(), vec![0, 255, 0xa5]);
    }
}
