//! Transcripts of a link: [`Recorder`] writes one while a session runs,
//! [`Replay`] plays one back so that a driver can be tested against a
//! recorded session without the device, failing at the first byte it sends
//! that the device was never sent.
//!
//! The format is JSON Lines (see `docs/protocols.md`):
//!
//! ```text
//! {"format":"mlps-transcript","version":1,"device":"gateway (/dev/pts/3)"}
//! {"t_s":0.000412,"dir":"tx","hex":"000501..."}
//! {"t_s":0.013907,"dir":"rx","hex":"0007..."}
//! ```
//!
//! `tx` is host to device, `rx` device to host; every `rx` record is exactly
//! the bytes one `read` returned. Timeouts are not recorded: a replay answers
//! a read with a timeout whenever the next record is a `tx`, which is what
//! the recorded driver saw (it wrote next because its wait had ended).

use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::{Transport, TransportError, from_hex, to_hex};

/// The `format` value of a transcript's header line.
pub const TRANSCRIPT_FORMAT: &str = "mlps-transcript";
/// The `version` value of a transcript's header line.
pub const TRANSCRIPT_VERSION: u32 = 1;

/// Which way the bytes of a record went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// Host to device (a write).
    Tx,
    /// Device to host (what one read returned).
    Rx,
}

/// One record of a transcript.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// Seconds since the recorder was created.
    pub t_s: f64,
    pub dir: Direction,
    pub bytes: Vec<u8>,
}

/// A whole transcript: the device it was recorded from and its records.
#[derive(Debug, Clone, PartialEq)]
pub struct Transcript {
    /// Where the transcript came from (its path, or a label), for errors.
    pub source: String,
    /// The name of the recorded link, as the recorded transport named it.
    pub device: String,
    pub records: Vec<Record>,
}

#[derive(Serialize, Deserialize)]
struct HeaderLine {
    format: String,
    version: u32,
    device: String,
}

#[derive(Serialize, Deserialize)]
struct RecordLine {
    t_s: f64,
    dir: Direction,
    hex: String,
}

/// The line of the transcript file that holds record `index` (the header is
/// line 1 and blank lines are not allowed, so this is exact).
fn line_of(index: usize) -> usize {
    index + 2
}

impl Transcript {
    /// Reads a transcript file.
    pub fn load(path: &Path) -> Result<Self, ReplayError> {
        let source = path.display().to_string();
        let file = File::open(path).map_err(|e| ReplayError::Load {
            transcript: source.clone(),
            line: 0,
            message: format!("cannot open: {e}"),
        })?;
        Self::parse(&source, BufReader::new(file))
    }

    /// Parses a transcript from any reader; `source` names it in errors.
    pub fn parse(source: &str, reader: impl BufRead) -> Result<Self, ReplayError> {
        let err = |line: usize, message: String| ReplayError::Load {
            transcript: source.to_owned(),
            line,
            message,
        };
        let mut lines = reader.lines();
        let header = match lines.next() {
            None => return Err(err(1, "empty file, expected the header line".into())),
            Some(Err(e)) => return Err(err(1, format!("cannot read: {e}"))),
            Some(Ok(text)) => text,
        };
        let header: HeaderLine = serde_json::from_str(&header)
            .map_err(|e| err(1, format!("not a transcript header: {e}")))?;
        if header.format != TRANSCRIPT_FORMAT || header.version != TRANSCRIPT_VERSION {
            return Err(err(
                1,
                format!(
                    "format {:?} version {}, expected {TRANSCRIPT_FORMAT:?} version {TRANSCRIPT_VERSION}",
                    header.format, header.version
                ),
            ));
        }
        let mut records = Vec::new();
        for (i, text) in lines.enumerate() {
            let line = line_of(i);
            let text = text.map_err(|e| err(line, format!("cannot read: {e}")))?;
            let rec: RecordLine = serde_json::from_str(&text)
                .map_err(|e| err(line, format!("not a transcript record: {e}")))?;
            if !rec.t_s.is_finite() || rec.t_s < 0.0 {
                return Err(err(line, format!("t_s {} is not a time", rec.t_s)));
            }
            let bytes = from_hex(&rec.hex).map_err(|e| err(line, format!("hex: {e}")))?;
            records.push(Record {
                t_s: rec.t_s,
                dir: rec.dir,
                bytes,
            });
        }
        Ok(Transcript {
            source: source.to_owned(),
            device: header.device,
            records,
        })
    }

