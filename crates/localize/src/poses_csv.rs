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
        let _ = write!(s, "{},", r.k);
        for v in [p.x, p.y, p.z] {
            push_fixed(s, v, 9);
            s.push(',');
        }
        for v in [r.pose.elevation_rad(), r.pose.azimuth_rad(), n.x, n.y, n.z] {
            push_fixed(s, v, 12);
            s.push(',');
        }
        push_fixed(s, r.cost, 6);
        let _ = write!(
            s,
            ",{},{},{},{},",
            r.converged, r.iterations, r.sensors_used, r.sensors_dropped,
        );
        push_scientific(s, r.bound_position_m, 4);
        s.push(',');
        push_scientific(s, r.bound_angle_rad, 4);
        s.push(',');
        push_scientific(s, r.chi2_p, 3);
        s.push('\n');
    }
}

/// `10^k` for `k ≤ 22`: every power a `u128` product with a mantissa
/// holds exactly (`2^53·10^22 < 2^127`).
const POW10_U128: [u128; 23] = {
    let mut p = [1u128; 23];
    let mut k = 1;
    while k < 23 {
        p[k] = p[k - 1] * 10;
        k += 1;
    }
    p
};

/// `|x|·10^k` rounded half to even, exactly, for finite `x` and
/// `0 ≤ k ≤ 22`; `None` where the product's integer does not fit.
fn scaled_round(x: f64, k: usize) -> Option<u128> {
    let bits = x.to_bits();
    let biased = ((bits >> 52) & 0x7ff) as i32;
    let fraction = bits & ((1u64 << 52) - 1);
    let (m, e) = if biased == 0 {
        (fraction, -1074)
    } else {
        (fraction | (1u64 << 52), biased - 1075)
    };
    let product = u128::from(m) * POW10_U128.get(k)?;
    if e >= 0 {
        // 2^52 and above: not a pose file's magnitude.
        return None;
    }
    let shift = (-e) as u32;
    if shift >= 128 {
        // product < 2^127 ≤ 2^(shift − 1): below one half.
        return Some(0);
    }
    let q = product >> shift;
    let rest = product & ((1u128 << shift) - 1);
    let half = 1u128 << (shift - 1);
    Some(if rest > half || (rest == half && q & 1 == 1) {
        q + 1
    } else {
        q
    })
}

/// Appends `x` as `format!("{x:.precision$e}")` writes it, for a finite
/// non-zero `x` whose digits come from [`scaled_round`] (about 1e-18 to
/// 1e4 here: the bounds and probabilities of a pose), the standard
/// formatter otherwise.
fn push_scientific(s: &mut String, x: f64, precision: usize) {
    let standard = |s: &mut String| {
        let _ = write!(s, "{x:.precision$e}");
    };
    if !x.is_finite() || x == 0.0 || precision > 12 {
        return standard(s);
    }
    // The decimal exponent from the binary one, then corrected: the digits
    // must be `precision + 1` after rounding.
    let mut exponent = x.abs().log10().floor() as i32;
    let lower = POW10_U128[precision];
    for _ in 0..3 {
        let k = precision as i32 - exponent;
        let Some(q) = usize::try_from(k).ok().and_then(|k| scaled_round(x, k)) else {
            return standard(s);
        };
        if q >= lower * 10 {
            exponent += 1;
        } else if q < lower {
            exponent -= 1;
        } else {
            if x.is_sign_negative() {
                s.push('-');
            }
            push_digits(s, q / lower, 1);
            if precision > 0 {
                s.push('.');
                push_digits(s, q % lower, precision);
            }
            let _ = write!(s, "e{exponent}");
            return;
        }
    }
    standard(s)
}

