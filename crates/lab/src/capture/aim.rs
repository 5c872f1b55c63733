//! The tachymeter's share of a point: aim at each of the three prisms on
//! the TX, fine-adjust onto it, measure it, and fit the TX reference pose to
//! the three coordinates (`localize::prisms::fit_reference`).
//!
//! Where the prisms are expected comes from a [`Prior`]: the previous
//! point's fitted pose (with its roll, so each prism is predicted by name),
//! or, when the TX has moved far or nothing is known yet, a coarse pose
//! from the point's own field measurement with the nominal G (about half a
//! metre and 25° off, roll unknown). With a named prediction each prism is
//! aimed at directly; otherwise one prism is searched for around the
//! predicted centre and the other two on a ring around it.
//!
//! The three prisms form an equilateral triangle, so measured coordinates
//! carry no names: they are matched to the offsets by the prediction, and
//! where the prediction cannot tell the two mirror-image labellings apart
//! (they differ by a flip of the normal and 2·0.08 m along it), the one
//! nearer the prior's position wins. Station set-up (TMC_SetStation with
//! the station of rig.toml and instrument height 0) makes E, N, H the
//! navigation frame's x, y, z.

use super::error::CaptureError;
use drivers::geocom::{GeoCom, GeoComError, ReturnCode, tmc};
use drivers::transport::Transport;
use localize::prisms::{PrismFit, fit_reference};
use nalgebra::{Rotation3, Vector3};
use std::f64::consts::{PI, TAU};

/// Hz (clockwise from north = +y, 0..2π) and V (zenith angle) from the
/// station to `p`.
pub fn direction(station: &Vector3<f64>, p: &Vector3<f64>) -> (f64, f64) {
    let d = p - station;
    let hz = d.x.atan2(d.y).rem_euclid(TAU);
    let v = d.x.hypot(d.y).atan2(d.z);
    (hz, v)
}

/// What is known of the TX before its prisms are measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prior {
    /// A fitted pose with its roll: every prism is predicted by name.
    Named(Rotation3<f64>, Vector3<f64>),
    /// A position and a normal of uncertain sign, no roll.
    Coarse {
        position_m: Vector3<f64>,
        normal: Vector3<f64>,
    },
}

/// How the prisms are searched for.
#[derive(Debug, Clone)]
pub struct AimParams {
    pub station_m: Vector3<f64>,
    /// Prism offsets in the TX body frame.
    pub prisms_body_m: [Vector3<f64>; 3],
    pub fine_adjust_rad: f64,
    pub search_rad: f64,
    pub attempts: u32,
}

/// The result of measuring one point's prisms.
#[derive(Debug, Clone)]
pub struct PrismMeasurement {
    /// The coordinates in the order of the body offsets.
    pub prisms_m: [Vector3<f64>; 3],
    pub fit: PrismFit,
    /// Searches needed because a prism was not found where it was aimed at.
    pub searches: u32,
    /// Whether the last prism was found by aiming where the two found
    /// first and the prior's normal put it (it was missed on the ring).
    /// Its coordinates are measured all the same; only the aim was derived.
    pub third_from_two: bool,
    /// Where the prisms were not named by a prediction: the mirror-image
    /// labelling (normal flipped, 2·0.08 m along it), for the caller to
    /// decide between with what else it knows (the field).
    pub mirror: Option<([Vector3<f64>; 3], PrismFit)>,
}

/// Why the prisms could not be measured, without the point (the caller
/// adds it).
#[derive(Debug)]
pub enum AimError {
    NotFound {
        prism: usize,
        reason: String,
    },
    Degenerate {
        prisms: [[f64; 3]; 3],
        reason: String,
    },
    Device(Box<CaptureError>),
}

impl From<GeoComError> for AimError {
    fn from(e: GeoComError) -> Self {
        AimError::Device(Box::new(e.into()))
    }
}

fn is_no_target(e: &GeoComError) -> bool {
    matches!(
        e.return_code(),
        Some(ReturnCode::AutNoTarget | ReturnCode::AutMultipleTargets | ReturnCode::AutTimeout)
    )
}

