//! A whole capture localized on every core. [`CaptureFile`] reads the
//! file's header; [`CaptureFile::localize`] then cuts the body into chunks
//! of bytes, and each thread takes chunk after chunk, reads from the file
//! the lines that start in it, and parses, fits (eq. 38) and formats them in
//! one pass, so that no step waits for another (not even for the file to be
//! read) and no record is kept once its pose is made. The older steps
//! ([`read_capture`], [`locate_capture`], [`poses_csv`]) serve the callers
//! that need the whole capture in memory (the tracking filter).
//!
//! The recursive fit starts each point from the previous estimate; a chunk
//! after the first starts as the first point of a capture does, from its
//! reference where it has one, else from a search of the room. Every other
//! point is fitted exactly as [`Localizer::locate_capture`] fits it. Errors
//! are the sequential reader's, named by the file's line: a damaged line
//! anywhere before any fit's error.

use crate::capture::{
    Capture, CaptureError, CaptureHeader, CaptureRecord, CaptureWarning, parse_record,
    validate_record,
};
use crate::localizer::{LocalizeError, Localizer, StartMode, WhiteningCache};
use crate::poses_csv::{POSES_HEADER, PoseRow, push_rows, to_csv};
use std::io::{BufRead, Read};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, OnceLock};

/// The threads to use: the machine's cores.
pub fn threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `n` nearly equal ranges covering `0..len`.
fn chunks(len: usize, n: usize) -> Vec<std::ops::Range<usize>> {
    let n = n.clamp(1, len.max(1));
    (0..n).map(|i| i * len / n..(i + 1) * len / n).collect()
}

