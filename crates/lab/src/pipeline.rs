//! The offline steps of the rig, as functions the subcommands and the tests
//! share: calibrate (eq. 36), localize (eq. 38), evaluate (eq. 39-41) and
//! the Cramér-Rao bound, each checking that the capture and the
//! configuration speak of the same sensors.

use crate::config::RigConfig;
use calib::CalibrationFile;
use localize::capture::{Capture, CaptureRecord};
use localize::localizer::{Localizer, StartMode};
use localize::metrics::{angle_error_rad, position_error_m, rms};
use localize::poses_csv::PoseRow;
use localize::truth::Truth;
use localize::{Pose, SensorAddress};
use nalgebra::Vector3;
use serde::Serialize;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("sensor {address} is in the capture but not in {config}")]
    SensorNotConfigured {
        address: SensorAddress,
        config: String,
    },
    #[error(transparent)]
    Host(#[from] calib::host::HostError),
    #[error("localization")]
    Localize(#[from] localize::localizer::LocalizeError),
    #[error("point k={k} has neither a truth nor a reference pose to compare with")]
    NoReference { k: u32 },
    #[error("the poses file has no row for point k={k} of the capture")]
    MissingPose { k: u32 },
    #[error("the room-aware calibration does not match rig.toml: {0}")]
    RoomCalibration(calib::joint::RoomMismatch),
}

pub use crate::config::{coil_floors, dft_error_v};
pub use calib::host::{CalibrationMethod, CalibrationReport, SelfCalSummary};

/// The paper's calibration of every configured sensor.
pub fn calibrate(config: &RigConfig, capture: &Capture) -> Result<CalibrationFile, PipelineError> {
    Ok(calibrate_with(config, capture, CalibrationMethod::Paper)?.file)
}

/// Calibrate every configured sensor by `method` (`calib::host::calibrate`).
pub fn calibrate_with(
    config: &RigConfig,
    capture: &Capture,
    method: CalibrationMethod,
) -> Result<CalibrationReport, PipelineError> {
    let mut report = calib::host::calibrate(&config.host(), capture, method)?;
    report.file.calibrated_for = Some(crate::belongs::calibrated_for(config));
    Ok(report)
}

/// The room as the room-aware calibration starts from it
/// (`calib::host::room_terms`).
pub fn room_terms(config: &RigConfig) -> calib::joint::RoomTerms {
    calib::host::room_terms(&config.host())
}

/// The localizer with each sensor's G: calibrated where a calibration is
/// given, else the nominal one (`calib::host::localizer`).
pub fn localizer(
    config: &RigConfig,
    calibration: Option<&CalibrationFile>,
) -> Result<Localizer, PipelineError> {
    Ok(calib::host::localizer(&config.host(), calibration)?)
}

/// The host as model.md's point dipole: rig.toml without its room, and the
/// calibration without what a room-aware calibration estimated.
pub fn point_dipole_host(
    config: &RigConfig,
    calibration: Option<CalibrationFile>,
) -> (RigConfig, Option<CalibrationFile>) {
    let mut config = config.clone();
    config.tx = None;
    config.conductors.clear();
    config.node.coil_model = Default::default();
    config.node.coil_radius_m = None;
    (config, calibration.map(CalibrationFile::without_room))
}

pub fn localize(
    config: &RigConfig,
    capture: &Capture,
    calibration: Option<&CalibrationFile>,
    mode: StartMode,
) -> Result<Vec<PoseRow>, PipelineError> {
    Ok(localizer(config, calibration)?.locate_capture(capture, mode)?)
}

/// Errors of a set of poses against the truth or the references.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    pub rmse_position_m: f64,
    pub rmse_angle_deg: f64,
    pub max_position_m: f64,
    pub points: usize,
    pub converged: usize,
    /// What the poses were compared with: `truth` or `reference`.
    pub against: &'static str,
}

/// The pose each point is compared with: the truth where given, else the
/// capture's tachymeter reference.
pub fn reference_poses(
    capture: &Capture,
    truth: Option<&Truth>,
) -> Result<Vec<(u32, Pose)>, PipelineError> {
    capture
        .records
        .iter()
        .map(|r| {
            let pose = match truth {
                Some(t) => t.point(r.k).map(|p| p.pose()),
                None => r.reference.as_ref().map(|x| x.pose()),
            };
            pose.map(|p| (r.k, p))
                .ok_or(PipelineError::NoReference { k: r.k })
        })
        .collect()
}

