//! The poses file of model.md: CSV with the header
//! `k,x_m,y_m,z_m,elevation_rad,azimuth_rad,nx,ny,nz,cost,converged`,
//! followed here by `iterations,sensors_used,sensors_dropped` and the
//! Cramér-Rao bound of the pose at the estimate, `bound_position_m`,
//! `bound_angle_rad` (RMS, from the sensors and weights the fit used), and
//! `chi2_p`, the probability of a cost this high under the noise model
//! (`converged` is false where it falls below the configured level).

use crate::Pose;
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub const POSES_HEADER: &str = "k,x_m,y_m,z_m,elevation_rad,azimuth_rad,nx,ny,nz,cost,converged,iterations,sensors_used,sensors_dropped,bound_position_m,bound_angle_rad,chi2_p";

/// One estimated pose with how it was obtained.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseRow {
    pub k: u32,
    pub pose: Pose,
    pub cost: f64,
    pub converged: bool,
    pub iterations: u32,
    pub sensors_used: usize,
    /// Sensors left out of the fit because a coil was saturated.
    pub sensors_dropped: usize,
    /// Cramér-Rao bound at the estimate (RMS position, m; RMS angle, rad).
    pub bound_position_m: f64,
    pub bound_angle_rad: f64,
    /// `P(χ² ≥ 2·cost)`: how likely a cost this high is if the model holds.
    pub chi2_p: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum PosesError {
    #[error("{file}", file = .file.display())]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}:{line}: {message}", file = .file.display())]
    Line {
        file: PathBuf,
        line: usize,
        message: String,
    },
}

pub fn to_csv(rows: &[PoseRow]) -> String {
    let mut s = String::from(POSES_HEADER);
    s.push('\n');
    push_rows(&mut s, rows);
    s
}

/// Appends the lines of `rows` (no header) to `s`, as [`to_csv`] writes them.
pub fn push_rows(s: &mut String, rows: &[PoseRow]) {
    for r in rows {
        let n = r.pose.normal;
        let p = r.pose.position_m;
        let _ = writeln!(
            s,
            "{},{:.9},{:.9},{:.9},{:.12},{:.12},{:.12},{:.12},{:.12},{:.6},{},{},{},{},{:.4e},{:.4e},{:.3e}",
            r.k,
            p.x,
            p.y,
            p.z,
            r.pose.elevation_rad(),
            r.pose.azimuth_rad(),
            n.x,
            n.y,
            n.z,
            r.cost,
            r.converged,
            r.iterations,
            r.sensors_used,
            r.sensors_dropped,
            r.bound_position_m,
            r.bound_angle_rad,
            r.chi2_p
        );
    }
}

pub fn write(path: &Path, rows: &[PoseRow]) -> Result<(), PosesError> {
    std::fs::write(path, to_csv(rows)).map_err(|source| PosesError::Io {
        file: path.into(),
        source,
    })
}

pub fn read(path: &Path) -> Result<Vec<PoseRow>, PosesError> {
    let text = std::fs::read_to_string(path).map_err(|source| PosesError::Io {
        file: path.into(),
        source,
    })?;
    parse(&text, path)
}

