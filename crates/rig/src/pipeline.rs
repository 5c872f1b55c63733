//! The offline steps of the rig, as functions the subcommands and the tests
//! share: calibrate (eq. 36), localize (eq. 38), evaluate (eq. 39-41) and
//! the Cramér-Rao bound, each checking that the capture and the
//! configuration speak of the same sensors.

use crate::config::RigConfig;
use calib::paper::{PaperOptions, SensorStart, calibrate_capture};
use calib::{CalibrationFile, SensorCalibration};
use localize::capture::{Capture, CaptureRecord};
use localize::localizer::{Localizer, StartMode};
use localize::metrics::{angle_error_rad, position_error_m, rms};
use localize::poses_csv::PoseRow;
use localize::solver::SolverOptions;
use localize::truth::Truth;
use localize::{Pose, Sensor, SensorAddress};
use nalgebra::Vector3;
use serde::Serialize;
use std::collections::BTreeSet;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("sensor {address} is in the capture but not in {config}")]
    SensorNotConfigured {
        address: SensorAddress,
        config: String,
    },
    #[error("sensor {address} is configured but not in the capture")]
    SensorNotCaptured { address: SensorAddress },
    #[error("sensor {address} has no entry in the calibration file")]
    SensorNotCalibrated { address: SensorAddress },
    #[error("calibration")]
    Calibrate(#[from] calib::CalibrateError),
    #[error("joint calibration")]
    Joint(#[from] calib::joint::JointError),
    #[error("self-calibration")]
    SelfCal(#[from] calib::selfcal::SelfCalError),
    #[error("the joint calibration needs the prisms: rig.toml has no [tachymeter] table")]
    NoTachymeter,
    #[error("localization")]
    Localize(#[from] localize::localizer::LocalizeError),
    #[error("point k={k} has neither a truth nor a reference pose to compare with")]
    NoReference { k: u32 },
    #[error("the poses file has no row for point k={k} of the capture")]
    MissingPose { k: u32 },
    #[error("the room-aware calibration does not match rig.toml: {0}")]
    RoomCalibration(calib::joint::RoomMismatch),
}

/// The capture's sensors and the configuration's must be the same set.
pub fn check_sensors(
    config: &RigConfig,
    capture: &Capture,
    config_name: &str,
) -> Result<(), PipelineError> {
    check_header_sensors(config, &capture.header, config_name)
}

/// [`check_sensors`] from a capture's header alone.
pub fn check_header_sensors(
    config: &RigConfig,
    header: &localize::capture::CaptureHeader,
    config_name: &str,
) -> Result<(), PipelineError> {
    let configured: BTreeSet<SensorAddress> =
        config.sensors.iter().map(|s| s.sensor_address()).collect();
    let captured: BTreeSet<SensorAddress> = header.sensors.iter().map(|s| s.address).collect();
    if let Some(&address) = captured.difference(&configured).next() {
        return Err(PipelineError::SensorNotConfigured {
            address,
            config: config_name.into(),
        });
    }
    if let Some(&address) = configured.difference(&captured).next() {
        return Err(PipelineError::SensorNotCaptured { address });
    }
    Ok(())
}

/// A pose whose cost has a χ² probability below this is flagged: about one
/// good pose in a million is flagged by chance.
pub const CONSISTENCY_P: f64 = 1e-6;

/// How the sensors are calibrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationMethod {
    /// The paper's eq. (36), each sensor alone, the tachymeter poses taken
    /// as exact, and each coil weighed by the field noise σ alone, as the
    /// paper does (the file says `adc_noise_floor = false`, so a
    /// localization with it weighs as eq. 38 does).
    Paper,
    /// All G and all calibration poses at once, the prisms as a prior (calib::joint).
    Joint,
    /// As `Joint` with the room's field model as rig.toml describes it, and
    /// every sensor's position, its coils' centres and each conductor's
    /// depth estimated too (calib::joint::room), the geometry the data do
    /// not show then held (calib::joint::GeometrySelection).
    JointRoom,
    /// From the field alone (calib::selfcal); with `anchors` the capture's
    /// reference poses, where it holds some, serve as anchors: four or more
    /// seen by every sensor start G, and with a `[tachymeter]` in rig.toml
    /// their prisms enter the fit.
    SelfCal { anchors: bool },
    /// As `SelfCal` without anchors, with the room's field model as rig.toml
    /// describes it and the room's unknowns estimated as `JointRoom` does
    /// (calib::selfcal::room): every reference stripped.
    SelfCalRoom,
}

/// What a calibration found besides the file: for reports.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationReport {
    pub file: CalibrationFile,
    /// Points whose prisms disagree with the field (joint only), by k.
    pub flagged: Vec<u32>,
    /// χ² of the whole fit, its degrees of freedom and p-value (joint and
    /// self only).
    pub consistency: Option<(f64, f64, f64)>,
    /// The self-calibration's rounds, anchors whose prisms were used, and
    /// whether the anchors started G.
    pub self_calibration: Option<SelfCalSummary>,
    /// Where the joint calibration's χ² sits and what a failed test
    /// suggests (joint only).
    pub diagnosis: Option<calib::joint::diagnosis::Diagnosis>,
    /// The room-aware calibrations' bound at their refined poses, with the
    /// room's field and the uncertainty of every estimate (G, positions,
    /// coil centres, depths), from the covariance the file keeps too.
    pub room_bound: Option<BoundSummary>,
    /// Which geometry unknowns a room-aware calibration (joint or self)
    /// kept, and the tests that chose them.
    pub room_geometry: Option<calib::joint::GeometrySelection>,
}

/// How a self-calibration went, for the operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SelfCalSummary {
    pub rounds: u32,
    pub anchors_used: usize,
    pub started_from_anchors: bool,
}