pub fn evaluate(
    capture: &Capture,
    poses: &[PoseRow],
    truth: Option<&Truth>,
) -> Result<Evaluation, PipelineError> {
    let refs = reference_poses(capture, truth)?;
    let (mut pos, mut ang) = (
        Vec::with_capacity(refs.len()),
        Vec::with_capacity(refs.len()),
    );
    let mut converged = 0;
    for (k, reference) in &refs {
        let row = poses
            .iter()
            .find(|p| p.k == *k)
            .ok_or(PipelineError::MissingPose { k: *k })?;
        pos.push(position_error_m(&row.pose, reference));
        ang.push(angle_error_rad(&row.pose, reference).to_degrees());
        converged += usize::from(row.converged);
    }
    Ok(Evaluation {
        rmse_position_m: rms(&pos),
        rmse_angle_deg: rms(&ang),
        max_position_m: pos.iter().copied().fold(0.0, f64::max),
        points: refs.len(),
        converged,
        against: if truth.is_some() {
            "truth"
        } else {
            "reference"
        },
    })
}

/// The Cramér-Rao bound, RMS over the points.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BoundSummary {
    /// model.md's bound: the field noise σ alone, G known.
    pub rmse_position_m: f64,
    pub rmse_angle_deg: f64,
    /// The bound with the ADC's floor on every coil as well (localize::noise),
    /// where a G to carry it into the field is known (truth or calibration).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub adc_rmse_position_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub adc_rmse_angle_deg: Option<f64>,
    /// The bound of a pose localized with the given calibration: the above
    /// plus the calibration's own uncertainty (its G covariance), with the
    /// calibrated G carrying the noise. Only for calibrations that keep
    /// their covariance (joint, self).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibrated_rmse_position_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibrated_rmse_angle_deg: Option<f64>,
    pub points: usize,
    pub at: &'static str,
}

/// The bound at each point's true (or reference) pose, from the sensors
/// that were not saturated there; with the ADC floor too where `g_of` gives
/// each sensor's G.
pub fn bound(
    config: &RigConfig,
    capture: &Capture,
    truth: Option<&Truth>,
    calibration: Option<&CalibrationFile>,
) -> Result<BoundSummary, PipelineError> {
    let at = if truth.is_some() {
        "truth"
    } else {
        "reference"
    };
    let points = record_poses(capture, truth)?;
    Ok(bound_at(config, &points, truth, calibration, at))
}

/// Each record with its truth (or reference) pose.
fn record_poses<'a>(
    capture: &'a Capture,
    truth: Option<&Truth>,
) -> Result<Vec<(&'a CaptureRecord, Pose)>, PipelineError> {
    let refs = reference_poses(capture, truth)?;
    Ok(capture
        .records
        .iter()
        .zip(refs)
        .map(|(r, (_, pose))| (r, pose))
        .collect())
}