/// [`Capture::read`] on `threads` threads: the header parsed once per
/// chunk, the records of each chunk of lines in parallel, error line
/// numbers those of the file.
pub fn read_capture(
    path: &Path,
    threads: usize,
) -> Result<(Capture, Vec<CaptureWarning>), CaptureError> {
    let text = std::fs::read(path).map_err(CaptureError::io(path))?;
    let Some(header_end) = text.iter().position(|&b| b == b'\n') else {
        return Capture::from_reader(&text[..], path);
    };
    let header = &text[..=header_end];
    let body = &text[header_end + 1..];
    // Line starts of the body, to cut it at line boundaries.
    let starts: Vec<usize> = std::iter::once(0)
        .chain(
            body.iter()
                .enumerate()
                .filter(|(_, b)| **b == b'\n')
                .map(|(i, _)| i + 1)
                .filter(|&i| i < body.len()),
        )
        .collect();
    if threads <= 1 || starts.len() < 2 * threads {
        return Capture::from_reader(&text[..], path);
    }
    let parts = chunks(starts.len(), threads);
    let results: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = parts
            .iter()
            .map(|r| {
                let from = starts[r.start];
                let to = starts.get(r.end).copied().unwrap_or(body.len());
                let first_line = r.start + 2;
                let last_chunk = r.end == starts.len();
                s.spawn(move || {
                    let piece = &body[from..to];
                    // A chunk's own last line is the file's last line only
                    // for the last chunk; elsewhere an empty one is damage.
                    if !last_chunk {
                        let last = piece[..piece.len().saturating_sub(1)]
                            .rsplit(|&b| b == b'\n')
                            .next()
                            .unwrap_or(&[]);
                        if last.iter().all(u8::is_ascii_whitespace) {
                            return Err(CaptureError::Line {
                                file: path.to_owned(),
                                line: first_line + r.len() - 1,
                                message: "empty line inside the capture".into(),
                            });
                        }
                    }
                    // A chunk's line n is the file's line n - 2 + first_line,
                    // in its errors and in its warnings alike.
                    let in_file = |line: usize| line - 2 + first_line;
                    Capture::from_reader(header.chain(piece), path)
                        .map(|(c, warnings)| {
                            let warnings: Vec<CaptureWarning> = warnings
                                .into_iter()
                                .map(|w| match w {
                                    CaptureWarning::TornLastLine { file, line } => {
                                        CaptureWarning::TornLastLine {
                                            file,
                                            line: in_file(line),
                                        }
                                    }
                                })
                                .collect();
                            (c, warnings)
                        })
                        .map_err(|e| match e {
                            CaptureError::Line {
                                file,
                                line,
                                message,
                            } if line > 1 => CaptureError::Line {
                                file,
                                line: in_file(line),
                                message,
                            },
                            other => other,
                        })
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a capture chunk's parser panicked"))
            .collect()
    });
    let mut capture: Option<Capture> = None;
    let mut warnings = Vec::new();
    for r in results {
        let (c, w) = r?;
        warnings.extend(w);
        match capture.as_mut() {
            None => capture = Some(c),
            Some(all) => all.records.extend(c.records),
        }
    }
    Ok((capture.expect("at least one chunk"), warnings))
}

/// [`Localizer::locate_capture`] on `threads` threads, each chunk of
/// points from its own start.
pub fn locate_capture(
    localizer: &Localizer,
    capture: &Capture,
    mode: StartMode,
    threads: usize,
) -> Result<Vec<PoseRow>, LocalizeError> {
    let records = &capture.records;
    let results: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = chunks(records.len(), threads)
            .into_iter()
            .map(|r| s.spawn(move || localizer.locate_records(&records[r], mode)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a localization chunk panicked"))
            .collect()
    });
    let mut rows = Vec::with_capacity(records.len());
    for r in results {
        rows.extend(r?);
    }
    Ok(rows)
}

/// [`to_csv`] on `threads` threads.
pub fn poses_csv(rows: &[PoseRow], threads: usize) -> String {
    let parts: Vec<String> = std::thread::scope(|s| {
        let handles: Vec<_> = chunks(rows.len(), threads)
            .into_iter()
            .map(|r| s.spawn(move || to_csv(&rows[r])))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a formatting chunk panicked"))
            .collect()
    });
    let mut out = String::with_capacity(parts.iter().map(String::len).sum());
    for (i, p) in parts.iter().enumerate() {
        // Every chunk starts with the header line; keep the first.
        let body = if i == 0 {
            p.as_str()
        } else {
            p.split_once('\n').map_or("", |(_, b)| b)
        };
        out.push_str(body);
    }
    out
}

/// Why a batch localization stopped.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    #[error(transparent)]
    Capture(#[from] CaptureError),
    #[error(transparent)]
    Localize(#[from] LocalizeError),
}

/// A capture file with its header read and checked, its records not read
/// yet: each thread reads its own chunks of the body from the file, so no
/// thread waits for the whole file to be in memory.
#[derive(Debug)]
pub struct CaptureFile {
    path: PathBuf,
    file: std::fs::File,
    /// The file's length when it was opened.
    len: usize,
    header: CaptureHeader,
    /// Where line 2 starts (`len` when there is none).
    body: usize,
}

/// What [`CaptureFile::localize`] made.
#[derive(Debug)]
pub struct Localized {
    pub rows: Vec<PoseRow>,
    /// The poses file, as [`to_csv`] writes `rows`.
    pub csv: String,
    pub warnings: Vec<CaptureWarning>,
}

/// Bytes per chunk (about 500 office records): enough that a chunk's own
/// start (a reference, or a search where there is none) is a small share of
/// its work, few enough that a core slowed by other work leaves chunks to
/// the other one, and that the last chunks end together.
const CHUNK_BYTES: usize = 1 << 20;

/// How much more is read at a time past a chunk's end, to finish its last
/// line.
const TAIL_BYTES: usize = 16 << 10;

impl CaptureFile {
    /// Opens `path` and reads its header line, checked as [`Capture::read`]
    /// checks it.
    pub fn open(path: &Path) -> Result<Self, CaptureError> {
        let io = CaptureError::io(path);
        let file = std::fs::File::open(path).map_err(io)?;
        let len = usize::try_from(file.metadata().map_err(io)?.len())
            .map_err(|_| io(std::io::Error::other("the file does not fit in memory")))?;
        let mut head = Vec::new();
        std::io::BufReader::new(&file)
            .read_until(b'\n', &mut head)
            .map_err(io)?;
        let (capture, _) = Capture::from_reader(&head[..], path)?;
        Ok(CaptureFile {
            path: path.to_owned(),
            body: head.len().min(len),
            file,
            len,
            header: capture.header,
        })
    }

    pub fn header(&self) -> &CaptureHeader {
        &self.header
    }

    /// Parses, fits and formats every point on `threads` threads.
    pub fn localize(
        &self,
        localizer: &Localizer,
        mode: StartMode,
        threads: usize,
    ) -> Result<Localized, BatchError> {
        self.localize_chunked(localizer, mode, threads, CHUNK_BYTES)
    }

    fn localize_chunked(
        &self,
        localizer: &Localizer,
        mode: StartMode,
        threads: usize,
        chunk_bytes: usize,
    ) -> Result<Localized, BatchError> {
        let given = Gate::given(localizer);
        match self.localize_in(
            given,
            || Ok::<_, std::convert::Infallible>(None),
            mode,
            threads,
            chunk_bytes,
        ) {
            Ok(done) => done,
            Err(never) => match never {},
        }
    }

    /// [`CaptureFile::localize`] with the localizer made by `make` on the
    /// calling thread while the other threads read and parse the first
    /// chunks (the calibration file takes as long to read as some
    /// thousands of records): `make`'s error, else the localization's.
    pub fn localize_with<E>(
        &self,
        make: impl FnOnce() -> Result<Localizer, E>,
        mode: StartMode,
        threads: usize,
    ) -> Result<Result<Localized, BatchError>, E> {
        self.localize_with_chunks(make, mode, threads, CHUNK_BYTES)
    }

    fn localize_with_chunks<E>(
        &self,
        make: impl FnOnce() -> Result<Localizer, E>,
        mode: StartMode,
        threads: usize,
        chunk_bytes: usize,
    ) -> Result<Result<Localized, BatchError>, E> {
        let pending = Gate::pending();
        self.localize_in(pending, || make().map(Some), mode, threads, chunk_bytes)
    }

    /// The pool of both: `gate` holds the localizer or waits for `make`'s
    /// (`Ok(None)` where it was given).
    fn localize_in<E>(
        &self,
        gate: Gate<'_>,
        make: impl FnOnce() -> Result<Option<Localizer>, E>,
        mode: StartMode,
        threads: usize,
        chunk_bytes: usize,
    ) -> Result<Result<Localized, BatchError>, E> {
        let chunk_bytes = chunk_bytes.max(1);
        let count = (self.len - self.body).div_ceil(chunk_bytes).max(1);
        let pool = Pool {
            file: self,
            gate,
            next: AtomicUsize::new(0),
            count,
            chunk_bytes,
            mode,
            done: (0..count).map(|_| Mutex::new(None)).collect(),
        };
        let made = std::thread::scope(|s| {
            for _ in 1..threads.clamp(1, count) {
                s.spawn(|| pool.work());
            }
            // Closed however `make` ends, a panic included, so that no
            // thread waits for a localizer that will not come.
            let _closing = CloseUnsettled(&pool.gate);
            if let Some(localizer) = make()? {
                pool.gate.open(localizer);
            }
            pool.work();
            Ok(())
        });
        made?;
        let chunks: Vec<Chunk> = pool
            .done
            .into_iter()
            .map(|m| {
                m.into_inner()
                    .ok()
                    .flatten()
                    .expect("every chunk was localized")
            })
            .collect();
        Ok(self.collect(chunks))
    }

    /// The chunks' rows and poses file in order, or the first error a read
    /// followed by a fit would have met.
    fn collect(&self, chunks: Vec<Chunk>) -> Result<Localized, BatchError> {
        // The file's first damaged line, then the first point that could
        // not be fitted: the order of a read followed by a fit.
        let mut line = 2;
        let mut warnings = Vec::new();
        for c in &chunks {
            if let Some(e) = &c.io {
                return Err(CaptureError::Io {
                    file: self.path.clone(),
                    source: std::io::Error::new(e.kind(), e.to_string()),
                }
                .into());
            }
            if let Some((at, message)) = &c.damage {
                return Err(CaptureError::Line {
                    file: self.path.clone(),
                    line: line + at,
                    message: message.clone(),
                }
                .into());
            }
            if let Some(at) = c.torn {
                warnings.push(CaptureWarning::TornLastLine {
                    file: self.path.clone(),
                    line: line + at,
                });
            }
            line += c.lines;
        }
        let mut rows = Vec::with_capacity(chunks.iter().map(|c| c.rows.len()).sum());
        let mut csv = String::with_capacity(
            POSES_HEADER.len() + 1 + chunks.iter().map(|c| c.csv.len()).sum::<usize>(),
        );
        csv.push_str(POSES_HEADER);
        csv.push('\n');
        for c in chunks {
            if let Some(e) = c.error {
                return Err(e.into());
            }
            rows.extend(c.rows);
            csv.push_str(&c.csv);
        }
        Ok(Localized {
            rows,
            csv,
            warnings,
        })
    }

    /// Reads into `buf` the lines of chunk `i`: those that start in its
    /// `bytes` of the body, the last one read to its end past the chunk's.
    /// Gives where they are in `buf` and whether they end the file.
    fn read_chunk(
        &self,
        i: usize,
        bytes: usize,
        buf: &mut Vec<u8>,
    ) -> std::io::Result<(std::ops::Range<usize>, bool)> {
        let from = self.body + i * bytes;
        let to = (from + bytes).min(self.len);
        // From the byte before: a line starts here if that byte ends one.
        let read_from = if i == 0 { from } else { from - 1 };
        buf.resize(to - read_from, 0);
        read_at(&self.file, &self.path, buf, read_from)?;
        let first = if i == 0 {
            0
        } else {
            match memchr::memchr(b'\n', buf) {
                Some(q) => q + 1,
                None => buf.len(),
            }
        };
        if first == buf.len() {
            return Ok((0..0, false));
        }
        let mut end = buf.len();
        let mut at = to;
        while at < self.len && buf.last() != Some(&b'\n') {
            let more = TAIL_BYTES.min(self.len - at);
            buf.resize(end + more, 0);
            read_at(&self.file, &self.path, &mut buf[end..], at)?;
            if let Some(q) = memchr::memchr(b'\n', &buf[end..]) {
                buf.truncate(end + q + 1);
            }
            end = buf.len();
            at = read_from + end;
        }
        Ok((first..end, at == self.len))
    }

    /// One chunk of lines, each record fitted as it is read until one
    /// cannot be.
    fn chunk(&self, text: &[u8], at_end: bool, localizer: &Localizer, mode: StartMode) -> Chunk {
        let mut fits = Fits::new(localizer, mode);
        let mut out = self.scan(text, at_end, mode, |record| fits.push(&record));
        fits.finish(&mut out);
        out
    }

    /// One chunk of lines read and parsed, its records kept for a
    /// localizer not made yet.
    fn parse(&self, text: &[u8], at_end: bool, mode: StartMode) -> Parsed {
        let mut records = Vec::new();
        let lines = self.scan(text, at_end, mode, |record| records.push(record));
        Parsed { lines, records }
    }

    /// Every line of a chunk parsed (a damaged one ends it) and each record
    /// handed to `each`, its reference read where a start is taken from it:
    /// every record's to start from references, the chunk's first one's
    /// otherwise.
    fn scan(
        &self,
        text: &[u8],
        at_end: bool,
        mode: StartMode,
        mut each: impl FnMut(CaptureRecord),
    ) -> Chunk {
        let mut out = Chunk::default();
        let mut first = true;
        let mut pos = 0;
        while pos < text.len() {
            let (piece, terminated, next) = match memchr::memchr(b'\n', &text[pos..]) {
                Some(i) => (&text[pos..pos + i], true, pos + i + 1),
                None => (&text[pos..], false, text.len()),
            };
            pos = next;
            let file_last = at_end && next == text.len();
            let at = out.lines;
            out.lines += 1;
            let line = if terminated {
                piece.strip_suffix(b"\r").unwrap_or(piece)
            } else {
                piece
            };
            match self.record(line, file_last, terminated) {
                Ok(Some((mut record, deferred))) => {
                    if let Some(at) = deferred {
                        if mode == StartMode::Reference || first {
                            record.reference = crate::record_line::reference(&line[at]);
                        }
                    }
                    first = false;
                    each(record);
                }
                Ok(None) => {}
                Err(Some(message)) => {
                    out.damage = Some((at, message));
                    break;
                }
                Err(None) => out.torn = Some(at),
            }
        }
        out
    }

    /// One line as [`Capture::from_reader`] takes it: a record (where its
    /// reference was left as text, where that is), `None` for the file's
    /// empty last line, `Err(None)` for a torn last line and
    /// `Err(Some(why))` for damage.
    fn record(
        &self,
        line: &[u8],
        file_last: bool,
        terminated: bool,
    ) -> Result<Option<ReadRecord>, Option<String>> {
        if let Some((record, deferred)) = crate::record_line::parse_deferred(line) {
            validate_record(&record, &self.header).map_err(Some)?;
            return Ok(Some((record, deferred)));
        }
        let text = std::str::from_utf8(line).map_err(|_| Some("not valid UTF-8".to_owned()))?;
        if text.trim().is_empty() {
            return if file_last {
                Ok(None)
            } else {
                Err(Some("empty line inside the capture".into()))
            };
        }
        match parse_record(line) {
            Ok(record) => {
                validate_record(&record, &self.header).map_err(Some)?;
                Ok(Some((record, None)))
            }
            Err(_) if file_last && !terminated => Err(None),
            Err(e) => Err(Some(format!("bad record: {e}"))),
        }
    }
}

/// A record of a line, with where in it its reference was left as text.
type ReadRecord = (CaptureRecord, Option<std::ops::Range<usize>>);

/// What one chunk gave.
#[derive(Debug, Default)]
struct Chunk {
    /// Lines read (up to and with a damaged one).
    lines: usize,
    rows: Vec<PoseRow>,
    csv: String,
    /// A torn last line of the file (its index in the chunk).
    torn: Option<usize>,
    /// The first damaged line (its index in the chunk) and why.
    damage: Option<(usize, String)>,
    /// The first point that could not be fitted.
    error: Option<LocalizeError>,
    /// The chunk could not be read.
    io: Option<std::io::Error>,
}

/// A chunk read ahead of its fits: its lines' outcome and its records.
#[derive(Debug)]
struct Parsed {
    lines: Chunk,
    records: Vec<CaptureRecord>,
}

/// A chunk with no records to fit (one that could not be read).
impl From<Chunk> for Parsed {
    fn from(lines: Chunk) -> Self {
        Self {
            lines,
            records: Vec::new(),
        }
    }
}

/// A chunk's fits, each point started after the one before.
struct Fits<'a> {
    localizer: &'a Localizer,
    mode: StartMode,
    cache: WhiteningCache,
    rows: Vec<PoseRow>,
    error: Option<LocalizeError>,
}

impl<'a> Fits<'a> {
    fn new(localizer: &'a Localizer, mode: StartMode) -> Self {
        Self {
            localizer,
            mode,
            cache: WhiteningCache::default(),
            rows: Vec::new(),
            error: None,
        }
    }

    /// Fits `record` unless a point before it could not be.
    fn push(&mut self, record: &CaptureRecord) {
        if self.error.is_none() {
            match self
                .localizer
                .locate_after(record, self.rows.last(), self.mode, &mut self.cache)
            {
                Ok(row) => self.rows.push(row),
                Err(e) => self.error = Some(e),
            }
        }
    }

    /// The rows, their lines of the poses file and the error into `out`.
    fn finish(self, out: &mut Chunk) {
        if !self.rows.is_empty() {
            out.csv.reserve(self.rows.len() * 200);
            push_rows(&mut out.csv, &self.rows);
        }
        out.rows = self.rows;
        out.error = self.error;
    }
}

/// Chunks read ahead, at most, while the localizer is being made (some
/// 16 000 office records): the calibration's read is covered without
/// holding a large capture in memory.
const READ_AHEAD_CHUNKS: usize = 32;

/// The localizer every fit waits for: given, or made by the calling thread
/// while the others read ahead.
struct Gate<'a> {
    given: Option<&'a Localizer>,
    made: OnceLock<Localizer>,
    /// `None` while it is being made, then whether it was.
    state: Mutex<Option<bool>>,
    changed: Condvar,
}

impl<'a> Gate<'a> {
    fn given(localizer: &'a Localizer) -> Self {
        Self {
            given: Some(localizer),
            made: OnceLock::new(),
            state: Mutex::new(Some(true)),
            changed: Condvar::new(),
        }
    }

    fn pending() -> Self {
        Self {
            given: None,
            made: OnceLock::new(),
            state: Mutex::new(None),
            changed: Condvar::new(),
        }
    }

    /// The localizer, if it is there yet.
    fn now(&self) -> Option<&Localizer> {
        self.given.or_else(|| self.made.get())
    }

    fn open(&self, localizer: Localizer) {
        let _ = self.made.set(localizer);
        self.settle(true);
    }

    /// Whether it was settled without a localizer.
    fn closed(&self) -> bool {
        let state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        *state == Some(false)
    }

    /// Settles it, once: whether the localizer was made.
    fn settle(&self, made: bool) {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if state.is_none() {
            *state = Some(made);
            self.changed.notify_all();
        }
    }

    /// Waits until the localizer is made; `None` where it could not be.
    fn wait(&self) -> Option<&Localizer> {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        while state.is_none() {
            state = self.changed.wait(state).unwrap_or_else(|e| e.into_inner());
        }
        drop(state);
        self.now()
    }
}

/// Settles its gate without a localizer when dropped unsettled.
struct CloseUnsettled<'g, 'a>(&'g Gate<'a>);

impl Drop for CloseUnsettled<'_, '_> {
    fn drop(&mut self) {
        self.0.settle(false);
    }
}

/// The chunks of one localization and the threads' shared state.
struct Pool<'a> {
    file: &'a CaptureFile,
    gate: Gate<'a>,
    next: AtomicUsize,
    count: usize,
    chunk_bytes: usize,
    mode: StartMode,
    done: Vec<Mutex<Option<Chunk>>>,
}