/// Appends `x` as `format!("{x:.decimals$}")` writes it, for up to 12
/// decimals: the exact binary value times `10^decimals`, rounded half to
/// even, in 128-bit integers where that fits (a pose file's magnitudes),
/// the standard formatter otherwise, whose exact mode was most of a batch
/// localization's formatting time.
fn push_fixed(s: &mut String, x: f64, decimals: u32) {
    // Below 2^40 (a trillion metres or units of χ²) the integer part fits
    // a `u64`; infinities and NaN are above.
    let fits = decimals <= 12 && x.abs() < (1u64 << 40) as f64;
    let Some(q) = fits.then(|| scaled_round(x, decimals as usize)).flatten() else {
        let _ = write!(s, "{x:.*}", decimals as usize);
        return;
    };
    let scale = POW10_U128[decimals as usize];
    if x.is_sign_negative() {
        s.push('-');
    }
    let _ = write!(s, "{}", (q / scale) as u64);
    if decimals > 0 {
        s.push('.');
        push_digits(s, q % scale, decimals as usize);
    }
}

/// Appends the last `count` (at most 13) decimal digits of `value`, with
/// leading zeros.
fn push_digits(s: &mut String, mut value: u128, count: usize) {
    let mut digits = [b'0'; 13];
    for d in digits[..count].iter_mut().rev() {
        *d = b'0' + (value % 10) as u8;
        value /= 10;
    }
    // ASCII digits.
    s.push_str(std::str::from_utf8(&digits[..count]).unwrap_or_default());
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
    let [bp, ba, cp, it, su, sd] = [
        "bound_position_m",
        "bound_angle_rad",
        "chi2_p",
        "iterations",
        "sensors_used",
        "sensors_dropped",
    ]
    .map(col);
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

    fn fixed(x: f64, decimals: u32) -> String {
        let mut s = String::new();
        push_fixed(&mut s, x, decimals);
        s
    }

    fn scientific(x: f64, precision: usize) -> String {
        let mut s = String::new();
        push_scientific(&mut s, x, precision);
        s
    }

    #[test]
    fn fixed_decimals_are_the_standard_formatters_at_the_edges() {
        for x in [
            0.0,
            -0.0,
            0.25,
            1.125,
            1.375,
            2.5,
            0.5e-9,
            1.5e-9,
            -1e-12,
            5e-324,
            f64::MIN_POSITIVE,
            1e-300,
            0.1,
            7.0,
            9.999_95e-5,
            9.999_5e-5,
            1e-4,
            0.999_95,
            1e22,
            1e-18,
            -3.999_999_999_5,
            999_999.999_999_999_5,
            1_099_511_627_775.9,
            1_099_511_627_776.0,
            1e20,
            f64::MAX,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ] {
            for d in [0, 1, 6, 9, 12, 13] {
                assert_eq!(fixed(x, d), format!("{x:.*}", d as usize), "{x:e} to {d}");
            }
            for p in [0, 3, 4, 12, 13] {
                assert_eq!(scientific(x, p), format!("{x:.p$e}"), "{x:e} to {p}");
            }
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(2000))]

        /// Any value, at every precision the file uses, as the standard
        /// formatter writes it.
        #[test]
        fn fixed_decimals_are_the_standard_formatters(bits in proptest::prelude::any::<u64>(), small in -10.0..10.0f64, d in 0u32..13) {
            let x = f64::from_bits(bits);
            proptest::prop_assert_eq!(fixed(x, d), format!("{x:.*}", d as usize));
            proptest::prop_assert_eq!(fixed(small, d), format!("{small:.*}", d as usize));
            // Exact ties of the last decimal: a multiple of 2^-k.
            let tie = (small * 1024.0).round() / 1024.0;
            proptest::prop_assert_eq!(fixed(tie, d), format!("{tie:.*}", d as usize));
            let p = d as usize;
            proptest::prop_assert_eq!(scientific(x, p), format!("{x:.p$e}"));
            proptest::prop_assert_eq!(scientific(small, p), format!("{small:.p$e}"));
            proptest::prop_assert_eq!(scientific(tie, p), format!("{tie:.p$e}"));
            // A bound's or a probability's magnitude.
            let bound = small.abs() * 10f64.powi((bits % 20) as i32 - 18);
            proptest::prop_assert_eq!(scientific(bound, p), format!("{bound:.p$e}"));
        }
    }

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