/// The calibration starts of every configured sensor, with their ADC floors.
pub fn sensor_starts(config: &RigConfig) -> Vec<SensorStart> {
    let adc_error_v = dft_error_v(config);
    config
        .sensors
        .iter()
        .map(|s| SensorStart {
            address: s.sensor_address(),
            position_m: s.position(),
            g_start: s.nominal_g(),
            adc: adc_error_v.map(|e| coil_floors(s, e)),
        })
        .collect()
}

/// The paper's calibration of every configured sensor.
pub fn calibrate(config: &RigConfig, capture: &Capture) -> Result<CalibrationFile, PipelineError> {
    Ok(calibrate_with(config, capture, CalibrationMethod::Paper)?.file)
}

/// Calibrate every configured sensor by `method`.
pub fn calibrate_with(
    config: &RigConfig,
    capture: &Capture,
    method: CalibrationMethod,
) -> Result<CalibrationReport, PipelineError> {
    let starts = sensor_starts(config);
    match method {
        CalibrationMethod::Paper => {
            let sigma_alone: Vec<SensorStart> = starts
                .into_iter()
                .map(|s| SensorStart { adc: None, ..s })
                .collect();
            let fits = calibrate_capture(
                capture,
                &sigma_alone,
                config.moment_am2,
                config.sigma_a_per_m(),
                &PaperOptions::default(),
            )?;
            let mut file = CalibrationFile::new(
                "paper",
                fits.iter()
                    .map(|f| SensorCalibration::new(f.address, &f.fit.g, f.fit.cost, f.fit.points))
                    .collect(),
            );
            file.adc_noise_floor = Some(false);
            Ok(CalibrationReport::of_file(file))
        }
        CalibrationMethod::Joint => {
            let t = tachymeter(config)?;
            let joint = calib::joint::calibrate_joint(
                capture,
                &starts,
                config.moment_am2,
                config.sigma_a_per_m(),
                t.prisms_m,
                t.sigma_m,
                &calib::joint::JointOptions::default(),
            )?;
            let (problem, state) = calib::joint::diagnosis::joint_problem(
                capture,
                &starts,
                config.moment_am2,
                config.sigma_a_per_m(),
                t.prisms_m,
                t.sigma_m,
                &joint,
            );
            let addresses: Vec<SensorAddress> = starts.iter().map(|s| s.address).collect();
            let diagnosis =
                calib::joint::diagnosis::diagnose(&problem, &state, &addresses, &left_out(config));
            let mut file = joint.to_file();
            file.consistency = Some(calib::file::ConsistencyRecord {
                statistic: joint.consistency.statistic,
                dof: joint.consistency.dof,
                p_value: joint.consistency.p_value,
                rounds: 0,
                verdict: diagnosis.verdict(),
            });
            Ok(CalibrationReport {
                flagged: joint.flagged.iter().map(|f| f.k).collect(),
                consistency: Some(chi2(&joint.consistency)),
                diagnosis: Some(diagnosis),
                ..CalibrationReport::of_file(file)
            })
        }
        CalibrationMethod::JointRoom => {
            let t = tachymeter(config)?;
            let joint = calib::joint::calibrate_joint_room(
                capture,
                &starts,
                config.moment_am2,
                config.sigma_a_per_m(),
                t.prisms_m,
                t.sigma_m,
                room_terms(config),
                &calib::joint::JointOptions::default(),
            )?;
            // No diagnosis: it reads a point-dipole residual; the room
            // model's own χ² verdict is in the file.
            Ok(CalibrationReport {
                flagged: joint.flagged.iter().map(|f| f.k).collect(),
                consistency: Some(chi2(&joint.consistency)),
                room_bound: room_calibration_bound(config, capture, &joint),
                room_geometry: joint.room.as_ref().and_then(|r| r.selection.clone()),
                ..CalibrationReport::of_file(joint.to_file())
            })
        }
        CalibrationMethod::SelfCal { anchors } => {
            let options = selfcal_options(config, anchors);
            let cal = calib::selfcal::calibrate_self(
                capture,
                &starts,
                config.moment_am2,
                config.sigma_a_per_m(),
                &options,
            )?;
            Ok(CalibrationReport {
                consistency: Some(chi2(&cal.consistency)),
                self_calibration: Some(SelfCalSummary {
                    rounds: cal.rounds,
                    anchors_used: cal.anchors_used,
                    started_from_anchors: cal.started_from_anchors,
                }),
                ..CalibrationReport::of_file(cal.to_file())
            })
        }
        CalibrationMethod::SelfCalRoom => {
            let cal = calib::selfcal::room::calibrate_self_room(
                capture,
                &starts,
                config.moment_am2,
                config.sigma_a_per_m(),
                &room_terms(config),
                &selfcal_options(config, false),
            )?;
            Ok(CalibrationReport {
                consistency: Some(chi2(&cal.calibration.consistency)),
                self_calibration: Some(SelfCalSummary {
                    rounds: cal.dipole_rounds + cal.history.len() as u32,
                    anchors_used: 0,
                    started_from_anchors: false,
                }),
                room_bound: room_calibration_bound(config, capture, &cal.calibration),
                room_geometry: cal
                    .calibration
                    .room
                    .as_ref()
                    .and_then(|r| r.selection.clone()),
                ..CalibrationReport::of_file(cal.to_file())
            })
        }
    }
}

