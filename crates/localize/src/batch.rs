//! A whole capture localized on every core: the capture parsed in chunks
//! of lines, the points fitted (eq. 38) in chunks that each start on their
//! own, and the poses file formatted in chunks, each step on its own thread
//! per chunk (`std::thread::scope`).
//!
//! The recursive fit starts each point from the previous estimate; a chunk
//! after the first starts as the first point of a capture does, from its
//! reference where it has one, else from a search of the room. Every other
//! point is fitted exactly as [`Localizer::locate_capture`] fits it.

use crate::capture::{Capture, CaptureError, CaptureWarning};
use crate::localizer::{LocalizeError, Localizer, StartMode};
use crate::poses_csv::{PoseRow, to_csv};
use std::io::Read;
use std::path::Path;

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
    let text = std::fs::read(path).map_err(|source| CaptureError::Io {
        file: path.to_owned(),
        source,
    })?;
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
                    Capture::from_reader(header.chain(piece), path).map_err(|e| match e {
                        CaptureError::Line {
                            file,
                            line,
                            message,
                        } if line > 1 => CaptureError::Line {
                            file,
                            line: line - 2 + first_line,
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
            .map(|r| s.spawn(move || locate_records(localizer, &records[r], mode)))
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

fn locate_records(
    localizer: &Localizer,
    records: &[crate::capture::CaptureRecord],
    mode: StartMode,
) -> Result<Vec<PoseRow>, LocalizeError> {
    let mut rows: Vec<PoseRow> = Vec::with_capacity(records.len());
    for record in records {
        let reference = record.reference.as_ref().map(|r| r.pose());
        let start = match mode {
            StartMode::Reference => {
                Some(reference.ok_or(LocalizeError::NoReference { k: record.k })?)
            }
            StartMode::Recursive => rows.last().map(|r| r.pose).or(reference),
        };
        rows.push(localizer.locate(record, start.as_ref())?);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::{
        CaptureHeader, CaptureKind, CaptureRecord, HeaderSensor, SensorReading, SignalPath,
        write_capture,
    };
    use crate::testkit::{observations, office_moment_am2, office_sensor_positions, office_sigma};
    use crate::{CMatrix3, Pose, Sensor, SensorAddress};
    use nalgebra::{Rotation3, Vector3};

    /// A noise-free walk of `n` points seen by the office's sensors with
    /// G = I, and its localizer.
    fn walk(n: u32) -> (Capture, Localizer) {
        let positions = office_sensor_positions();
        let addresses: Vec<SensorAddress> = (1..=8).map(SensorAddress).collect();
        let header = CaptureHeader::new(
            CaptureKind::Trajectory,
            125e3,
            addresses
                .iter()
                .zip(&positions)
                .map(|(a, p)| HeaderSensor {
                    address: *a,
                    position_m: (*p).into(),
                    rotation_deg: [0.0; 3],
                })
                .collect(),
        );
        let records = (0..n)
            .map(|k| {
                let f = f64::from(k) / f64::from(n);
                let pose = Pose::from_angles(Vector3::new(1.5 + 3.0 * f, 2.0, 1.2), 1.0, 2.0 * f);
                let obs = observations(&positions, &pose, office_moment_am2(), &[0.4; 8], &[]);
                CaptureRecord {
                    k,
                    reference: None,
                    sensors: addresses
                        .iter()
                        .zip(&obs)
                        .map(|(a, o)| SensorReading {
                            address: *a,
                            v_rx: std::array::from_fn(|i| [o.field[i].re, o.field[i].im]),
                            path: [SignalPath::Amp; 3],
                            saturated: [false; 3],
                        })
                        .collect(),
                    extra: Default::default(),
                }
            })
            .collect();
        let localizer = Localizer {
            sensors: addresses
                .iter()
                .zip(&positions)
                .map(|(a, p)| Sensor {
                    address: *a,
                    position_m: *p,
                    rotation: Rotation3::identity(),
                    g: CMatrix3::identity(),
                    adc: None,
                })
                .collect(),
            moment_am2: office_moment_am2(),
            sigma_a_per_m: office_sigma(),
            options: Default::default(),
            search_box_m: (Vector3::zeros(), Vector3::new(7.0, 5.0, 3.0)),
            consistency_p: 1e-6,
            room: None,
        };
        (Capture { header, records }, localizer)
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

    #[test]
    fn chunks_cover_every_index_once() {
        for (len, n) in [(0, 2), (1, 2), (7, 2), (20_000, 3), (5, 8)] {
            let c = chunks(len, n);
            let flat: Vec<usize> = c.iter().flat_map(|r| r.clone()).collect();
            assert_eq!(flat, (0..len).collect::<Vec<_>>(), "{len} {n}");
        }
    }
}
