//! The calibrations and the localizer of a host (`localize::host`): each
//! calibration method as one call on the host's description of the lab and
//! a capture, with what it found besides the file (the joint calibration's
//! diagnosis, the self-calibration's rounds, the room's geometry), the
//! localizer with a calibration's G and room estimates, and the choice
//! between a symmetric prism mount's two labellings by the field.

use crate::SensorCalibration;
use crate::file::CalibrationFile;
use crate::joint::{
    self, ConsistencyTest, GeometrySelection, JointCalibration, JointError, JointOptions,
    RoomTerms, diagnosis,
};
use crate::paper::{CalibrateError, PaperOptions, SensorStart, calibrate_capture};
use crate::selfcal::{self, SelfCalError, SelfCalOptions};
use localize::capture::{Capture, Reference};
use localize::host::Host;
use localize::localizer::Localizer;
use localize::room::{CoilModel, TxModel};
use localize::room_fit::RoomSetup;
use localize::solver::{FitProblem, SolverOptions, cost};
use localize::{Sensor, SensorAddress};
use nalgebra::Vector3;

/// Why a host's calibration or localizer could not be made.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    #[error("calibration")]
    Calibrate(#[from] CalibrateError),
    #[error("joint calibration")]
    Joint(#[from] JointError),
    #[error("self-calibration")]
    SelfCal(#[from] SelfCalError),
    #[error("the joint calibration needs the prisms: rig.toml has no [tachymeter] table")]
    NoTachymeter,
    #[error("sensor {address} has no entry in the calibration file")]
    SensorNotCalibrated { address: SensorAddress },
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
    /// All G and all calibration poses at once, the prisms as a prior
    /// ([`crate::joint`]).
    Joint,
    /// As `Joint` with the room's field model as the host describes it,
    /// and every sensor's position, its coils' centres and each
    /// conductor's depth estimated too, the geometry the data do not show
    /// then held ([`GeometrySelection`]).
    JointRoom,
    /// From the field alone ([`crate::selfcal`]); with `anchors` the
    /// capture's reference poses, where it holds some, serve as anchors:
    /// four or more seen by every sensor start G, and with the host's
    /// tachymeter their prisms enter the fit.
    SelfCal { anchors: bool },
    /// As `SelfCal` without anchors, with the room's field model and the
    /// room's unknowns estimated as `JointRoom` does
    /// ([`crate::selfcal::room`]): every reference stripped.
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
    /// suggests (the point-dipole joint calibration only).
    pub diagnosis: Option<diagnosis::Diagnosis>,
    /// The room-aware calibration (joint or self) as solved, for its bound
    /// at its refined poses with the uncertainty of every estimate.
    pub room_calibration: Option<JointCalibration>,
    /// Which geometry unknowns a room-aware calibration kept, and the tests
    /// that chose them.
    pub room_geometry: Option<GeometrySelection>,
}

/// How a self-calibration went, for the operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SelfCalSummary {
    pub rounds: u32,
    pub anchors_used: usize,
    pub started_from_anchors: bool,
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
            room_calibration: None,
            room_geometry: None,
        }
    }

    /// The report of a room-aware calibration `c` (joint or self).
    fn of_room(file: CalibrationFile, c: JointCalibration) -> Self {
        CalibrationReport {
            consistency: Some(chi2(&c.consistency)),
            room_geometry: c.room.as_ref().and_then(|r| r.selection.clone()),
            room_calibration: Some(c),
            ..Self::of_file(file)
        }
    }
}

/// The calibration starts of every sensor of `host`, with their ADC floors
/// where the host weighs by them.
pub fn sensor_starts(host: &Host) -> Vec<SensorStart> {
    host.sensors
        .iter()
        .map(|s| SensorStart {
            address: s.address,
            position_m: s.position_m,
            g_start: s.nominal_g,
            adc: host.adc(s),
        })
        .collect()
}