pub fn parse(text: &str, name: &Path) -> Result<Vec<PoseRow>, PosesError> {
    let err = |line: usize, message: String| PosesError::Line {
        file: name.into(),
        line,
        message,
    };
    let mut lines = text.lines().enumerate();
    let header: Vec<&str> = match lines.next() {
        Some((_, h)) => h.split(',').map(str::trim).collect(),
        None => return Err(err(1, "empty file; expected the header row".into())),
    };
    let col = |name: &str| header.iter().position(|h| *h == name);
    let required = [
        "k",
        "x_m",
        "y_m",
        "z_m",
        "nx",
        "ny",
        "nz",
        "cost",
        "converged",
    ];
    let mut idx = [0usize; 9];
    for (i, name) in required.iter().enumerate() {
        idx[i] = col(name).ok_or_else(|| err(1, format!("the header has no column {name:?}")))?;
    }
    let optional = |name: &str| col(name);
    let (bp, ba, cp) = (
        optional("bound_position_m"),
        optional("bound_angle_rad"),
        optional("chi2_p"),
    );
    let (it, su, sd) = (
        optional("iterations"),
        optional("sensors_used"),
        optional("sensors_dropped"),
    );
    let mut rows = Vec::new();
    for (i, line) in lines {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |c: usize| {
            f.get(c)
                .copied()
                .ok_or_else(|| err(line_no, format!("missing column {}", header[c])))
        };
        let num = |c: usize| -> Result<f64, PosesError> {
            let s = get(c)?;
            s.parse::<f64>().map_err(|_| {
                err(
                    line_no,
                    format!("column {}: {s:?} is not a number", header[c]),
                )
            })
        };
        let k = get(idx[0])?
            .parse::<u32>()
            .map_err(|_| err(line_no, "column k: not a point index".into()))?;
        let normal = Vector3::new(num(idx[4])?, num(idx[5])?, num(idx[6])?);
        if normal.norm().is_nan() || normal.norm() <= 0.5 {
            return Err(err(
                line_no,
                "the normal (nx, ny, nz) is not a unit vector".into(),
            ));
        }
        let converged = match get(idx[8])? {
            "true" => true,
            "false" => false,
            other => {
                return Err(err(
                    line_no,
                    format!("column converged: {other:?} is neither true nor false"),
                ));
            }
        };
        let count = |c: Option<usize>| -> Result<u64, PosesError> {
            match c {
                Some(c) => get(c)?
                    .parse::<u64>()
                    .map_err(|_| err(line_no, format!("column {}: not a count", header[c]))),
                None => Ok(0),
            }
        };
        let real = |c: Option<usize>| -> Result<f64, PosesError> {
            match c {
                Some(c) => num(c),
                None => Ok(f64::NAN),
            }
        };
        rows.push(PoseRow {
            k,
            pose: Pose::new(
                Vector3::new(num(idx[1])?, num(idx[2])?, num(idx[3])?),
                normal,
            ),
            cost: num(idx[7])?,
            converged,
            iterations: count(it)? as u32,
            sensors_used: count(su)? as usize,
            sensors_dropped: count(sd)? as usize,
            bound_position_m: real(bp)?,
            bound_angle_rad: real(ba)?,
            chi2_p: real(cp)?,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_model_md_columns_first() {
        let rows = vec![PoseRow {
            k: 3,
            pose: Pose::from_angles(Vector3::new(1.5, 2.25, 1.0), 1.2, -0.5),
            cost: 17.25,
            converged: true,
            iterations: 4,
            sensors_used: 8,
            sensors_dropped: 0,
            bound_position_m: 1.4e-4,
            bound_angle_rad: 1.1e-4,
            chi2_p: 0.5,
        }];
        let text = to_csv(&rows);
        assert!(
            text.starts_with("k,x_m,y_m,z_m,elevation_rad,azimuth_rad,nx,ny,nz,cost,converged")
        );
        let back = parse(&text, Path::new("p.csv")).unwrap();
        assert_eq!(back.len(), 1);
        assert!((back[0].pose.position_m - rows[0].pose.position_m).norm() < 1e-9);
        assert_eq!(
            (back[0].k, back[0].converged, back[0].iterations),
            (3, true, 4)
        );
        assert!((back[0].bound_position_m / 1.4e-4 - 1.0).abs() < 1e-3);
    }

    #[test]
    fn a_bad_cell_names_its_line_and_column() {
        let text = format!("{POSES_HEADER}\n1,1,2,x,0,0,0,0,1,1,true,1,8,0,1e-4,1e-4,0.5\n");
        let err = parse(&text, Path::new("p.csv")).unwrap_err().to_string();
        assert_eq!(err, "p.csv:2: column z_m: \"x\" is not a number");
    }
}