impl CalibrationReport {
    /// The report of a calibration that found nothing besides `file`.
    fn of_file(file: CalibrationFile) -> Self {
        CalibrationReport {
            file,
            flagged: Vec::new(),
            consistency: None,
            self_calibration: None,
            diagnosis: None,
            room_bound: None,
            room_geometry: None,
        }
    }
}

/// A χ² test as the report keeps it: statistic, degrees of freedom, p.
fn chi2(c: &calib::joint::ConsistencyTest) -> (f64, f64, f64) {
    (c.statistic, c.dof, c.p_value)
}

/// rig.toml's `[tachymeter]`, which the joint calibrations need.
fn tachymeter(config: &RigConfig) -> Result<&crate::config::TachymeterConfig, PipelineError> {
    config
        .tachymeter
        .as_ref()
        .ok_or(PipelineError::NoTachymeter)
}

/// The self-calibration's options for `config`: its room's box searched.
fn selfcal_options(config: &RigConfig, anchors: bool) -> calib::selfcal::SelfCalOptions {
    calib::selfcal::SelfCalOptions {
        search_box_m: Some((Vector3::zeros(), Vector3::from(config.room.size_m))),
        anchors,
        tachymeter: config.tachymeter.as_ref().filter(|_| anchors).map(|t| {
            calib::selfcal::PrismGeometry {
                prism_offsets_m: t.prisms_m,
                sigma_m: t.sigma_m,
            }
        }),
        ..Default::default()
    }
}

/// The room as the room-aware calibration starts from it: rig.toml's TX,
/// coil and conductor planes (their depths unknown), each sensor's
/// rotation, and the priors' σ (`[room] survey_sigma_m`,
/// `coil_offset_sigma_m`, or their defaults).
pub fn room_terms(config: &RigConfig) -> calib::joint::room::RoomTerms {
    use calib::joint::room::{
        DEFAULT_OFFSET_SIGMA_M, DEFAULT_SURVEY_SIGMA_M, GeometryUnknowns, RoomTerms,
    };
    RoomTerms {
        model: config.room_model(&[]),
        rotations: config
            .sensors
            .iter()
            .map(|s| localize::rotation::sensor_rotation_from_deg(s.rotation_deg))
            .collect(),
        survey_sigma_m: config.room.survey_sigma_m.unwrap_or(DEFAULT_SURVEY_SIGMA_M),
        offset_sigma_m: config
            .room
            .coil_offset_sigma_m
            .unwrap_or(DEFAULT_OFFSET_SIGMA_M),
        geometry: GeometryUnknowns::All,
    }
}

/// What rig.toml names of the room that the point-dipole calibrations
/// leave out (room.md, "What the host may know"): the conductors' planes
/// and the loops' radii, for the diagnosis of a failed χ² test.
pub fn left_out(config: &RigConfig) -> calib::joint::diagnosis::LeftOut {
    use localize::room::{CoilModel, TxModel};
    let room = config.room_model(&[]);
    calib::joint::diagnosis::LeftOut {
        conductors: room
            .conductors
            .iter()
            .map(|c| calib::joint::diagnosis::ConductorPlane {
                plane_z_m: c.plane_z_m,
                side: c.side,
            })
            .collect(),
        tx_loop_radius_m: match room.tx {
            TxModel::Loop { radius_m } => Some(radius_m),
            _ => None,
        },
        coil_loop_radius_m: match room.coil {
            CoilModel::Loop { radius_m } => Some(radius_m),
            _ => None,
        },
    }
}