/// The room as the room-aware calibration starts from it: the host's TX,
/// coil and conductor planes (their depths unknown), each sensor's
/// rotation, and the priors' σ (the host's, or their defaults).
pub fn room_terms(host: &Host) -> RoomTerms {
    RoomTerms {
        model: host.room.clone(),
        rotations: host.sensors.iter().map(|s| s.rotation).collect(),
        survey_sigma_m: host.survey_sigma_m.unwrap_or(joint::DEFAULT_SURVEY_SIGMA_M),
        offset_sigma_m: host
            .coil_offset_sigma_m
            .unwrap_or(joint::DEFAULT_OFFSET_SIGMA_M),
        geometry: joint::GeometryUnknowns::All,
    }
}

/// Calibrate every sensor of `host` from `capture` by `method`.
pub fn calibrate(
    host: &Host,
    capture: &Capture,
    method: CalibrationMethod,
) -> Result<CalibrationReport, HostError> {
    let starts = sensor_starts(host);
    let tachymeter = || host.tachymeter.as_ref().ok_or(HostError::NoTachymeter);
    let (moment, sigma) = (host.moment_am2, host.sigma_a_per_m);
    match method {
        CalibrationMethod::Paper => {
            let sigma_alone: Vec<SensorStart> = starts
                .into_iter()
                .map(|s| SensorStart { adc: None, ..s })
                .collect();
            let fits = calibrate_capture(
                capture,
                &sigma_alone,
                moment,
                sigma,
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
            let t = tachymeter()?;
            let (joint, diagnosis) = joint::calibrate_joint_diagnosed(
                capture,
                &starts,
                (moment, sigma),
                (t.prisms_m, t.sigma_m),
                &JointOptions::default(),
                &left_out(host),
            )?;
            let mut file = joint.to_file();
            file.consistency = Some(crate::file::ConsistencyRecord {
                verdict: diagnosis.verdict(),
                ..selfcal::consistency_record(&joint.consistency, 0)
            });
            Ok(CalibrationReport {
                flagged: joint.flagged.iter().map(|f| f.k).collect(),
                consistency: Some(chi2(&joint.consistency)),
                diagnosis: Some(diagnosis),
                ..CalibrationReport::of_file(file)
            })
        }
        CalibrationMethod::JointRoom => {
            let t = tachymeter()?;
            let joint = joint::calibrate_joint_room(
                capture,
                &starts,
                moment,
                sigma,
                t.prisms_m,
                t.sigma_m,
                room_terms(host),
                &JointOptions::default(),
            )?;
            // No diagnosis: it reads a point-dipole residual; the room
            // model's own χ² verdict is in the file.
            Ok(CalibrationReport {
                flagged: joint.flagged.iter().map(|f| f.k).collect(),
                ..CalibrationReport::of_room(joint.to_file(), joint)
            })
        }
        CalibrationMethod::SelfCal { anchors } => {
            let cal = selfcal::calibrate_self(
                capture,
                &starts,
                moment,
                sigma,
                &selfcal_options(host, anchors),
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
            let cal = selfcal::room::calibrate_self_room(
                capture,
                &starts,
                moment,
                sigma,
                &room_terms(host),
                &selfcal_options(host, false),
            )?;
            Ok(CalibrationReport {
                self_calibration: Some(SelfCalSummary {
                    rounds: cal.dipole_rounds + cal.history.len() as u32,
                    anchors_used: 0,
                    started_from_anchors: false,
                }),
                ..CalibrationReport::of_room(cal.to_file(), cal.calibration)
            })
        }
    }
}

/// A χ² test as the report keeps it: statistic, degrees of freedom, p.
fn chi2(c: &ConsistencyTest) -> (f64, f64, f64) {
    (c.statistic, c.dof, c.p_value)
}

/// The self-calibration's options for `host`: its room's box searched.
fn selfcal_options(host: &Host, anchors: bool) -> SelfCalOptions {
    SelfCalOptions {
        search_box_m: Some(host.search_box_m()),
        anchors,
        tachymeter: host
            .tachymeter
            .as_ref()
            .filter(|_| anchors)
            .map(|t| selfcal::PrismGeometry {
                prism_offsets_m: t.prisms_m,
                sigma_m: t.sigma_m,
            }),
        ..Default::default()
    }
}

/// What the host names of the room that the point-dipole calibrations
/// leave out (room.md, "What the host may know"): the conductors' planes
/// and the loops' radii, for the diagnosis of a failed χ² test.
fn left_out(host: &Host) -> diagnosis::LeftOut {
    diagnosis::LeftOut {
        conductors: host
            .room
            .conductors
            .iter()
            .map(|c| diagnosis::ConductorPlane {
                plane_z_m: c.plane_z_m,
                side: c.side,
            })
            .collect(),
        tx_loop_radius_m: match host.room.tx {
            TxModel::Loop { radius_m } => Some(radius_m),
            _ => None,
        },
        coil_loop_radius_m: match host.room.coil {
            CoilModel::Loop { radius_m } => Some(radius_m),
            _ => None,
        },
    }
}

/// The localizer with each sensor's G: calibrated where a calibration is
/// given, else the nominal `(M_ideal·R_bn)⁻¹` of the paper's uncalibrated
/// case; with the room as far as the host and the calibration know it
/// ([`room_setup`]).
pub fn localizer(
    host: &Host,
    calibration: Option<&CalibrationFile>,
) -> Result<Localizer, HostError> {
    // The ADC floor enters the fit through G, which maps coil noise into the
    // field; the nominal G is 55 to 95 % off, its model error dwarfs any
    // noise, and the paper's uncalibrated case weighs by σ alone. A
    // calibration made by σ alone (the paper's) is localized by σ alone.
    let floors = calibration.is_some_and(|c| c.adc_noise_floor != Some(false));
    let sensors = host
        .sensors
        .iter()
        .map(|s| {
            let calibrated = calibration.map(|c| c.sensor(s.address));
            let g = match calibrated {
                Some(c) => c
                    .ok_or(HostError::SensorNotCalibrated { address: s.address })?
                    .g(),
                None => s.nominal_g,
            };
            // A room-aware calibration estimated where the sensor is.
            let position_m = calibrated
                .flatten()
                .and_then(|c| c.position_m)
                .map_or(s.position_m, Vector3::from);
            Ok(Sensor {
                address: s.address,
                position_m,
                rotation: s.rotation,
                g,
                adc: host.adc(s).filter(|_| floors),
            })
        })
        .collect::<Result<Vec<_>, HostError>>()?;
    let room = room_setup(host, calibration);
    Ok(Localizer {
        sensors,
        moment_am2: host.moment_am2,
        sigma_a_per_m: host.sigma_a_per_m,
        options: SolverOptions::default(),
        search_box_m: host.search_box_m(),
        consistency_p: CONSISTENCY_P,
        room: (!room.is_point_dipole()).then_some(room),
    })
}

/// The room as the host knows it: its TX, coil and conductor planes
/// (room.md, "What the host may know") with what a calibration estimated:
/// each conductor's depth p and each sensor's coil centres. A conductor
/// whose depth no calibration estimated is left out: its plane alone does
/// not say how much it conducts.
pub fn room_setup(host: &Host, calibration: Option<&CalibrationFile>) -> RoomSetup {
    let mut model = host.room.clone();
    model.conductors = model
        .conductors
        .into_iter()
        .filter_map(|mut k| {
            let estimated = calibration?
                .conductors
                .iter()
                .find(|e| e.plane_z_m == k.plane_z_m && e.side == k.side)?;
            k.p_m = estimated.p();
            Some(k)
        })
        .collect();
    let coil_offsets_m = calibration
        .map(|c| {
            c.sensors
                .iter()
                .filter_map(|s| Some((s.address, s.coil_offsets_m?.map(Vector3::from))))
                .collect()
        })
        .unwrap_or_default();
    RoomSetup {
        model,
        coil_offsets_m,
    }
}

/// How a capture's open prism labellings were decided ([`resolve_labels`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Labelling {
    /// Points that carried an open labelling.
    pub open: usize,
    /// Points swapped to the other labelling.
    pub swapped: usize,
}

/// Decides which of the two labellings of unnamed prisms is the TX's, per
/// point whose labelling the capture left open
/// (`localize::capture::MIRROR_KEY`).
///
/// Three identical prisms in an equilateral triangle (the office mount) fit
/// a measurement two ways: the true pose, and the mirror labelling with the
/// normal flipped and the position 2·0.08 m along it. The tachymeter cannot
/// tell them apart, and neither can the field through the nominal G. Each
/// point is decided by the field through a calibrated G (the paper's),
/// alternating with calibration until no point changes or `max_rounds` have
/// run (each G is fitted from the points, and each point judged by every G,
/// so a majority of right labels pulls the wrong ones over).
pub fn resolve_labels(
    host: &Host,
    capture: &mut Capture,
    max_rounds: u32,
) -> Result<Labelling, HostError> {
    let open = capture
        .records
        .iter()
        .filter(|r| r.mirror_prisms_m().is_some())
        .count();
    let mut swapped = 0;
    // Costs of the current labelling by the latest G: points far above the
    // median (likely still wrong) are left out of the next G.
    let mut costs: Vec<f64> = Vec::new();
    for _ in 0..max_rounds * u32::from(open > 0) {
        let mut trusted = capture.clone();
        if costs.len() == capture.records.len() {
            let mut sorted: Vec<f64> = costs.iter().copied().filter(|c| c.is_finite()).collect();
            sorted.sort_by(f64::total_cmp);
            let median = sorted
                .get(sorted.len() / 2)
                .copied()
                .unwrap_or(f64::INFINITY);
            // Points without a cost (no reference) stay: calibration
            // decides what to do with them.
            let mut keep = costs.iter().map(|&c| !c.is_finite() || c <= 4.0 * median);
            trusted.records.retain(|_| keep.next().unwrap_or(true));
        }
        let calibration = calibrate(host, &trusted, CalibrationMethod::Paper)?.file;
        let localizer = localizer(host, Some(&calibration))?;
        let mut changed = 0;
        costs.clear();
        for record in &mut capture.records {
            costs.push(f64::INFINITY);
            let Some(current) = record.reference.clone() else {
                continue;
            };
            let Ok(po) = localizer.observations(record) else {
                continue;
            };
            let problem = FitProblem {
                observations: &po.observations,
                moment_am2: localizer.moment_am2,
                sigma_a_per_m: localizer.sigma_a_per_m,
            };
            let c_current = cost(&problem, &current.pose());
            let last = costs.len() - 1;
            costs[last] = c_current;
            let Some(other) = record.mirror_prisms_m().and_then(|m| reference_of(host, m)) else {
                continue;
            };
            let c_other = cost(&problem, &other.pose());
            if c_other < c_current {
                costs[last] = c_other;
                record.swap_labelling(other);
                changed += 1;
            }
        }
        swapped += changed;
        if changed == 0 {
            break;
        }
    }
    Ok(Labelling { open, swapped })
}

/// The reference pose of `prisms` labelled as the host's tachymeter lists
/// its prisms.
fn reference_of(host: &Host, prisms: [[f64; 3]; 3]) -> Option<Reference> {
    let body = host.tachymeter.as_ref()?.prisms_m.map(Vector3::from);
    let fit = localize::prisms::fit_reference(&body, &prisms.map(Vector3::from))?;
    Some(Reference {
        position_m: fit.pose.position_m.into(),
        elevation_rad: fit.pose.elevation_rad(),
        azimuth_rad: fit.pose.azimuth_rad(),
        prisms_m: prisms,
    })
}
