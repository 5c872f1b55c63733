//! Line framing over a [`Transport`], shared by the ASCII protocols (SCPI,
//! GeoCOM, positioner) on both the host and the device side.
//!
//! Lines end in LF; a CR before the LF is dropped, so CR LF and bare LF
//! both work. A line longer than the limit is discarded up to its LF and
//! reported, so a device babbling without terminators cannot grow memory
//! without bound.

use std::time::{Duration, Instant};

use crate::transport::{Transport, TransportError};

/// Longest line accepted by default, in bytes (without the terminator).
pub(crate) const DEFAULT_MAX_LINE: usize = 4096;

/// Why a line could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LineError {
    #[error(transparent)]
    Transport(#[from] TransportError),

    #[error("{device}: a line exceeded {max} bytes and was discarded")]
    TooLong { device: String, max: usize },

    #[error("{device}: a line is not UTF-8 text: {line:?}")]
    NotText { device: String, line: String },
}

impl LineError {
    /// True when nothing (or only part of a line) arrived in time.
    pub fn is_timeout(&self) -> bool {
        matches!(self, LineError::Transport(e) if e.is_timeout())
    }
}

/// A transport with line framing and a receive buffer.
#[derive(Debug)]
pub struct LineIo<T> {
    transport: T,
    pending: Vec<u8>,
    max_line: usize,
    /// Set after an over-long line until its LF has gone by.
    skipping: bool,
    /// Set when a host's exchange broke off (no reply in time, or one that
    /// made no sense): a late reply may still arrive and must not be read as
    /// the answer to the next request.
    stale: bool,
}

impl<T: Transport> LineIo<T> {
    pub fn new(transport: T) -> Self {
        Self::with_max_line(transport, DEFAULT_MAX_LINE)
    }

    pub fn with_max_line(transport: T, max_line: usize) -> Self {
        LineIo {
            transport,
            pending: Vec::new(),
            max_line,
            skipping: false,
            stale: false,
        }
    }

    /// The transport's name, for error messages.
    pub fn name(&self) -> &str {
        self.transport.name()
    }

    /// Writes raw bytes (a line with its terminator, or a bare LF).
    pub fn write_raw(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.transport.write_all(bytes)
    }

    /// Writes `line` followed by `terminator` in one write.
    pub fn write_line(&mut self, line: &str, terminator: &str) -> Result<(), TransportError> {
        let mut bytes = Vec::with_capacity(line.len() + terminator.len());
        bytes.extend_from_slice(line.as_bytes());
        bytes.extend_from_slice(terminator.as_bytes());
        self.transport.write_all(&bytes)
    }

    /// Marks the input stale, for [`drop_stale`](Self::drop_stale).
    pub(crate) fn mark_stale(&mut self) {
        self.stale = true;
    }

    /// Drops buffered and pending input if it is stale, to resynchronise
    /// before the next request; true when it was.
    pub(crate) fn drop_stale(&mut self) -> Result<bool, LineError> {
        let stale = self.stale;
        if stale {
            self.pending.clear();
            self.skipping = false;
            self.transport.clear_input()?;
            self.stale = false;
        }
        Ok(stale)
    }

    /// Reads one line (without CR LF), waiting at most `timeout` in total.
    pub fn read_line(&mut self, timeout: Duration) -> Result<String, LineError> {
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; 512];
        loop {
            if let Some(line) = self.take_line()? {
                return Ok(line);
            }
            // Even with no time left, one read is tried: a replay (or bytes
            // already in the OS buffer) answers at once, and the outcome must
            // not depend on how fast this machine is.
            let remaining = deadline.saturating_duration_since(Instant::now());
            let n = self.transport.read(&mut buf, remaining)?;
            self.pending.extend_from_slice(&buf[..n]);
        }
    }

    /// Like [`read_line`](Self::read_line) but skips empty lines, which the
    /// ASCII protocols here never use as a reply; a host reads its replies
    /// with it, so a failure marks the input stale.
    pub(crate) fn read_nonblank_line(&mut self, timeout: Duration) -> Result<String, LineError> {
        let deadline = Instant::now() + timeout;
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            let line = self
                .read_line(remaining)
                .inspect_err(|_| self.stale = true)?;
            if !line.trim().is_empty() {
                return Ok(line);
            }
        }
    }

    fn take_line(&mut self) -> Result<Option<String>, LineError> {
        loop {
            match self.pending.iter().position(|&b| b == b'\n') {
                Some(pos) => {
                    let mut line: Vec<u8> = self.pending.drain(..=pos).collect();
                    line.pop();
                    if line.last() == Some(&b'\r') {
                        line.pop();
                    }
                    if self.skipping {
                        self.skipping = false;
                        continue;
                    }
                    if line.len() > self.max_line {
                        return Err(self.too_long());
                    }
                    return match String::from_utf8(line) {
                        Ok(s) => Ok(Some(s)),
                        Err(e) => Err(LineError::NotText {
                            device: self.name().to_owned(),
                            line: String::from_utf8_lossy(e.as_bytes()).into_owned(),
                        }),
                    };
                }
                None => {
                    if self.pending.len() > self.max_line + 1 {
                        self.pending.clear();
                        if !self.skipping {
                            self.skipping = true;
                            return Err(self.too_long());
                        }
                    }
                    return Ok(None);
                }
            }
        }
    }

    fn too_long(&self) -> LineError {
        LineError::TooLong {
            device: self.name().to_owned(),
            max: self.max_line,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::MemoryTransport;

    const T: Duration = Duration::from_millis(100);

    #[test]
    fn splits_lines_and_accepts_cr_lf() {
        let (a, mut b) = MemoryTransport::pair("host", "dev");
        let mut io = LineIo::new(a);
        b.write_all(b"one\r\ntw").unwrap();
        b.write_all(b"o\n\nthree\n").unwrap();
        assert_eq!(io.read_line(T).unwrap(), "one");
        assert_eq!(io.read_line(T).unwrap(), "two");
        assert_eq!(io.read_nonblank_line(T).unwrap(), "three");
        assert!(
            io.read_line(Duration::from_millis(5))
                .unwrap_err()
                .is_timeout()
        );
    }

    #[test]
    fn over_long_lines_are_dropped_and_reading_resumes() {
        let (a, mut b) = MemoryTransport::pair("host", "dev");
        let mut io = LineIo::with_max_line(a, 8);
        b.write_all(&[b'x'; 20]).unwrap();
        b.write_all(b"yyy\nok\n").unwrap();
        let mut saw_error = false;
        let line = loop {
            match io.read_line(T) {
                Ok(l) => break l,
                Err(LineError::TooLong { .. }) => saw_error = true,
                Err(e) => panic!("{e}"),
            }
        };
        assert!(saw_error);
        assert_eq!(line, "ok");
    }

    #[test]
    fn non_utf8_is_an_error_not_a_panic() {
        let (a, mut b) = MemoryTransport::pair("host", "dev");
        let mut io = LineIo::new(a);
        b.write_all(b"\xff\xfe\n").unwrap();
        assert!(matches!(io.read_line(T), Err(LineError::NotText { .. })));
    }
}