/// Sets the station so that E, N, H are the navigation frame's x, y, z.
pub(crate) fn set_up<T: Transport>(
    geo: &mut GeoCom<T>,
    station: &Vector3<f64>,
) -> Result<(), GeoComError> {
    geo.null_proc()?;
    geo.set_station(station.x, station.y, station.z, 0.0)
}

/// Points at `p`, locks onto the prism nearest to it within the fine-adjust
/// window (searching a growing window when there is none) and measures it.
/// `Ok(None)` when no prism was found after every attempt.
fn lock_and_measure<T: Transport>(
    geo: &mut GeoCom<T>,
    a: &AimParams,
    p: &Vector3<f64>,
    fine_rad: f64,
    search: bool,
    searches: &mut u32,
) -> Result<Option<Vector3<f64>>, GeoComError> {
    let (hz, v) = direction(&a.station_m, p);
    lock_and_measure_dir(geo, a, (hz, v), (fine_rad, fine_rad), search, searches)
}

/// [`lock_and_measure`] for a direction `(hz, v)` and a window of half
/// widths `(hz, v)`.
fn lock_and_measure_dir<T: Transport>(
    geo: &mut GeoCom<T>,
    a: &AimParams,
    (hz, v): (f64, f64),
    (half_hz, half_v): (f64, f64),
    search: bool,
    searches: &mut u32,
) -> Result<Option<Vector3<f64>>, GeoComError> {
    // Aim to a nanoradian: far finer than any total station turns (0.1 mgon
    // is 1.6 µrad), and coarse enough that the last bit of the arithmetic
    // that predicted the direction (which an optimiser may order
    // differently between builds) never reaches the wire, so a recorded
    // session replays byte for byte under any build profile.
    let to_nrad = |x: f64| (x * 1e9).round() / 1e9;
    let hz = to_nrad(hz.rem_euclid(TAU));
    let v = to_nrad(v.clamp(1e-3, PI - 1e-3));
    let (half_hz, half_v) = (to_nrad(half_hz), to_nrad(half_v));
    let attempts = if search { a.attempts.max(1) } else { 1 };
    for attempt in 0..attempts {
        geo.make_positioning(hz, v)?;
        // GeoCOM windows are full widths (±srchHz/2 around the line of
        // sight); the half-widths here are doubled on the wire.
        let found = match geo.fine_adjust(2.0 * half_hz, 2.0 * half_v) {
            Ok(()) => true,
            Err(e) if is_no_target(&e) => false,
            Err(e) => return Err(e),
        };
        let found = found || {
            if !search {
                // A probe of a ring position: nothing there is an answer.
                return Ok(None);
            }
            *searches += 1;
            let area = (a.search_rad * f64::from(1u32 << attempt.min(4))).min(PI / 2.0);
            match geo.search(2.0 * area, 2.0 * area) {
                Ok(()) => match geo.fine_adjust(2.0 * half_hz, 2.0 * half_v) {
                    Ok(()) => true,
                    Err(e) if is_no_target(&e) => false,
                    Err(e) => return Err(e),
                },
                Err(e) if is_no_target(&e) => false,
                Err(e) => return Err(e),
            }
        };
        if !found {
            continue;
        }
        geo.do_measure(tmc::DEF_DIST, tmc::AUTO_INC)?;
        match geo.get_coordinate(0, tmc::AUTO_INC) {
            Ok(c) => {
                let q = Vector3::new(c.e_m, c.n_m, c.h_m);
                if q.iter().all(|x| x.is_finite()) {
                    return Ok(Some(q));
                }
            }
            // No distance (the lock was lost): aim and measure again.
            Err(e) if e.return_code() == Some(ReturnCode::TmcDistError) => {}
            Err(e) if is_no_target(&e) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(None)
}

/// The six assignments of three measured points to the three offsets.
const PERMUTATIONS: [[usize; 3]; 6] = [
    [0, 1, 2],
    [1, 2, 0],
    [2, 0, 1],
    [0, 2, 1],
    [2, 1, 0],
    [1, 0, 2],
];

/// Fits the pose to unnamed prism coordinates: the assignment with the
/// smallest residual, and among rigid-equivalent ones (the triangle is
/// equilateral) the one whose position is nearest `near`. Also returns the
/// best assignment of the other handedness (odd permutations against even
/// ones), when it fits as well: the prisms alone cannot tell the two apart.
#[allow(clippy::type_complexity)]
pub(crate) fn fit_unnamed(
    body: &[Vector3<f64>; 3],
    measured: &[Vector3<f64>; 3],
    near: &Vector3<f64>,
) -> Option<(
    ([Vector3<f64>; 3], PrismFit),
    Option<([Vector3<f64>; 3], PrismFit)>,
)> {
    // Best per parity: (residual, distance, labelled points, fit).
    let mut best: [Option<(f64, f64, [Vector3<f64>; 3], PrismFit)>; 2] = [None, None];
    for (n, perm) in PERMUTATIONS.iter().enumerate() {
        let parity = usize::from(n >= 3);
        let m = perm.map(|i| measured[i]);
        let Some(fit) = fit_reference(body, &m) else {
            continue;
        };
        let dist = (fit.pose.position_m - near).norm();
        let better = match &best[parity] {
            None => true,
            // Residuals within a millimetre are the same fit.
            Some((res, d, _, _)) => {
                fit.rms_residual_m < res - 1e-3 || (fit.rms_residual_m < res + 1e-3 && dist < *d)
            }
        };
        if better {
            best[parity] = Some((fit.rms_residual_m, dist, m, fit));
        }
    }
    let [even, odd] = best;
    let (first, second) = match (even, odd) {
        (Some(e), Some(o)) => {
            if o.0 < e.0 - 1e-3 || (o.0 < e.0 + 1e-3 && o.1 < e.1) {
                (o, Some(e))
            } else {
                (e, Some(o))
            }
        }
        (Some(e), None) => (e, None),
        (None, Some(o)) => (o, None),
        (None, None) => return None,
    };
    let res = first.0;
    let second = second.filter(|s| s.0 < res + 1e-3).map(|s| (s.2, s.3));
    Some(((first.2, first.3), second))
}

/// Measures the three prisms of the TX.
pub fn measure_prisms<T: Transport>(
    geo: &mut GeoCom<T>,
    a: &AimParams,
    prior: &Prior,
) -> Result<PrismMeasurement, AimError> {
    let mut searches = 0;
    match prior {
        Prior::Named(rotation, position) => {
            let predicted = a.prisms_body_m.map(|b| position + rotation * b);
            if let Some(m) = named(geo, a, &predicted, &mut searches)? {
                return Ok(m);
            }
            // Not where expected (the TX moved more than a prism spacing):
            // search as if nothing were known but its position.
            let normal = rotation * Vector3::z();
            unnamed(geo, a, position, &normal, searches)
        }
        Prior::Coarse { position_m, normal } => unnamed(geo, a, position_m, normal, searches),
    }
}

/// Each prism aimed at where it is predicted; `None` when the coordinates
/// found are not three distinct prisms each near its prediction.
fn named<T: Transport>(
    geo: &mut GeoCom<T>,
    a: &AimParams,
    predicted: &[Vector3<f64>; 3],
    searches: &mut u32,
) -> Result<Option<PrismMeasurement>, AimError> {
    let spacing = min_spacing(&a.prisms_body_m);
    let mut found = [Vector3::zeros(); 3];
    for (i, p) in predicted.iter().enumerate() {
        let d = (p - a.station_m).norm().max(0.1);
        // A window that holds the predicted prism but not its neighbours.
        let fine = a.fine_adjust_rad.min(0.4 * spacing / d);
        match lock_and_measure(geo, a, p, fine, true, searches)? {
            Some(q) if (q - p).norm() < 0.5 * spacing => found[i] = q,
            _ => return Ok(None),
        }
    }
    let Some(fit) = fit_reference(&a.prisms_body_m, &found) else {
        return Ok(None);
    };
    if fit.rms_residual_m > 0.25 * spacing {
        return Ok(None);
    }
    Ok(Some(PrismMeasurement {
        prisms_m: found,
        fit,
        searches: *searches,
        third_from_two: false,
        mirror: None,
    }))
}

fn min_spacing(body: &[Vector3<f64>; 3]) -> f64 {
    let d = [
        (body[0] - body[1]).norm(),
        (body[1] - body[2]).norm(),
        (body[0] - body[2]).norm(),
    ];
    d.into_iter().fold(f64::INFINITY, f64::min).max(1e-3)
}

/// One prism searched for around the predicted centre, the other two on a
/// ring around it.
fn unnamed<T: Transport>(
    geo: &mut GeoCom<T>,
    a: &AimParams,
    position: &Vector3<f64>,
    normal: &Vector3<f64>,
    mut searches: u32,
) -> Result<PrismMeasurement, AimError> {
    let spacing = min_spacing(&a.prisms_body_m);
    let n = normal.try_normalize(1e-12).unwrap_or_else(Vector3::z);
    let centroid_body: Vector3<f64> = a.prisms_body_m.iter().sum::<Vector3<f64>>() / 3.0;
    let centre = position + n * centroid_body.z;
    let d = (centre - a.station_m).norm().max(0.1);
    let fine = a.fine_adjust_rad.min(0.4 * spacing / d);
    let first = lock_and_measure(geo, a, &centre, fine, true, &mut searches)?.ok_or_else(|| {
        AimError::NotFound {
            prism: 0,
            reason: format!(
                "no prism near ({:.2}, {:.2}, {:.2}) m after {} attempts",
                centre.x, centre.y, centre.z, a.attempts
            ),
        }
    })?;
    let mut found = vec![first];
    // The other two prisms are one side length from the first, seen at up
    // to that angle from it (less where the triangle is seen obliquely):
    // probe rings of directions around the first prism with windows that
    // leave it out. The ATR locks onto the prism nearest the line of sight.
    let (hz0, v0) = direction(&a.station_m, &first);
    let side = spacing / (first - a.station_m).norm().max(0.1);
    let sin_v = v0.sin().abs().max(0.05);
    'rings: for radius in [0.5, 0.8, 1.05, 0.3] {
        let r = radius * side;
        let half = (0.3 * side).max(1e-4);
        for step in 0..12 {
            let t = f64::from(step) * TAU / 12.0 + radius;
            let dir = (hz0 + r * t.cos() / sin_v, v0 + r * t.sin());
            let window = (half / sin_v, half);
            if let Some(p) = lock_and_measure_dir(geo, a, dir, window, false, &mut searches)? {
                if found.iter().all(|f| (f - p).norm() > 0.5 * spacing) {
                    found.push(p);
                    if found.len() == 3 {
                        break 'rings;
                    }
                }
            }
        }
    }
    let mut third_from_two = false;
    if found.len() == 2 {
        // Missed on the ring (a lock that failed where it was): two prisms
        // and the normal leave the third almost at a point. Aim there and
        // search, as for a named prism; what is found is measured.
        for c in third_candidates(&a.prisms_body_m, found[0], found[1], &n) {
            let d = (c - a.station_m).norm().max(0.1);
            let fine = a.fine_adjust_rad.min(0.4 * spacing / d);
            if let Some(p) = lock_and_measure(geo, a, &c, fine, true, &mut searches)? {
                if (p - c).norm() < 0.5 * spacing
                    && found.iter().all(|f| (f - p).norm() > 0.5 * spacing)
                {
                    found.push(p);
                    third_from_two = true;
                    break;
                }
            }
        }
    }
    if found.len() == 2 {
        // Not there either: the field's normal is poor (the nominal G can be
        // tens of degrees off). The third prism is still on a circle about
        // the line through the two; probe along it, nearest the prediction
        // first, with windows that leave the two found prisms out.
        'circle: for c in third_circle(&a.prisms_body_m, found[0], found[1], &n) {
            let dist = (c - a.station_m).norm().max(0.1);
            let (hz, v) = direction(&a.station_m, &c);
            let half = (0.3 * spacing / dist).max(1e-4);
            let sin_v = v.sin().abs().max(0.05);
            if let Some(p) =
                lock_and_measure_dir(geo, a, (hz, v), (half / sin_v, half), false, &mut searches)?
            {
                if (p - c).norm() < 0.5 * spacing
                    && found.iter().all(|f| (f - p).norm() > 0.5 * spacing)
                {
                    found.push(p);
                    third_from_two = true;
                    break 'circle;
                }
            }
        }
    }
    if found.len() < 3 {
        return Err(AimError::NotFound {
            prism: found.len(),
            reason: format!(
                "found {} of 3 prisms around ({:.2}, {:.2}, {:.2}) m",
                found.len(),
                first.x,
                first.y,
                first.z
            ),
        });
    }
    let measured = [found[0], found[1], found[2]];
    let ((prisms_m, fit), mirror) =
        fit_unnamed(&a.prisms_body_m, &measured, position).ok_or_else(|| AimError::Degenerate {
            prisms: measured.map(|p| p.into()),
            reason: "collinear".into(),
        })?;
    if fit.rms_residual_m > 0.25 * spacing {
        return Err(AimError::Degenerate {
            prisms: measured.map(|p| p.into()),
            reason: format!("rms residual {:.3} m", fit.rms_residual_m),
        });
    }
    Ok(PrismMeasurement {
        prisms_m,
        fit,
        searches,
        third_from_two,
        mirror,
    })
}