    /// Writes the transcript in the file format.
    pub fn write_to(&self, mut out: impl Write) -> io::Result<()> {
        write_header(&mut out, &self.device)?;
        for r in &self.records {
            write_record(&mut out, r.t_s, r.dir, &r.bytes)?;
        }
        out.flush()
    }
}

fn write_header(out: &mut impl Write, device: &str) -> io::Result<()> {
    let header = HeaderLine {
        format: TRANSCRIPT_FORMAT.to_owned(),
        version: TRANSCRIPT_VERSION,
        device: device.to_owned(),
    };
    serde_json::to_writer(&mut *out, &header)?;
    out.write_all(b"\n")
}

fn write_record(out: &mut impl Write, t_s: f64, dir: Direction, bytes: &[u8]) -> io::Result<()> {
    let rec = RecordLine {
        t_s,
        dir,
        hex: to_hex(bytes),
    };
    serde_json::to_writer(&mut *out, &rec)?;
    out.write_all(b"\n")
}

/// Wraps a transport and writes every byte that crosses it to a transcript.
///
/// Each record is flushed when written, so a transcript survives a crash of
/// the program up to the last complete exchange.
pub struct Recorder<T> {
    inner: T,
    out: Box<dyn Write + Send>,
    path: PathBuf,
    start: Instant,
}

impl<T> std::fmt::Debug for Recorder<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl<T: Transport> Recorder<T> {
    /// Records into a new file at `path` (truncated if it exists).
    pub fn create(inner: T, path: &Path) -> Result<Self, TransportError> {
        let file = File::create(path).map_err(|source| TransportError::TranscriptWrite {
            device: inner.name().to_owned(),
            path: path.to_owned(),
            source,
        })?;
        Self::new(inner, BufWriter::new(file), path)
    }

    /// Records into any writer; `label` names it in errors.
    pub fn new(
        inner: T,
        out: impl Write + Send + 'static,
        label: impl Into<PathBuf>,
    ) -> Result<Self, TransportError> {
        let mut rec = Recorder {
            inner,
            out: Box::new(out),
            path: label.into(),
            start: Instant::now(),
        };
        let device = rec.inner.name().to_owned();
        let res = write_header(&mut rec.out, &device).and_then(|()| rec.out.flush());
        rec.check(res)?;
        Ok(rec)
    }

    fn check(&self, res: io::Result<()>) -> Result<(), TransportError> {
        res.map_err(|source| TransportError::TranscriptWrite {
            device: self.inner.name().to_owned(),
            path: self.path.clone(),
            source,
        })
    }

    fn record(&mut self, dir: Direction, bytes: &[u8]) -> Result<(), TransportError> {
        // Microseconds are plenty for a serial link and keep lines short.
        let t_s = (self.start.elapsed().as_secs_f64() * 1e6).round() / 1e6;
        let res = write_record(&mut self.out, t_s, dir, bytes).and_then(|()| self.out.flush());
        self.check(res)
    }
}

impl<T: Transport> Transport for Recorder<T> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.inner.write_all(bytes)?;
        if !bytes.is_empty() {
            self.record(Direction::Tx, bytes)?;
        }
        Ok(())
    }

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        let n = self.inner.read(buf, timeout)?;
        if n > 0 {
            self.record(Direction::Rx, &buf[..n])?;
        }
        Ok(n)
    }

    fn clear_input(&mut self) -> Result<(), TransportError> {
        // Bytes dropped here were never read, so they are not in the
        // transcript, and a replay has nothing to drop either.
        self.inner.clear_input()
    }
}

/// How a replayed session deviated from its transcript, or why the
/// transcript could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(
        "replay of {transcript}: line {line} (record {record}), byte {offset}: the driver sent \
         0x{got:02x} where the recorded session sent 0x{expected:02x} (recorded {expected_hex}, \
         this write {written_hex})"
    )]
    Mismatch {
        transcript: String,
        line: usize,
        record: usize,
        offset: usize,
        expected: u8,
        got: u8,
        expected_hex: String,
        written_hex: String,
    },

    #[error(
        "replay of {transcript}: line {line} (record {record}): the driver wrote {written_hex} \
         but the recorded session read {pending} more byte(s) from the device first"
    )]
    UnexpectedWrite {
        transcript: String,
        line: usize,
        record: usize,
        pending: usize,
        written_hex: String,
    },

    #[error(
        "replay of {transcript}: the driver wrote {written_hex} after the end of the recorded \
         session ({records} records)"
    )]
    Exhausted {
        transcript: String,
        records: usize,
        written_hex: String,
    },

    #[error(
        "replay of {transcript}: the session ended with {remaining} record(s) not replayed, \
         the first at line {line}"
    )]
    Unfinished {
        transcript: String,
        line: usize,
        remaining: usize,
    },

    #[error("transcript {transcript}, line {line}: {message}")]
    Load {
        transcript: String,
        line: usize,
        message: String,
    },
}