/// κ·LSB, the RMS error of a node's DFT value from quantisation, V; `None`
/// where the configuration weighs by the field noise alone.
pub fn dft_error_v(config: &RigConfig) -> Option<f64> {
    config.node.adc_noise_floor.then(|| {
        localize::noise::dft_quantization_rms_lsb(
            config.frequency_hz,
            config.node.sample_rate_hz,
            config.node.dft_length as usize,
        ) * config.node.lsb_v()
    })
}

/// A sensor's ADC floors from its configured path gains.
pub fn coil_floors(
    s: &crate::config::SensorConfig,
    dft_error_v: f64,
) -> localize::noise::CoilFloors {
    let abs = |g: &[[f64; 2]; 3]| g.map(|x| x[0].hypot(x[1]));
    localize::noise::CoilFloors {
        dft_error_v,
        amp_gain_abs: abs(&s.amp_gain),
        at_gain_abs: abs(&s.at_gain),
    }
}

/// The localizer with each sensor's G: calibrated where a calibration is
/// given, else the nominal `(M_ideal·R_bn)⁻¹` of the paper's uncalibrated case.
pub fn localizer(
    config: &RigConfig,
    calibration: Option<&CalibrationFile>,
) -> Result<Localizer, PipelineError> {
    // The ADC floor enters the fit through G, which maps coil noise into the
    // field; the nominal G is 55 to 95 % off, its model error dwarfs any
    // noise, and the paper's uncalibrated case weighs by σ alone. A
    // calibration made by σ alone (the paper's) is localized by σ alone.
    let adc_error_v = calibration
        .filter(|c| c.adc_noise_floor != Some(false))
        .and(dft_error_v(config));
    let sensors = config
        .sensors
        .iter()
        .map(|s| {
            let g = match calibration {
                Some(c) => c
                    .sensor(s.sensor_address())
                    .ok_or(PipelineError::SensorNotCalibrated {
                        address: s.sensor_address(),
                    })?
                    .g(),
                None => s.nominal_g(),
            };
            // A room-aware calibration estimated where the sensor is.
            let position_m = calibration
                .and_then(|c| c.sensor(s.sensor_address()))
                .and_then(|c| c.position_m)
                .map_or_else(|| s.position(), Vector3::from);
            Ok(Sensor {
                address: s.sensor_address(),
                position_m,
                rotation: localize::rotation::sensor_rotation_from_deg(s.rotation_deg),
                g,
                adc: adc_error_v.map(|e| coil_floors(s, e)),
            })
        })
        .collect::<Result<Vec<_>, PipelineError>>()?;
    let room = room_setup(config, calibration);
    Ok(Localizer {
        sensors,
        moment_am2: config.moment_am2,
        sigma_a_per_m: config.sigma_a_per_m(),
        options: SolverOptions::default(),
        search_box_m: (Vector3::zeros(), Vector3::from(config.room.size_m)),
        consistency_p: CONSISTENCY_P,
        room: (!room.is_point_dipole()).then_some(room),
    })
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
    let calibration = calibration.map(|mut c| {
        c.conductors.clear();
        for s in &mut c.sensors {
            s.position_m = None;
            s.coil_offsets_m = None;
        }
        c
    });
    (config, calibration)
}

/// The room as the host knows it: rig.toml's TX, coil and conductor planes
/// (room.md, "What the host may know") with what a calibration estimated:
/// each conductor's depth p and each sensor's coil centres. A conductor
/// whose depth no calibration estimated is left out: its plane alone does
/// not say how much it conducts.
pub fn room_setup(
    config: &RigConfig,
    calibration: Option<&CalibrationFile>,
) -> localize::room_fit::RoomSetup {
    let estimated = |k: &crate::config::ConductorConfig| {
        calibration.and_then(|c| {
            c.conductors
                .iter()
                .find(|e| e.plane_z_m == k.plane_z_m && e.side == k.side)
        })
    };
    let mut config = config.clone();
    config.conductors.retain(|k| estimated(k).is_some());
    let depths: Vec<_> = config
        .conductors
        .iter()
        .filter_map(|k| estimated(k).map(|e| e.p()))
        .collect();
    let coil_offsets_m = calibration
        .map(|c| {
            c.sensors
                .iter()
                .filter_map(|s| Some((s.address, s.coil_offsets_m?.map(Vector3::from))))
                .collect()
        })
        .unwrap_or_default();
    localize::room_fit::RoomSetup {
        model: config.room_model(&depths),
        coil_offsets_m,
    }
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