/// Points on the circles the third prism can lie on given two measured
/// ones (any normal): every 20° about the line through the two, ordered by
/// the angle from the nearest of [`third_candidates`]'s predictions.
pub(crate) fn third_circle(
    body: &[Vector3<f64>; 3],
    a: Vector3<f64>,
    b: Vector3<f64>,
    normal: &Vector3<f64>,
) -> Vec<Vector3<f64>> {
    let Some(axis) = (b - a).try_normalize(1e-9) else {
        return Vec::new();
    };
    let mut points: Vec<(f64, Vector3<f64>)> = Vec::new();
    for c in third_candidates(body, a, b, normal) {
        // The circle's centre: the foot of the prediction on the line.
        let centre = a + axis * (c - a).dot(&axis);
        let d0 = c - centre;
        let side = axis.cross(&d0);
        for step in 1..18 {
            let phi = f64::from(step) * 20f64.to_radians();
            let p = centre + d0 * phi.cos() + side * phi.sin();
            points.push((phi.min(TAU - phi), p));
        }
    }
    points.sort_by(|x, y| x.0.total_cmp(&y.0));
    let spacing = min_spacing(body);
    let mut out: Vec<Vector3<f64>> = Vec::new();
    for (_, p) in points {
        if out.iter().all(|o| (o - p).norm() > spacing / 6.0) {
            out.push(p);
        }
    }
    out
}