/// Plays a transcript back as a transport.
///
/// Reads return the recorded `rx` bytes in the recorded chunks; a read when
/// the next record is a `tx` (or after the end) is a timeout, returned at
/// once. Writes must match the recorded `tx` bytes exactly.
#[derive(Debug)]
pub struct Replay {
    transcript: Transcript,
    record: usize,
    offset: usize,
}

impl Replay {
    pub fn new(transcript: Transcript) -> Self {
        Replay {
            transcript,
            record: 0,
            offset: 0,
        }
    }

    /// Loads the transcript at `path`.
    pub fn open(path: &Path) -> Result<Self, ReplayError> {
        Ok(Self::new(Transcript::load(path)?))
    }

    /// Checks that the whole transcript was replayed: a session that stops
    /// early has deviated too.
    pub fn finish(&self) -> Result<(), ReplayError> {
        self.skip_empty_records_index().map_or(Ok(()), |record| {
            Err(ReplayError::Unfinished {
                transcript: self.transcript.source.clone(),
                line: line_of(record),
                remaining: self.transcript.records.len() - record,
            })
        })
    }

    fn skip_empty_records_index(&self) -> Option<usize> {
        let mut i = self.record;
        let mut offset = self.offset;
        while let Some(r) = self.transcript.records.get(i) {
            if offset < r.bytes.len() {
                return Some(i);
            }
            i += 1;
            offset = 0;
        }
        None
    }

    fn skip_consumed(&mut self) {
        let next = self
            .skip_empty_records_index()
            .unwrap_or(self.transcript.records.len());
        if next != self.record {
            self.record = next;
            self.offset = 0;
        }
    }
}