/// [`bound`] with the room's field and every estimate's uncertainty, for a
/// room-aware calibration file (one with a `[room_covariance]`): the room
/// as rig.toml describes it and as the file estimated it. `None` for any
/// other calibration.
pub fn room_bound(
    config: &RigConfig,
    capture: &Capture,
    truth: Option<&Truth>,
    calibration: &CalibrationFile,
) -> Result<Option<BoundSummary>, PipelineError> {
    // rig.toml's sensors in the file's order.
    let configured = calibration
        .sensors
        .iter()
        .map(|s| {
            config
                .sensor(s.address)
                .ok_or(PipelineError::SensorNotConfigured {
                    address: s.address,
                    config: "rig.toml".into(),
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let surveyed = configured.iter().map(|c| c.position()).collect();
    let mut terms = room_terms(config);
    terms.rotations = configured
        .iter()
        .map(|c| localize::rotation::sensor_rotation_from_deg(c.rotation_deg))
        .collect();
    let Some(solution) = calib::joint::RoomSolution::from_file(calibration, terms, surveyed)
        .map_err(PipelineError::RoomCalibration)?
    else {
        return Ok(None);
    };
    let points = record_poses(capture, truth)?;
    let at = if truth.is_some() {
        "truth (room model)"
    } else {
        "reference (room model)"
    };
    Ok(room_bound_of(config, &points, &solution, at))
}

/// The bound at a calibration's own refined poses (a joint or a
/// self-calibration keeps them, and its G covariance): what the room allows
/// where the TX was during the calibration, localized with this calibration.
/// `None` for a calibration without refined poses.
pub fn calibration_bound(
    config: &RigConfig,
    capture: &Capture,
    calibration: &CalibrationFile,
) -> Option<BoundSummary> {
    let refined: std::collections::BTreeMap<u32, Pose> = calibration
        .poses
        .iter()
        .map(|p| {
            (
                p.k,
                Pose::from_angles(p.position_m.into(), p.elevation_rad, p.azimuth_rad),
            )
        })
        .collect();
    let points: Vec<(&CaptureRecord, Pose)> = capture
        .records
        .iter()
        .filter_map(|r| refined.get(&r.k).map(|p| (r, *p)))
        .collect();
    (!points.is_empty()).then(|| {
        bound_at(
            config,
            &points,
            None,
            Some(calibration),
            "refined calibration",
        )
    })
}

/// The bound at a room-aware calibration's refined poses with the room's
/// field as it estimated it ([`room_bound_at`]). `None` for a point-dipole
/// calibration.
pub fn room_calibration_bound(
    config: &RigConfig,
    capture: &Capture,
    calibration: &calib::joint::JointCalibration,
) -> Option<BoundSummary> {
    let records: std::collections::BTreeMap<u32, &CaptureRecord> =
        capture.records.iter().map(|r| (r.k, r)).collect();
    let points: Vec<(&CaptureRecord, Pose)> = calibration
        .poses
        .iter()
        .filter_map(|p| records.get(&p.k).map(|r| (*r, p.pose)))
        .collect();
    room_bound_at(
        config,
        &points,
        calibration,
        "refined calibration (room model)",
    )
}

/// The bound at each record's pose with a room-aware calibration's field:
/// σ alone, with the ADC floors of the paths each reading took, and with
/// those and the uncertainty of every estimate (G, positions, coil centres,
/// depths). `None` for a point-dipole calibration or where no pose has one.
pub fn room_bound_at(
    config: &RigConfig,
    points: &[(&CaptureRecord, Pose)],
    calibration: &calib::joint::JointCalibration,
    at: &'static str,
) -> Option<BoundSummary> {
    room_bound_of(config, points, &calibration.room_solution()?, at)
}

/// [`room_bound_at`] for a room-aware calibration as its bound needs it,
/// from memory or from a file (`calib::joint::RoomSolution`).
pub fn room_bound_of(
    config: &RigConfig,
    points: &[(&CaptureRecord, Pose)],
    solution: &calib::joint::RoomSolution,
    at: &'static str,
) -> Option<BoundSummary> {
    let g = &solution.g;
    let adc_error_v = dft_error_v(config);
    let (mut pos, mut ang, mut adc_pos, mut adc_ang, mut cal_pos, mut cal_ang) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let trace = |m: &nalgebra::Matrix5<f64>| {
        (
            (m[(0, 0)] + m[(1, 1)] + m[(2, 2)]).max(0.0).sqrt(),
            (m[(3, 3)] + m[(4, 4)]).max(0.0).sqrt().to_degrees(),
        )
    };
    for (record, pose) in points {
        let mut plain = Vec::new();
        let mut floored = Vec::new();
        for r in record.sensors.iter().filter(|r| !r.any_saturated()) {
            let Some(i) = solution.addresses.iter().position(|a| *a == r.address) else {
                continue;
            };
            let Some(sensor) = config.sensor(r.address) else {
                continue;
            };
            plain.push((i, None));
            floored.push((
                i,
                adc_error_v.map(|e| {
                    localize::noise::whitening(
                        &g[i],
                        config.sigma_a_per_m(),
                        &coil_floors(sensor, e).floor_v(&r.path),
                    )
                }),
            ));
        }
        let bound = |used: &[(usize, Option<localize::CMatrix3>)]| {
            solution.bound_with(pose, used, config.moment_am2, config.sigma_a_per_m())
        };
        let (Some(b), Some(f)) = (bound(&plain), bound(&floored)) else {
            continue;
        };
        let (p, a) = trace(&b.known);
        pos.push(p);
        ang.push(a);
        if adc_error_v.is_some() {
            let (p, a) = trace(&f.known);
            adc_pos.push(p);
            adc_ang.push(a);
        }
        let (p, a) = trace(&(f.known + f.calibration));
        cal_pos.push(p);
        cal_ang.push(a);
    }
    let has = |v: &Vec<f64>| (!v.is_empty()).then(|| rms(v));
    (!pos.is_empty()).then(|| BoundSummary {
        rmse_position_m: rms(&pos),
        rmse_angle_deg: rms(&ang),
        adc_rmse_position_m: has(&adc_pos),
        adc_rmse_angle_deg: has(&adc_ang),
        calibrated_rmse_position_m: has(&cal_pos),
        calibrated_rmse_angle_deg: has(&cal_ang),
        points: pos.len(),
        at,
    })
}

/// [`bound`] at each record's pose.
fn bound_at(
    config: &RigConfig,
    points: &[(&CaptureRecord, Pose)],
    truth: Option<&Truth>,
    calibration: Option<&CalibrationFile>,
    at: &'static str,
) -> BoundSummary {
    let adc_error_v = dft_error_v(config);
    let g_of = |address: SensorAddress| -> Option<localize::CMatrix3> {
        match (truth, calibration) {
            (Some(t), _) => {
                t.g.get(&address.to_string())
                    .map(localize::truth::rows_to_matrix)
            }
            (None, Some(c)) => c.sensor(address).map(|s| s.g()),
            (None, None) => None,
        }
    };
    let (mut pos, mut ang, mut adc_pos, mut adc_ang) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut adc_complete = adc_error_v.is_some();
    let covariance = calibration.and_then(CalibrationFile::covariance);
    let (mut cal_pos, mut cal_ang) = (Vec::new(), Vec::new());
    let mut cal_complete = covariance.is_some();
    for (record, pose) in points {
        let used: Vec<_> = record
            .sensors
            .iter()
            .filter(|r| !r.any_saturated())
            .filter_map(|r| config.sensor(r.address).map(|s| (r, s)))
            .collect();
        let positions: Vec<Vector3<f64>> = used.iter().map(|(_, s)| s.position()).collect();
        if let Some(b) =
            localize::bound::pose_bound(&positions, pose, config.moment_am2, config.sigma_a_per_m())
        {
            pos.push(b.position_m);
            ang.push(b.angle_rad.to_degrees());
        }
        if let (Some(cov), Some(cal)) = (&covariance, calibration) {
            let sensors: Option<Vec<calib::joint::BoundSensor>> = used
                .iter()
                .map(|(r, s)| {
                    let g = cal.sensor(r.address)?.g();
                    let whitening = adc_error_v.map(|e| {
                        localize::noise::whitening(
                            &g,
                            config.sigma_a_per_m(),
                            &coil_floors(s, e).floor_v(&r.path),
                        )
                    });
                    Some(calib::joint::BoundSensor {
                        address: r.address,
                        position_m: s.position(),
                        g,
                        whitening,
                    })
                })
                .collect();
            match sensors.and_then(|b| {
                calib::joint::bound_with_calibration(
                    &b,
                    cov,
                    pose,
                    config.moment_am2,
                    config.sigma_a_per_m(),
                )
                .ok()
            }) {
                Some(b) => {
                    cal_pos.push(b.total.position_m);
                    cal_ang.push(b.total.angle_rad.to_degrees());
                }
                None => cal_complete = false,
            }
        }
        let Some(e) = adc_error_v else { continue };
        let whitened: Option<Vec<_>> = used
            .iter()
            .map(|(r, s)| {
                let g = g_of(r.address)?;
                Some((
                    s.position(),
                    localize::noise::whitening(
                        &g,
                        config.sigma_a_per_m(),
                        &coil_floors(s, e).floor_v(&r.path),
                    ),
                ))
            })
            .collect();
        match whitened
            .and_then(|w| localize::bound::pose_bound_whitened(&w, pose, config.moment_am2))
        {
            Some(b) => {
                adc_pos.push(b.position_m);
                adc_ang.push(b.angle_rad.to_degrees());
            }
            None => adc_complete = false,
        }
    }
    let adc = adc_complete && !adc_pos.is_empty();
    BoundSummary {
        rmse_position_m: rms(&pos),
        rmse_angle_deg: rms(&ang),
        adc_rmse_position_m: adc.then(|| rms(&adc_pos)),
        adc_rmse_angle_deg: adc.then(|| rms(&adc_ang)),
        calibrated_rmse_position_m: cal_complete.then(|| rms(&cal_pos)),
        calibrated_rmse_angle_deg: cal_complete.then(|| rms(&cal_ang)),
        points: pos.len(),
        at,
    }
}