/// Where the third prism can be, given two measured ones (names unknown)
/// and the TX normal (sign unknown): for every pair of body offsets as long
/// as the measured pair, both orders and both signs of the normal, the
/// third offset placed by the frame the pair and the normal span. Points
/// within a third of the prism spacing of each other are one candidate.
pub(crate) fn third_candidates(
    body: &[Vector3<f64>; 3],
    a: Vector3<f64>,
    b: Vector3<f64>,
    normal: &Vector3<f64>,
) -> Vec<Vector3<f64>> {
    let spacing = min_spacing(body);
    let ab = b - a;
    let Some(e1) = ab.try_normalize(1e-9) else {
        return Vec::new();
    };
    let mut out: Vec<Vector3<f64>> = Vec::new();
    for i in 0..3 {
        for j in 0..3 {
            if i == j || ((body[j] - body[i]).norm() - ab.norm()).abs() > 0.25 * spacing {
                continue;
            }
            let k = 3 - i - j;
            let Some(f1) = (body[j] - body[i]).try_normalize(1e-9) else {
                continue;
            };
            // The body offsets lie in a plane normal to the body z axis.
            let f3 = Vector3::z();
            let f2 = f3.cross(&f1);
            for sign in [1.0, -1.0] {
                let n = sign * normal;
                let Some(e3) = (n - e1 * n.dot(&e1)).try_normalize(1e-9) else {
                    continue;
                };
                let e2 = e3.cross(&e1);
                let local = body[k] - body[i];
                let c = a + e1 * local.dot(&f1) + e2 * local.dot(&f2) + e3 * local.dot(&f3);
                if out.iter().all(|o| (o - c).norm() > spacing / 3.0) {
                    out.push(c);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests;