impl Transport for Replay {
    fn name(&self) -> &str {
        &self.transcript.device
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        for (i, &got) in bytes.iter().enumerate() {
            self.skip_consumed();
            let source = &self.transcript.source;
            let Some(rec) = self.transcript.records.get(self.record) else {
                return Err(ReplayError::Exhausted {
                    transcript: source.clone(),
                    records: self.transcript.records.len(),
                    written_hex: to_hex(bytes),
                }
                .into());
            };
            if rec.dir != Direction::Tx {
                return Err(ReplayError::UnexpectedWrite {
                    transcript: source.clone(),
                    line: line_of(self.record),
                    record: self.record,
                    pending: rec.bytes.len() - self.offset,
                    written_hex: to_hex(&bytes[i..]),
                }
                .into());
            }
            let expected = rec.bytes[self.offset];
            if expected != got {
                return Err(ReplayError::Mismatch {
                    transcript: source.clone(),
                    line: line_of(self.record),
                    record: self.record,
                    offset: self.offset,
                    expected,
                    got,
                    expected_hex: to_hex(&rec.bytes),
                    written_hex: to_hex(bytes),
                }
                .into());
            }
            self.offset += 1;
        }
        Ok(())
    }

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        if buf.is_empty() {
            return Ok(0);
        }
        self.skip_consumed();
        match self.transcript.records.get(self.record) {
            Some(rec) if rec.dir == Direction::Rx => {
                let rest = &rec.bytes[self.offset..];
                let n = rest.len().min(buf.len());
                buf[..n].copy_from_slice(&rest[..n]);
                self.offset += n;
                Ok(n)
            }
            _ => Err(TransportError::timeout(&self.transcript.device, timeout)),
        }
    }

    fn clear_input(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::MemoryTransport;
    use std::sync::{Arc, Mutex};

    /// A writer the test can look into after the recorder is gone.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    const T: Duration = Duration::from_millis(200);

    fn sample() -> Transcript {
        Transcript {
            source: "sample".into(),
            device: "dev".into(),
            records: vec![
                Record {
                    t_s: 0.0,
                    dir: Direction::Tx,
                    bytes: b"ping\n".to_vec(),
                },
                Record {
                    t_s: 0.1,
                    dir: Direction::Rx,
                    bytes: b"pong\n".to_vec(),
                },
            ],
        }
    }

    #[test]
    fn recorder_then_replay_round_trips() {
        let (host, mut dev) = MemoryTransport::pair("host", "dev");
        let sink = Shared::default();
        let mut rec = Recorder::new(host, sink.clone(), "mem").unwrap();
        rec.write_all(b"ping\n").unwrap();
        dev.write_all(b"po").unwrap();
        dev.write_all(b"ng\n").unwrap();
        let mut buf = [0u8; 16];
        let mut got = Vec::new();
        while got.len() < 5 {
            let n = rec.read(&mut buf, T).unwrap();
            got.extend_from_slice(&buf[..n]);
        }
        assert_eq!(got, b"pong\n");
        // A timeout is not recorded.
        assert!(rec.read(&mut buf, Duration::from_millis(1)).is_err());
        drop(rec);

        let text = sink.0.lock().unwrap().clone();
        let tr = Transcript::parse("mem", &text[..]).unwrap();
        assert_eq!(tr.device, "host");
        assert_eq!(tr.records.len(), 3);
        assert_eq!(tr.records[0].dir, Direction::Tx);
        assert_eq!(tr.records[1].bytes, b"po");

        let mut replay = Replay::new(tr);
        replay.write_all(b"ping\n").unwrap();
        let mut got = Vec::new();
        while let Ok(n) = replay.read(&mut buf, T) {
            got.extend_from_slice(&buf[..n]);
        }
        assert_eq!(got, b"pong\n");
        replay.finish().unwrap();
    }

    #[test]
    fn replay_names_first_differing_byte() {
        let mut replay = Replay::new(sample());
        let err = replay.write_all(b"pinx\n").unwrap_err();
        let TransportError::Replay(ReplayError::Mismatch {
            line,
            record,
            offset,
            expected,
            got,
            ..
        }) = &err
        else {
            panic!("unexpected {err:?}");
        };
        assert_eq!((*line, *record, *offset), (2, 0, 3));
        assert_eq!((*expected, *got), (b'g', b'x'));
        let msg = err.to_string();
        assert!(msg.contains("sample") && msg.contains("byte 3"), "{msg}");
    }

    #[test]
    fn replay_rejects_writes_out_of_turn_and_past_the_end() {
        let mut replay = Replay::new(sample());
        replay.write_all(b"ping\n").unwrap();
        let err = replay.write_all(b"again").unwrap_err();
        assert!(matches!(
            err,
            TransportError::Replay(ReplayError::UnexpectedWrite { .. })
        ));
        let mut buf = [0u8; 16];
        assert_eq!(replay.read(&mut buf, T).unwrap(), 5);
        assert!(replay.read(&mut buf, T).unwrap_err().is_timeout());
        let err = replay.write_all(b"x").unwrap_err();
        assert!(matches!(
            err,
            TransportError::Replay(ReplayError::Exhausted { .. })
        ));
    }

    #[test]
    fn replay_read_before_write_times_out_at_once() {
        let mut replay = Replay::new(sample());
        let mut buf = [0u8; 4];
        let t0 = Instant::now();
        assert!(
            replay
                .read(&mut buf, Duration::from_secs(30))
                .unwrap_err()
                .is_timeout()
        );
        assert!(t0.elapsed() < Duration::from_secs(1));
        assert!(replay.finish().is_err());
    }

    #[test]
    fn transcript_file_round_trips_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.jsonl");
        sample().write_to(File::create(&path).unwrap()).unwrap();
        let back = Transcript::load(&path).unwrap();
        assert_eq!(back.records, sample().records);

        let bad = "{\"format\":\"mlps-transcript\",\"version\":1,\"device\":\"d\"}\n\
                   {\"t_s\":0.0,\"dir\":\"tx\",\"hex\":\"00\"}\n\
                   {\"t_s\":0.1,\"dir\":\"up\",\"hex\":\"00\"}\n";
        let err = Transcript::parse("bad", bad.as_bytes()).unwrap_err();
        assert!(matches!(err, ReplayError::Load { line: 3, .. }), "{err}");
        let err = Transcript::parse("bad", "{}".as_bytes()).unwrap_err();
        assert!(matches!(err, ReplayError::Load { line: 1, .. }), "{err}");
    }
}