impl Pool<'_> {
    /// One thread's share: chunk after chunk read, parsed, fitted and
    /// formatted in one pass; before the localizer is there, read and
    /// parsed only, and fitted once it is.
    fn work(&self) {
        let mut buf = Vec::with_capacity(self.chunk_bytes + TAIL_BYTES);
        let mut ahead: Vec<(usize, Parsed)> = Vec::new();
        let take = || {
            let i = self.next.fetch_add(1, Ordering::Relaxed);
            (i < self.count).then_some(i)
        };
        loop {
            let Some(localizer) = self.gate.now() else {
                if self.gate.closed() {
                    return;
                }
                if ahead.len() >= READ_AHEAD_CHUNKS {
                    if self.gate.wait().is_none() {
                        return;
                    }
                    continue;
                }
                let Some(i) = take() else { break };
                let parsed = self.read(i, &mut buf, |lines, at_end| {
                    self.file.parse(lines, at_end, self.mode)
                });
                ahead.push((i, parsed));
                continue;
            };
            self.fit_ahead(&mut ahead, localizer);
            let Some(i) = take() else { return };
            let out = self.read(i, &mut buf, |lines, at_end| {
                self.file.chunk(lines, at_end, localizer, self.mode)
            });
            self.put(i, out);
        }
        // Every chunk was taken while the localizer was being made.
        if let Some(localizer) = self.gate.wait() {
            self.fit_ahead(&mut ahead, localizer);
        }
    }

    /// Chunk `i` read into `buf` and its lines (and whether they end the
    /// file) handed to `lines`; a chunk that could not be read is its error.
    fn read<T: From<Chunk>>(
        &self,
        i: usize,
        buf: &mut Vec<u8>,
        lines: impl FnOnce(&[u8], bool) -> T,
    ) -> T {
        match self.file.read_chunk(i, self.chunk_bytes, buf) {
            Ok((range, at_end)) => lines(&buf[range], at_end),
            Err(e) => T::from(Chunk {
                io: Some(e),
                ..Chunk::default()
            }),
        }
    }

    fn fit_ahead(&self, ahead: &mut Vec<(usize, Parsed)>, localizer: &Localizer) {
        for (i, parsed) in ahead.drain(..) {
            let mut out = parsed.lines;
            let mut fits = Fits::new(localizer, self.mode);
            for record in &parsed.records {
                fits.push(record);
            }
            fits.finish(&mut out);
            self.put(i, out);
        }
    }

    fn put(&self, i: usize, chunk: Chunk) {
        if let Ok(mut slot) = self.done[i].lock() {
            *slot = Some(chunk);
        }
    }
}

/// Fills `buf` from `offset` of `file` (opened from `path`).
#[cfg(unix)]
fn read_at(
    file: &std::fs::File,
    _path: &Path,
    buf: &mut [u8],
    offset: usize,
) -> std::io::Result<()> {
    use std::os::unix::fs::FileExt;
    file.read_exact_at(buf, offset as u64)
}

/// Fills `buf` from `offset` of `file` (opened from `path`): a handle of
/// its own, so that threads do not share a position.
#[cfg(not(unix))]
fn read_at(
    _file: &std::fs::File,
    path: &Path,
    buf: &mut [u8],
    offset: usize,
) -> std::io::Result<()> {
    use std::io::{Seek, SeekFrom};
    let mut f = std::fs::File::open(path)?;
    f.seek(SeekFrom::Start(offset as u64))?;
    f.read_exact(buf)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::write_capture;
    use crate::testkit::{office_moment_am2, office_sensor_positions, office_sigma, office_walk};

    /// A noise-free walk of `n` points without references.
    fn walk(n: u32) -> (Capture, Localizer) {
        let positions = office_sensor_positions();
        office_walk(&positions, office_moment_am2(), office_sigma(), n, |_| {
            (Vec::new(), None)
        })
    }

    #[test]
    fn the_parallel_reader_reads_what_the_reader_reads() {
        let (capture, _) = walk(41);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("walk.jsonl");
        write_capture(&path, &capture).unwrap();
        let (one, _) = Capture::read(&path).unwrap();
        for threads in [1, 2, 3] {
            let (many, warnings) = read_capture(&path, threads).unwrap();
            assert!(warnings.is_empty());
            assert_eq!(many, one, "{threads} threads");
        }
        // A damaged line is named by its line in the file, whichever chunk
        // holds it.
        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines: Vec<&str> = text.lines().collect();
        lines[30] = "{\"k\": oops";
        std::fs::write(&path, lines.join("\n") + "\n").unwrap();
        let e = read_capture(&path, 2).unwrap_err().to_string();
        let e1 = Capture::read(&path).unwrap_err().to_string();
        assert_eq!(e, e1);
        assert!(e.contains(":31:"), "{e}");
        // A torn last line is named by its line in the file too.
        let cut = text
            .trim_end()
            .rsplit_once('\n')
            .map_or(0, |(head, _)| head.len());
        std::fs::write(&path, format!("{}\n{{\"k\": 4", &text[..cut])).unwrap();
        let (_, w1) = Capture::read(&path).unwrap();
        let (_, w) = read_capture(&path, 2).unwrap();
        assert_eq!(
            w.iter().map(ToString::to_string).collect::<Vec<_>>(),
            w1.iter().map(ToString::to_string).collect::<Vec<_>>()
        );
        assert!(w1[0].to_string().contains(":42:"), "{}", w1[0]);
    }

    #[test]
    fn chunks_fitted_from_their_own_starts_find_the_same_poses() {
        let (capture, localizer) = walk(30);
        let one = localizer
            .locate_capture(&capture, StartMode::Recursive)
            .unwrap();
        let many = locate_capture(&localizer, &capture, StartMode::Recursive, 2).unwrap();
        assert_eq!(many.len(), one.len());
        for (a, b) in many.iter().zip(&one) {
            assert_eq!(a.k, b.k);
            assert!(a.converged && b.converged);
            assert!((a.pose.position_m - b.pose.position_m).norm() < 1e-7);
        }
        assert_eq!(poses_csv(&one, 3), to_csv(&one));
    }

    /// A localizer made while the other threads read ahead gives the poses
    /// file of one given at the start, whether it comes before the first
    /// chunk is read or after the read-ahead is full; its error is its own.
    #[test]
    fn a_localizer_made_while_the_file_is_read_ahead_gives_the_same_poses() {
        // Chunks of 4 kB: some 200, more than the read-ahead holds.
        const CHUNK: usize = 4 << 10;
        let (capture, localizer) = walk(400);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("walk.jsonl");
        write_capture(&path, &capture).unwrap();
        let file = CaptureFile::open(&path).unwrap();
        assert!(file.len - file.body > 2 * READ_AHEAD_CHUNKS * CHUNK);
        for mode in [StartMode::Recursive, StartMode::Reference] {
            // Without references the reference start is an error: the same.
            let given = file
                .localize_chunked(&localizer, mode, 2, CHUNK)
                .map(|d| d.csv)
                .map_err(|e| e.to_string());
            for (threads, wait_ms) in [(1, 0), (2, 0), (2, 30), (3, 30)] {
                let made = file
                    .localize_with_chunks(
                        || {
                            std::thread::sleep(std::time::Duration::from_millis(wait_ms));
                            Ok::<_, String>(localizer.clone())
                        },
                        mode,
                        threads,
                        CHUNK,
                    )
                    .unwrap()
                    .map(|d| d.csv)
                    .map_err(|e| e.to_string());
                assert_eq!(made, given, "{threads} threads, {wait_ms} ms");
            }
        }
        let failed = file.localize_with_chunks(
            || Err::<Localizer, _>("no calibration".to_owned()),
            StartMode::Recursive,
            2,
            CHUNK,
        );
        assert_eq!(failed.unwrap_err(), "no calibration");
        // A `make` that panics does not leave the readers waiting: the
        // panic comes through.
        let (tx, rx) = std::sync::mpsc::channel();
        let panicking = path.clone();
        std::thread::spawn(move || {
            let file = CaptureFile::open(&panicking).unwrap();
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                file.localize_with_chunks(
                    || -> Result<Localizer, String> { panic!("the calibration reader panicked") },
                    StartMode::Recursive,
                    2,
                    CHUNK,
                )
            }));
            let _ = tx.send(outcome.is_err());
        });
        assert_eq!(
            rx.recv_timeout(std::time::Duration::from_secs(60)),
            Ok(true),
            "the panic came through"
        );
        // A damaged line read ahead is still named by its line.
        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines: Vec<&str> = text.lines().collect();
        lines[300] = "{\"k\": oops";
        std::fs::write(&path, lines.join("\n") + "\n").unwrap();
        let e = CaptureFile::open(&path)
            .unwrap()
            .localize_with_chunks(
                || {
                    std::thread::sleep(std::time::Duration::from_millis(30));
                    Ok::<_, String>(localizer.clone())
                },
                StartMode::Recursive,
                2,
                CHUNK,
            )
            .unwrap()
            .unwrap_err()
            .to_string();
        assert!(e.contains(":301:"), "{e}");
    }

    /// The one-pass localization of a file gives the sequential fit's poses
    /// and poses file, and reads a damaged file as the reader does.
    #[test]
    fn the_one_pass_file_localization_is_the_sequential_one() {
        // Chunks of 64 kB: seven, the last one short.
        const CHUNK: usize = 64 << 10;
        let (mut capture, localizer) = walk(400);
        // A key of a newer writer on some lines: parsed the full way.
        capture.records[5]
            .extra
            .insert("missing".into(), serde_json::json!([3]));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("walk.jsonl");
        write_capture(&path, &capture).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 5 * CHUNK as u64);
        let (read, _) = Capture::read(&path).unwrap();
        assert_eq!(read, capture);
        for mode in [StartMode::Recursive, StartMode::Reference] {
            let one = localizer.locate_capture(&capture, mode);
            for threads in [1, 2, 3] {
                let many = CaptureFile::open(&path)
                    .unwrap()
                    .localize_chunked(&localizer, mode, threads, CHUNK);
                match (&one, many) {
                    (Ok(one), Ok(many)) => {
                        assert!(many.warnings.is_empty());
                        assert_eq!(many.rows.len(), one.len());
                        for (a, b) in many.rows.iter().zip(one) {
                            assert_eq!(a.k, b.k);
                            assert!((a.pose.position_m - b.pose.position_m).norm() < 1e-7);
                        }
                        assert_eq!(many.csv, to_csv(&many.rows));
                    }
                    (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
                    (a, b) => panic!("{a:?} against {b:?}"),
                }
            }
        }
        // Damage: the file's line named, whichever chunk holds it; a torn
        // last line is a warning.
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for (at, bad) in [
            (30, "{\"k\": oops"),
            (150, ""),
            (260, "{\"k\": 1}"),
            (399, "{\"k\": 1,"),
        ] {
            let mut damaged = lines.clone();
            damaged[at] = bad;
            std::fs::write(&path, damaged.join("\n") + "\n").unwrap();
            let e = CaptureFile::open(&path)
                .unwrap()
                .localize_chunked(&localizer, StartMode::Recursive, 2, CHUNK)
                .unwrap_err()
                .to_string();
            assert_eq!(e, Capture::read(&path).unwrap_err().to_string());
            assert!(e.contains(&format!(":{}:", at + 1)), "{e}");
        }
        let torn = lines.join("\n") + "\n{\"k\": 99, \"sens";
        std::fs::write(&path, torn).unwrap();
        let done = CaptureFile::open(&path)
            .unwrap()
            .localize_chunked(&localizer, StartMode::Recursive, 2, CHUNK)
            .unwrap();
        let (c, w) = Capture::read(&path).unwrap();
        assert_eq!(done.rows.len(), c.records.len());
        assert_eq!(
            done.warnings
                .iter()
                .map(|w| w.to_string())
                .collect::<Vec<_>>(),
            w.iter().map(|w| w.to_string()).collect::<Vec<_>>()
        );
        assert_eq!(done.warnings.len(), 1);
    }

    #[test]
    fn each_chunk_reads_the_lines_that_start_in_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lines.jsonl");
        write_capture(&path, &walk(0).0).unwrap();
        let header = std::fs::read(&path).unwrap();
        for body in [
            &b"a\nbb\n\nccccccccccc\nd"[..],
            b"a\nbb\n\nccccccccccc\nd\n",
            b"\n\n\n",
            b"x",
            b"",
        ] {
            std::fs::write(&path, [&header[..], body].concat()).unwrap();
            let file = CaptureFile::open(&path).unwrap();
            for bytes in 1..=12 {
                let count = body.len().div_ceil(bytes).max(1);
                let mut all = Vec::new();
                let mut ends = 0;
                for i in 0..count {
                    let mut buf = Vec::new();
                    let (lines, at_end) = file.read_chunk(i, bytes, &mut buf).unwrap();
                    let piece = &buf[lines];
                    // Whole lines: from a line start, to a line end or the
                    // file's end.
                    assert!(all.is_empty() || all.ends_with(b"\n") || piece.is_empty());
                    assert!(piece.is_empty() || piece.ends_with(b"\n") || at_end);
                    ends += usize::from(at_end);
                    all.extend_from_slice(piece);
                }
                assert_eq!(all, body, "{bytes} bytes");
                assert_eq!(ends, usize::from(!body.is_empty()), "{bytes} bytes");
            }
        }
    }

    #[test]
    fn chunks_cover_every_index_once() {
        for (len, n) in [(0, 2), (1, 2), (7, 2), (20_000, 3), (5, 8)] {
            let c = chunks(len, n);
            let flat: Vec<usize> = c.iter().flat_map(|r| r.clone()).collect();
            assert_eq!(flat, (0..len).collect::<Vec<_>>(), "{len} {n}");
        }
    }
}
