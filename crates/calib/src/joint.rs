//! Joint maximum-likelihood calibration: every sensor's G and every
//! calibration pose estimated together from the field measurements and the
//! tachymeter's prism coordinates.
//!
//! The paper's calibration, eq. (36), takes the tachymeter's poses as exact.
//! With three prisms 12 cm from the TX axis measured to 3 mm, each reference
//! orientation is off by about 1.7°, and that, not the field noise, limits
//! the calibrated system. The field of eight sensors pins each calibration
//! pose far better than the prisms do, so here the poses are unknowns
//! (6 DoF each: the prisms see the roll) with the prisms as their
//! observations, next to the field residuals of eq. (36) with the phases
//! removed by eq. (42). The tachymeter becomes a prior instead of the limit.
//!
//! The steps of [`calibrate_joint`]:
//! 1. start: G from the paper's calibration ([`crate::paper`]), each pose
//!    from a rigid fit of its prisms (`localize::prisms::fit_reference`);
//! 2. a screening solve with a heavy-tailed (Cauchy) loss on each point's
//!    prism block, so that a mis-sighted prism or a bumped TX hardly pulls;
//! 3. each point's prism residual tested against χ² with 9 degrees of
//!    freedom at a false-alarm probability of 1e-4 per point; the points that
//!    fail are reported and their prisms dropped (the field alone then fixes
//!    their pose, all but the roll);
//! 4. the maximum-likelihood solve (plain least squares) on what is left,
//!    re-tested until no further point fails;
//! 5. the covariance of all G (18 per sensor, in the per-sensor phase gauge
//!    of `paper.rs`) and of each pose, from the inverse Fisher information.
//!
//! Where the sensors carry ADC floors (`SensorStart::adc`), each field
//! residual is whitened by the covariance `σ²I + G·diag(s²)·Gᴴ` of its field
//! estimate (`localize::noise`), as in the paper's calibration: the 12-bit
//! quantisation leaves about ten times σ on a divider-path coil, and a
//! calibration that ignores it weighs those coils as if they were a hundred
//! times better than they are.
//!
//! In a real room (room.md) [`calibrate_joint_room`] solves the same
//! problem with `localize::room`'s field model and the room's unknowns
//! beside G: every sensor's position, its three coil centres and each
//! conductor's depth p, with priors where the data cannot fix them
//! ([`room`] says which and why), and keeps only the geometry the data
//! show ([`GeometrySelection`]). Each estimate has its σ in the file, with
//! the covariance of all of them, and [`RoomSolution::bound_with`] is the
//! bound over all of them, from memory or from the file.
//!
//! The joint problem is in [`problem`], its residual blocks and χ² test in
//! [`residuals`], and the solver in [`sparse_lm`]: a Levenberg-Marquardt
//! (`localize::lm`) with the poses eliminated by the Schur complement.
//! [`bound`] turns the G covariance into the bound of a trajectory pose that
//! includes the calibration's uncertainty; [`diagnosis`] says why a fit
//! fails its χ² test. The self-calibration solves the
//! same problem without prisms and reports its sensors through
//! [`SolvedSensors`], [`in_reported_gauge`] and [`sensors_file`].

pub mod bound;
pub mod chi2;
pub(crate) mod diagnosis;
mod normal;
pub(crate) mod problem;
pub(crate) mod residuals;
pub(crate) mod room;
pub(crate) mod sparse_lm;
#[cfg(any(test, feature = "test-support"))]
pub mod synthetic;

pub use bound::{BoundError, BoundSensor, CalibratedBound, GCovariance, bound_with_calibration};
pub use diagnosis::{ConductorPlane, Diagnosis, Share, Suspect};
pub(crate) use problem::{FieldReading, JointProblem, JointState, Loss, PointData, PoseState};
pub use problem::{ScalePin, SolveError, SolveOptions};
pub(crate) use residuals::BlockResiduals;
pub use residuals::{ConsistencyTest, whitening};
pub use room::{
    DEFAULT_OFFSET_SIGMA_M, DEFAULT_SURVEY_SIGMA_M, GeometryUnknowns, RoomBound, RoomCovariance,
    RoomState, RoomTerms, centres_covariance, geometry_block,
};

// The file's room covariance is laid out as the room solver's unknowns.
const _: () = assert!(
    room::SENSOR_PARAMS == crate::file::ROOM_SENSOR_PARAMETERS
        && room::CONDUCTOR_PARAMS == crate::file::ROOM_CONDUCTOR_PARAMETERS
);

use crate::file::{CalibrationFile, FlaggedCalibrationPoint, PoseCalibration, SensorCalibration};
use crate::paper::{CalibrateError, PaperOptions, SensorStart, calibrate_capture};
use localize::capture::{Capture, CaptureRecord};
use localize::prisms::fit_reference;
use localize::{CMatrix3, Pose, SensorAddress};
use nalgebra::{Matrix6, Rotation3, Vector3};
use problem::{G_PARAMS, Mat18};
use residuals::block_residuals;

/// Settings of the joint calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointOptions {
    /// The paper's calibration that gives the start.
    pub paper: PaperOptions,
    pub solver: SolveOptions,
    /// c² of the Cauchy loss on each point's prism χ² in the screening
    /// solve (the χ² of a good point is about 8).
    pub prism_loss_scale: f64,
    /// The probability that the prism test flags a good point (per point).
    pub false_alarm_probability: f64,
    /// How many times at most the points are re-tested after a solve.
    pub max_screening_rounds: u32,
    /// The room-aware calibration keeps a simpler set of geometry unknowns
    /// where the likelihood-ratio test against every unknown passes at this
    /// level ([`GeometrySelection`]); 0 keeps every unknown.
    pub room_model_test_probability: f64,
}

impl Default for JointOptions {
    fn default() -> Self {
        Self {
            paper: PaperOptions::default(),
            solver: SolveOptions::default(),
            prism_loss_scale: 9.0,
            false_alarm_probability: 1e-4,
            max_screening_rounds: 4,
            room_model_test_probability: 0.01,
        }
    }
}

/// One sensor's result.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSensor {
    pub address: SensorAddress,
    pub position_m: Vector3<f64>,
    /// In the gauge `Im tr(G_startᴴ G) = 0`, `Re > 0`.
    pub g: CMatrix3,
    /// Covariance of the 18 parameters `Re, Im` of `G[r][c]` (row-major), in
    /// the gauge; the cross-sensor blocks are in
    /// [`JointCalibration::covariance`].
    pub covariance: Mat18,
    /// `Σ_k min_α ‖G V − H e^{jα}‖² / σ²` at the refined poses (model.md).
    pub residual: f64,
    /// Points used.
    pub points: usize,
    /// Points left out for a saturated coil.
    pub saturated_points: usize,
}

/// A calibration pose after the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefinedPose {
    pub k: u32,
    pub pose: Pose,
    /// The roll ρ of `R_TX = Rz(φ)·Ry(θ)·Rz(ρ)`; the tachymeter's when the
    /// point's prisms were dropped (the field does not see it).
    pub roll_rad: f64,
    pub rotation: Rotation3<f64>,
    /// Distance from the tachymeter's pose (the rigid fit of the prisms), m.
    pub moved_m: f64,
    /// Angle of the rotation between the tachymeter's `R_TX` and this one.
    pub turned_rad: f64,
    /// Whether the prisms took part in the final fit.
    pub prisms_used: bool,
    /// `Σ_i ‖r + R b_i − p_i‖² / σ_p²` at this pose.
    pub prism_chi2: f64,
    /// Covariance in the local coordinates `(r, δ)`, `R = R̂·exp([δ]×)`.
    pub covariance: Matrix6<f64>,
}

/// Why a point's prisms were not used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FlagReason {
    /// The prisms disagree with the pose the field gives (a mis-sighted
    /// prism, a TX bumped between sighting and measuring).
    PrismsDisagree { threshold: f64 },
    /// The measured prisms do not determine a rotation (collinear).
    DegeneratePrisms,
}

impl std::fmt::Display for FlagReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::PrismsDisagree { threshold } => write!(
                f,
                "the prisms disagree with the field's pose (χ² above {threshold:.1}, 9 dof)"
            ),
            Self::DegeneratePrisms => f.write_str("the measured prisms are collinear"),
        }
    }
}

/// A point whose prisms were dropped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlaggedPoint {
    pub k: u32,
    /// The prism χ² when it was flagged.
    pub prism_chi2: f64,
    /// `P(χ²_9 > prism_chi2)`.
    pub p_value: f64,
    /// Each prism's distance from where the fitted pose puts it, m.
    pub prism_residual_m: [f64; 3],
    pub reason: FlagReason,
}

/// The result of [`calibrate_joint`].
#[derive(Debug, Clone, PartialEq)]
pub struct JointCalibration {
    pub sensors: Vec<JointSensor>,
    pub poses: Vec<RefinedPose>,
    pub flagged: Vec<FlaggedPoint>,
    /// Of all G, sensor after sensor as in `sensors`.
    pub covariance: GCovariance,
    /// `Σ_sensors residual + Σ_points prism χ²` of what was used.
    pub cost: f64,
    pub field_cost: f64,
    pub prism_cost: f64,
    pub consistency: ConsistencyTest,
    /// Levenberg-Marquardt iterations over all solves.
    pub iterations: u32,
    /// The last solve met a stopping rule.
    pub converged: bool,
    /// Points without a reference, left out.
    pub unreferenced_points: usize,
    /// What the room-aware calibration estimated of the room
    /// ([`calibrate_joint_room`]); `None` for the point dipole.
    pub room: Option<RoomEstimate>,
}

/// One sensor's room unknowns as estimated, with their σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorRoomEstimate {
    pub address: SensorAddress,
    /// The surveyed position plus the estimated correction.
    pub position_m: Vector3<f64>,
    pub position_sigma_m: Vector3<f64>,
    /// The correction alone (surveyed → estimated).
    pub correction_m: Vector3<f64>,
    /// Each coil's centre, body frame, relative to `position_m`.
    pub coil_offsets_m: [Vector3<f64>; 3],
    pub coil_offsets_sigma_m: [Vector3<f64>; 3],
}

/// One conductor's estimated depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConductorEstimate {
    pub plane_z_m: f64,
    pub side: localize::room::Side,
    pub p_m: localize::Complex64,
    /// σ of `Re p` and `Im p`.
    pub p_sigma_m: [f64; 2],
}

/// The room as a room-aware calibration estimated it.
#[derive(Debug, Clone, PartialEq)]
pub struct RoomEstimate {
    /// In the order of the calibration's sensors.
    pub sensors: Vec<SensorRoomEstimate>,
    pub conductors: Vec<ConductorEstimate>,
    /// The χ² of the priors on the corrections and offsets (part of the
    /// consistency statistic).
    pub prior_chi2: f64,
    /// The solution itself, for [`JointCalibration::room_solution`].
    pub terms: room::RoomTerms,
    pub surveyed_m: Vec<Vector3<f64>>,
    pub state: room::RoomState,
    pub covariance: room::RoomCovariance,
    /// How the geometry unknowns were chosen, where they were.
    pub selection: Option<GeometrySelection>,
}

/// A room-aware calibration as its bound needs it: per sensor (in
/// `addresses`' order) its surveyed position and G, the room's terms and
/// estimates, and the covariance of every reduced unknown
/// ([`room::RoomCovariance::reduced`]). A calibration in memory gives one
/// ([`JointCalibration::room_solution`]), and so does a calibration file
/// with rig.toml's room ([`RoomSolution::from_file`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RoomSolution {
    pub addresses: Vec<SensorAddress>,
    pub terms: room::RoomTerms,
    pub surveyed_m: Vec<Vector3<f64>>,
    pub g: Vec<CMatrix3>,
    pub state: room::RoomState,
    pub covariance: nalgebra::DMatrix<f64>,
}

impl RoomSolution {
    /// From a calibration file with a `[room_covariance]`, the room's terms
    /// as rig.toml describes it (its conductors in the file's order, as a
    /// room-aware calibration writes them) and each sensor's surveyed
    /// position, in the file's sensor order. `None` where the file has no
    /// room covariance; an error where file and room disagree.
    pub fn from_file(
        file: &CalibrationFile,
        terms: room::RoomTerms,
        surveyed_m: Vec<Vector3<f64>>,
    ) -> Result<Option<Self>, RoomMismatch> {
        let Some(covariance) = file.room_covariance() else {
            return Ok(None);
        };
        let ns = file.sensors.len();
        if surveyed_m.len() != ns || terms.rotations.len() != ns {
            return Err(RoomMismatch::Sensors {
                sensors: ns,
                surveyed: surveyed_m.len(),
                rotations: terms.rotations.len(),
            });
        }
        let conductors = &terms.model.conductors;
        let same = conductors.len() == file.conductors.len()
            && conductors
                .iter()
                .zip(&file.conductors)
                .all(|(a, b)| a.plane_z_m == b.plane_z_m && a.side == b.side);
        if !same {
            return Err(RoomMismatch::Conductors);
        }
        let state = room::RoomState {
            delta_m: file
                .sensors
                .iter()
                .zip(&surveyed_m)
                .map(|(s, r)| {
                    s.position_m
                        .map_or(Vector3::zeros(), |p| Vector3::from(p) - r)
                })
                .collect(),
            offsets_m: file
                .sensors
                .iter()
                .map(|s| {
                    s.coil_offsets_m
                        .map_or([Vector3::zeros(); 3], |o| o.map(Vector3::from))
                })
                .collect(),
            log_p: file.conductors.iter().map(|c| c.p().ln()).collect(),
        };
        Ok(Some(Self {
            addresses: file.sensors.iter().map(|s| s.address).collect(),
            terms,
            surveyed_m,
            g: file.sensors.iter().map(|s| s.g()).collect(),
            state,
            covariance,
        }))
    }

    /// The room's bound at `pose` for a localization with the sensors
    /// `used` (indices, each with its whitening; `None` is `I/σ`):
    /// [`room::bound_at`].
    pub fn bound_with(
        &self,
        pose: &Pose,
        used: &[(usize, Option<CMatrix3>)],
        moment_am2: f64,
        sigma_a_per_m: f64,
    ) -> Option<room::RoomBound> {
        let solved = room::SolvedRoom {
            terms: &self.terms,
            sensors_m: &self.surveyed_m,
            g: &self.g,
            state: &self.state,
            covariance: &self.covariance,
        };
        room::bound_at(&solved, used, pose, moment_am2, sigma_a_per_m)
    }
}

/// Why a calibration file's room estimates do not fit the room they are
/// read with ([`RoomSolution::from_file`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RoomMismatch {
    #[error(
        "the calibration has {sensors} sensors, the room {surveyed} surveyed positions and {rotations} rotations"
    )]
    Sensors {
        sensors: usize,
        surveyed: usize,
        rotations: usize,
    },
    #[error("the calibration's conductors are not rig.toml's (plane and side, in order)")]
    Conductors,
}

/// Which geometry unknowns the room-aware joint calibration kept, and why.
///
/// It solves with every unknown, then with each simpler set in turn
/// (surveyed, then positions alone; [`room::GeometryUnknowns`]) from that
/// solution, and keeps the first whose χ² rises by no more than the
/// likelihood-ratio test allows: the rise is χ² distributed with as many
/// degrees of freedom as the coordinates the field fixes that the set
/// gives up, where the unknowns it holds are zero.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometrySelection {
    pub kept: room::GeometryUnknowns,
    /// The χ² of the fit with every unknown.
    pub all_statistic: f64,
    /// Each sensor's estimates in the fit with every unknown, with their σ:
    /// what the tests held at zero, and how far from zero they came out.
    /// Empty where every unknown is kept: the calibration's own estimates
    /// are then these.
    pub all: Vec<SensorRoomEstimate>,
    /// Per sensor, in that fit, the χ² of its three coil centres against
    /// the survey (nine degrees of freedom): what the field fixes of its
    /// geometry. The σ of each correction and offset alone also holds the
    /// split between them, which only the priors fix. Empty as `all` is.
    pub all_centres_chi2: Vec<f64>,
    /// Each simpler set tried, in order, up to the one kept; none where the
    /// fit with every unknown fails its χ² test.
    pub tests: Vec<NestedTest>,
}

impl std::fmt::Display for GeometrySelection {
    /// Each test, and what the fit with every unknown made of the unknowns
    /// the kept set holds at zero.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.tests.is_empty() {
            return writeln!(
                f,
                "room geometry: every position and coil centre estimated; the fit with them fails its χ² test ({:.1}), so no simpler set is tried",
                self.all_statistic
            );
        }
        writeln!(
            f,
            "room geometry: the fit with every position and coil centre has χ² {:.1}; against it:",
            self.all_statistic
        )?;
        for t in &self.tests {
            writeln!(
                f,
                "  {}: χ² rises by {:.1} for {} degrees of freedom (p = {:.3}): {}",
                t.geometry.describe(),
                t.increase,
                t.dof,
                t.p_value,
                if t.passed { "kept" } else { "rejected" }
            )?;
        }
        if self.kept == room::GeometryUnknowns::All {
            return writeln!(f, "  kept: {}", self.kept.describe());
        }
        let (address, largest) = self
            .all
            .iter()
            .zip(&self.all_centres_chi2)
            .map(|(s, c)| (s.address, *c))
            .fold(
                (None, 0.0),
                |best, (a, x)| {
                    if x > best.1 { (Some(a), x) } else { best }
                },
            );
        let Some(address) = address else {
            return Ok(());
        };
        writeln!(
            f,
            "  with every unknown, the coil centres furthest from the survey are sensor {address}'s: χ² {largest:.1} for 9 degrees of freedom (p = {:.3})",
            chi2::survival(largest, 9.0)
        )
    }
}

/// One likelihood-ratio test of a simpler geometry set against every
/// unknown.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NestedTest {
    pub geometry: room::GeometryUnknowns,
    /// `χ²(simpler) − χ²(every unknown)`; infinite where the simpler solve
    /// failed.
    pub increase: f64,
    pub dof: usize,
    pub p_value: f64,
    pub passed: bool,
}

/// Why a joint calibration could not be done.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum JointError {
    #[error("the start (the paper's calibration)")]
    Start(#[from] CalibrateError),
    #[error("the prism offsets {0:?} are collinear: they do not determine the TX rotation")]
    CollinearPrisms([[f64; 3]; 3]),
    #[error("σ must be positive and finite: field σ = {field_a_per_m} A/m, prism σ = {prism_m} m")]
    BadSigma { field_a_per_m: f64, prism_m: f64 },
    #[error(
        "the capture has no point with a reference pose; the joint calibration needs the tachymeter's prisms"
    )]
    NoReferences,
    #[error("joint solve")]
    Solve(#[from] SolveError),
    #[error(
        "the room's terms: {rotations} sensor rotations for {sensors} sensors, survey σ {survey_sigma_m} m, coil-offset σ {offset_sigma_m} m (both must be positive)"
    )]
    BadRoom {
        rotations: usize,
        sensors: usize,
        survey_sigma_m: f64,
        offset_sigma_m: f64,
    },
}

impl From<&JointSensor> for BoundSensor {
    /// The sensor weighted by σ alone (for the ADC floors, set `whitening`).
    fn from(s: &JointSensor) -> Self {
        Self {
            address: s.address,
            position_m: s.position_m,
            g: s.g,
            whitening: None,
        }
    }
}

/// Every G in its sensor's gauge `Im tr(G_startᴴ G) = 0`, `Re > 0`, as the
/// joint and the self-calibration report them.
pub fn in_reported_gauge(g: &mut [CMatrix3], sensors: &[SensorStart]) {
    for (g, s) in g.iter_mut().zip(sensors) {
        *g = crate::paper::fix_gauge(g, &s.g_start);
    }
}

/// The sensors of a solved joint problem as a calibration reports them (the
/// joint or the self-calibration): each sensor's G, its block of the
/// covariance, its field cost and points; and the covariance of all G,
/// sensor after sensor.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SolvedSensors {
    pub sensors: Vec<JointSensor>,
    pub covariance: GCovariance,
}

impl SolvedSensors {
    /// From the solution `g` (in the reported gauge, [`in_reported_gauge`]),
    /// its `residuals` and `g_covariance`; `saturated` counts the points each
    /// sensor left out.
    pub(crate) fn new(
        problem: &JointProblem,
        g: &[CMatrix3],
        residuals: &BlockResiduals,
        g_covariance: nalgebra::DMatrix<f64>,
        sensors: &[SensorStart],
        saturated: &[usize],
    ) -> Self {
        let mut cost = vec![0.0; sensors.len()];
        let mut points = vec![0usize; sensors.len()];
        for (point, costs) in problem.points.iter().zip(&residuals.field) {
            for (r, c) in point.readings.iter().zip(costs) {
                cost[r.sensor] += c;
                points[r.sensor] += 1;
            }
        }
        let covariance = GCovariance {
            addresses: sensors.iter().map(|s| s.address).collect(),
            matrix: g_covariance,
        };
        let sensors = sensors
            .iter()
            .enumerate()
            .map(|(i, s)| JointSensor {
                address: s.address,
                position_m: s.position_m,
                g: g[i],
                covariance: covariance.block(i, i),
                residual: cost[i],
                points: points[i],
                saturated_points: saturated[i],
            })
            .collect();
        Self {
            sensors,
            covariance,
        }
    }
}

/// A calibration file of `method` with each sensor's G and the covariance
/// of all G; the joint and the self-calibration add their own tables.
pub fn sensors_file(
    method: &str,
    sensors: &[JointSensor],
    covariance: &GCovariance,
) -> CalibrationFile {
    let mut file = CalibrationFile::new(
        method,
        sensors
            .iter()
            .map(|s| SensorCalibration::new(s.address, &s.g, s.residual, s.points))
            .collect(),
    );
    file.g_covariance = Some(covariance.record());
    file
}

/// Every G of a calibration's `sensors`, in their order.
pub(crate) fn sensors_g(sensors: &[JointSensor]) -> Vec<CMatrix3> {
    sensors.iter().map(|s| s.g).collect()
}

/// The bound at `pose` including the uncertainty of a calibration's
/// `sensors` and their G `covariance`, for a localization with all of them
/// weighted by σ alone; the joint and the self-calibration each report
/// theirs through this.
pub(crate) fn sensors_bound(
    sensors: &[JointSensor],
    covariance: &GCovariance,
    pose: &Pose,
    moment_am2: f64,
    sigma_a_per_m: f64,
) -> Result<CalibratedBound, BoundError> {
    let sensors: Vec<BoundSensor> = sensors.iter().map(BoundSensor::from).collect();
    bound_with_calibration(&sensors, covariance, pose, moment_am2, sigma_a_per_m)
}

impl JointCalibration {
    pub fn g(&self) -> Vec<CMatrix3> {
        sensors_g(&self.sensors)
    }

    /// The bound at `pose` including this calibration's uncertainty, for a
    /// localization with all its sensors.
    pub fn bound(
        &self,
        pose: &Pose,
        moment_am2: f64,
        sigma_a_per_m: f64,
    ) -> Result<CalibratedBound, BoundError> {
        sensors_bound(
            &self.sensors,
            &self.covariance,
            pose,
            moment_am2,
            sigma_a_per_m,
        )
    }

    /// What the room's bound needs of this calibration; `None` without a
    /// room.
    pub fn room_solution(&self) -> Option<RoomSolution> {
        let r = self.room.as_ref()?;
        Some(RoomSolution {
            addresses: self.sensors.iter().map(|s| s.address).collect(),
            terms: r.terms.clone(),
            surveyed_m: r.surveyed_m.clone(),
            g: self.g(),
            state: r.state.clone(),
            covariance: r.covariance.reduced.clone(),
        })
    }

    /// The calibration file (method `joint`) with the refined poses, the
    /// flagged points and the G covariance; with the room, each sensor's
    /// estimated position and coil centres and each conductor's depth, all
    /// with their σ.
    pub fn to_file(&self) -> CalibrationFile {
        let mut file = sensors_file("joint", &self.sensors, &self.covariance);
        if let Some(room) = &self.room {
            // What a calibration held at zero is left out, as the file
            // reads an absent position (the survey) and absent offsets
            // (concentric coils).
            let geometry = room.terms.geometry;
            for (s, r) in file.sensors.iter_mut().zip(&room.sensors) {
                if geometry.estimates(0) {
                    s.position_m = Some(r.position_m.into());
                    s.position_sigma_m = Some(r.position_sigma_m.into());
                }
                if geometry.estimates(3) {
                    s.coil_offsets_m = Some(r.coil_offsets_m.map(Into::into));
                    s.coil_offsets_sigma_m = Some(r.coil_offsets_sigma_m.map(Into::into));
                }
            }
            file.conductors = room
                .conductors
                .iter()
                .map(|c| crate::file::ConductorCalibration {
                    plane_z_m: c.plane_z_m,
                    side: c.side,
                    p_m: [c.p_m.re, c.p_m.im],
                    p_sigma_m: Some(c.p_sigma_m),
                })
                .collect();
            file.room_covariance = Some(crate::file::RoomCovarianceRecord::new(
                self.sensors.iter().map(|s| s.address).collect(),
                room.conductors.len(),
                &room.covariance.reduced,
            ));
        }
        file.poses = self
            .poses
            .iter()
            .map(|p| PoseCalibration {
                k: p.k,
                position_m: p.pose.position_m.into(),
                elevation_rad: p.pose.elevation_rad(),
                azimuth_rad: p.pose.azimuth_rad(),
                roll_rad: p.roll_rad,
                moved_m: p.moved_m,
                turned_rad: p.turned_rad,
                prisms_used: p.prisms_used,
                prism_chi2: p.prism_chi2,
            })
            .collect();
        file.flagged = self
            .flagged
            .iter()
            .map(|f| FlaggedCalibrationPoint {
                k: f.k,
                prism_chi2: f.prism_chi2,
                prism_residual_m: f.prism_residual_m,
                reason: f.reason.to_string(),
            })
            .collect();
        file
    }
}

/// The usable readings of one point, each with its coils' ADC floors; a
/// sensor with a saturated coil is left out and counted in `saturated`
/// (G mixes all three coils, so one saturated coil spoils the sensor).
pub(crate) fn field_readings(
    record: &CaptureRecord,
    sensors: &[SensorStart],
    saturated: &mut [usize],
) -> Vec<FieldReading> {
    let mut readings = Vec::with_capacity(sensors.len());
    for (i, s) in sensors.iter().enumerate() {
        let Some(reading) = record.reading(s.address) else {
            continue;
        };
        if reading.any_saturated() {
            saturated[i] += 1;
            continue;
        }
        readings.push(FieldReading {
            sensor: i,
            v_rx: reading.v_rx(),
            floor_v: s
                .adc
                .map_or_else(Vector3::zeros, |a| a.floor_v(&reading.path)),
        });
    }
    readings
}

/// The joint calibration of every sensor of `capture`, with the poses.
///
/// `prism_offsets_m` are the prisms in the TX body frame, `prism_sigma_m`
/// the tachymeter's σ per coordinate; `sigma_a_per_m` the field σ.
pub fn calibrate_joint(
    capture: &Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    prism_offsets_m: [[f64; 3]; 3],
    prism_sigma_m: f64,
    options: &JointOptions,
) -> Result<JointCalibration, JointError> {
    calibrate_joint_in(
        capture,
        sensors,
        moment_am2,
        sigma_a_per_m,
        (prism_offsets_m, prism_sigma_m),
        None,
        options,
    )
    .map(|(c, ..)| c)
}

/// [`calibrate_joint`] with the diagnosis of the fit it solved
/// ([`diagnosis::diagnose`]); `left_out` is what the host names of the
/// room that the point dipole leaves out.
pub(crate) fn calibrate_joint_diagnosed(
    capture: &Capture,
    sensors: &[SensorStart],
    (moment_am2, sigma_a_per_m): (f64, f64),
    prisms: ([[f64; 3]; 3], f64),
    options: &JointOptions,
    left_out: &diagnosis::LeftOut,
) -> Result<(JointCalibration, diagnosis::Diagnosis), JointError> {
    let (joint, problem, state) = calibrate_joint_in(
        capture,
        sensors,
        moment_am2,
        sigma_a_per_m,
        prisms,
        None,
        options,
    )?;
    let addresses: Vec<SensorAddress> = sensors.iter().map(|s| s.address).collect();
    let diagnosis = diagnosis::diagnose(&problem, &state, &addresses, left_out);
    Ok((joint, diagnosis))
}

/// The room-aware joint calibration ([`room`]): as [`calibrate_joint`],
/// with `room`'s field model, and every sensor's position, coil centres
/// and each conductor's depth estimated with G and the poses. The start is
/// the same (the paper's G, the prisms' poses), every correction and offset
/// at zero, each depth at [`room::RoomState::start`]'s. Where
/// `options.room_model_test_probability` is positive, the geometry kept is
/// the simplest set the data cannot tell from every unknown
/// ([`GeometrySelection`], in [`RoomEstimate::selection`]).
#[allow(clippy::too_many_arguments)]
pub fn calibrate_joint_room(
    capture: &Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    prism_offsets_m: [[f64; 3]; 3],
    prism_sigma_m: f64,
    room: room::RoomTerms,
    options: &JointOptions,
) -> Result<JointCalibration, JointError> {
    calibrate_joint_in(
        capture,
        sensors,
        moment_am2,
        sigma_a_per_m,
        (prism_offsets_m, prism_sigma_m),
        Some(room),
        options,
    )
    .map(|(c, ..)| c)
}

fn calibrate_joint_in(
    capture: &Capture,
    sensors: &[SensorStart],
    moment_am2: f64,
    sigma_a_per_m: f64,
    (prism_offsets_m, prism_sigma_m): ([[f64; 3]; 3], f64),
    room: Option<room::RoomTerms>,
    options: &JointOptions,
) -> Result<(JointCalibration, JointProblem, JointState), JointError> {
    if let Some(r) = &room {
        if !room_terms_usable(r, sensors.len()) {
            return Err(JointError::BadRoom {
                rotations: r.rotations.len(),
                sensors: sensors.len(),
                survey_sigma_m: r.survey_sigma_m,
                offset_sigma_m: r.offset_sigma_m,
            });
        }
    }
    let good = |x: f64| x.is_finite() && x > 0.0;
    if !good(sigma_a_per_m) || !good(prism_sigma_m) {
        return Err(JointError::BadSigma {
            field_a_per_m: sigma_a_per_m,
            prism_m: prism_sigma_m,
        });
    }
    let offsets = prism_offsets_m.map(Vector3::from);
    if fit_reference(&offsets, &offsets).is_none() {
        return Err(JointError::CollinearPrisms(prism_offsets_m));
    }
    let start_fits =
        calibrate_capture(capture, sensors, moment_am2, sigma_a_per_m, &options.paper)?;

    let mut points = Vec::new();
    let mut starts = Vec::new();
    let mut flagged = Vec::new();
    let mut saturated = vec![0usize; sensors.len()];
    let mut unreferenced = 0;
    for record in &capture.records {
        let Some(reference) = &record.reference else {
            unreferenced += 1;
            continue;
        };
        let prisms = reference.prisms_m.map(Vector3::from);
        let (start, prisms_m) = match fit_reference(&offsets, &prisms) {
            Some(fit) => (
                PoseState::at(fit.pose.position_m, &fit.rotation),
                Some(prisms),
            ),
            None => {
                flagged.push(FlaggedPoint {
                    k: record.k,
                    prism_chi2: f64::INFINITY,
                    p_value: 0.0,
                    prism_residual_m: [f64::NAN; 3],
                    reason: FlagReason::DegeneratePrisms,
                });
                (PoseState::from_pose(&reference.pose(), 0.0), None)
            }
        };
        let readings = field_readings(record, sensors, &mut saturated);
        if prisms_m.is_none() && readings.len() < 2 {
            // Neither prisms nor enough field: nothing determines the pose.
            continue;
        }
        points.push(PointData {
            k: record.k,
            readings,
            prisms_m,
        });
        starts.push(start);
    }
    if points.is_empty() {
        return Err(JointError::NoReferences);
    }

    let room_start = room
        .as_ref()
        .map(|t| room::RoomState::start(sensors.len(), t));
    let mut problem = JointProblem {
        room,
        sensors_m: sensors.iter().map(|s| s.position_m).collect(),
        gauge: sensors.iter().map(|s| s.g_start).collect(),
        points,
        moment_am2,
        sigma_a_per_m,
        prism_offsets_m: offsets,
        prism_sigma_m,
        field_loss: Loss::Squared,
        prism_loss: Loss::Cauchy {
            scale: options.prism_loss_scale,
        },
        scale_pin: None,
    };
    let mut state = JointState {
        room: room_start,
        g: start_fits.iter().map(|f| f.fit.g).collect(),
        poses: starts.clone(),
    };
    let threshold = chi2::quantile_upper(options.false_alarm_probability, 9.0);
    let mut report = sparse_lm::solve(&problem, &mut state, &options.solver)?;
    let mut iterations = report.iterations;
    problem.prism_loss = Loss::Squared;
    let mut solved_plain = false;
    for _ in 0..options.max_screening_rounds.max(1) {
        let residuals = block_residuals(&problem, &state);
        let mut any = false;
        for (i, point) in problem.points.iter_mut().enumerate() {
            let (Some(chi2), Some(distance)) = (residuals.prisms[i], residuals.prism_distance_m[i])
            else {
                continue;
            };
            if chi2 > threshold {
                flagged.push(FlaggedPoint {
                    k: point.k,
                    prism_chi2: chi2,
                    p_value: chi2::survival(chi2, 9.0),
                    prism_residual_m: distance,
                    reason: FlagReason::PrismsDisagree { threshold },
                });
                point.prisms_m = None;
                any = true;
            }
        }
        if !any && solved_plain {
            break;
        }
        report = sparse_lm::solve(&problem, &mut state, &options.solver)?;
        iterations += report.iterations;
        solved_plain = true;
    }
    let selection = match &problem.room {
        Some(t)
            if t.geometry == room::GeometryUnknowns::All
                && options.room_model_test_probability > 0.0 =>
        {
            let (selection, more) = select_geometry(
                &mut problem,
                &mut state,
                sensors,
                &options.solver,
                options.room_model_test_probability,
                0,
            )?;
            iterations += more;
            Some(selection)
        }
        _ => None,
    };
    in_reported_gauge(&mut state.g, sensors);
    flagged.sort_by_key(|f| f.k);

    let (cov, room_cov) = sparse_lm::covariances(&problem, &state)?;
    let residuals = block_residuals(&problem, &state);
    let prism_cost: f64 = residuals.prisms.iter().flatten().sum();
    // The χ² test of the whole fit: `2·field cost + prism cost` against its
    // degrees of freedom.
    let consistency = residuals::consistency(&problem, &residuals);

    let refined = problem
        .points
        .iter()
        .zip(&state.poses)
        .zip(&starts)
        .enumerate()
        .map(|(i, ((point, ps), start))| {
            let rotation = ps.rotation.to_rotation_matrix();
            let (_, _, roll) = ps.angles();
            let prism_chi2 = point
                .prisms_m
                .as_ref()
                .map(|_| residuals.prisms[i].unwrap_or(f64::NAN))
                .unwrap_or_else(|| {
                    // The dropped prisms against the refined pose, for the
                    // record.
                    let measured = capture
                        .records
                        .iter()
                        .find(|r| r.k == point.k)
                        .and_then(|r| r.reference.as_ref())
                        .map(|r| r.prisms_m.map(Vector3::from));
                    measured.map_or(f64::NAN, |m| {
                        (0..3)
                            .map(|j| {
                                (ps.position_m + ps.rotation * offsets[j] - m[j]).norm_squared()
                            })
                            .sum::<f64>()
                            / (prism_sigma_m * prism_sigma_m)
                    })
                });
            RefinedPose {
                k: point.k,
                pose: ps.pose(),
                roll_rad: roll,
                rotation,
                moved_m: (ps.position_m - start.position_m).norm(),
                turned_rad: problem::rotation_angle(&start.rotation, &ps.rotation),
                prisms_used: point.prisms_m.is_some(),
                prism_chi2,
                covariance: cov.poses[i],
            }
        })
        .collect();
    let SolvedSensors {
        sensors: mut joint_sensors,
        covariance,
    } = SolvedSensors::new(&problem, &state.g, &residuals, cov.g, sensors, &saturated);
    let room_estimate = match (&problem.room, &state.room, &room_cov) {
        (Some(terms), Some(rs), Some(rc)) => Some(placed_room_estimate(
            &mut joint_sensors,
            terms,
            rs,
            rc,
            sensors,
            residuals.prior,
            selection,
        )),
        _ => None,
    };
    let field_cost: f64 = joint_sensors.iter().map(|s| s.residual).sum();
    debug_assert_eq!(covariance.matrix.nrows(), G_PARAMS * sensors.len());
    let calibration = JointCalibration {
        sensors: joint_sensors,
        poses: refined,
        flagged,
        covariance,
        cost: field_cost + prism_cost,
        field_cost,
        prism_cost,
        consistency,
        iterations,
        converged: report.converged,
        unreferenced_points: unreferenced,
        room: room_estimate,
    };
    Ok((calibration, problem, state))
}

/// Whether `terms` hold a rotation for each of `sensors` sensors and
/// positive priors, as the room-aware calibrations (joint and self) need.
pub(crate) fn room_terms_usable(terms: &room::RoomTerms, sensors: usize) -> bool {
    let good = |x: f64| x.is_finite() && x > 0.0;
    terms.rotations.len() == sensors && good(terms.survey_sigma_m) && good(terms.offset_sigma_m)
}

/// [`room_estimate`] of a room-aware calibration's solution with its
/// `selection`, and each of its `solved` sensors moved to the position
/// estimated (the file and the bound report the estimate, not the survey).
pub(crate) fn placed_room_estimate(
    solved: &mut [JointSensor],
    terms: &room::RoomTerms,
    state: &room::RoomState,
    cov: &room::RoomCovariance,
    sensors: &[SensorStart],
    prior_chi2: f64,
    selection: Option<GeometrySelection>,
) -> RoomEstimate {
    let mut estimate = room_estimate(terms, state, cov, sensors, prior_chi2);
    estimate.selection = selection;
    for (s, r) in solved.iter_mut().zip(&estimate.sensors) {
        s.position_m = r.position_m;
    }
    estimate
}

/// The room's unknowns of a solution with their σ from `cov`.
pub(crate) fn room_estimate(
    terms: &room::RoomTerms,
    state: &room::RoomState,
    cov: &room::RoomCovariance,
    sensors: &[SensorStart],
    prior_chi2: f64,
) -> RoomEstimate {
    let sensors = sensors
        .iter()
        .enumerate()
        .map(|(eta, s)| {
            let c = cov.geometry(eta);
            let sigma = |i: usize| c[(i, i)].max(0.0).sqrt();
            SensorRoomEstimate {
                address: s.address,
                position_m: s.position_m + state.delta_m[eta],
                position_sigma_m: Vector3::from_fn(|i, _| sigma(i)),
                correction_m: state.delta_m[eta],
                coil_offsets_m: state.offsets_m[eta],
                coil_offsets_sigma_m: std::array::from_fn(|k| {
                    Vector3::from_fn(|i, _| sigma(3 + 3 * k + i))
                }),
            }
        })
        .collect::<Vec<_>>();
    let conductors = terms
        .model
        .conductors
        .iter()
        .zip(state.p())
        .enumerate()
        .map(|(c, (k, p))| ConductorEstimate {
            plane_z_m: k.plane_z_m,
            side: k.side,
            p_m: p,
            p_sigma_m: cov.depth_sigma(sensors.len(), c, p),
        })
        .collect();
    RoomEstimate {
        surveyed_m: sensors
            .iter()
            .map(|s| s.position_m - s.correction_m)
            .collect(),
        sensors,
        conductors,
        prior_chi2,
        terms: terms.clone(),
        state: state.clone(),
        covariance: cov.clone(),
        selection: None,
    }
}

/// `eᵀC⁻¹e` of sensor η's coil centres `δ + R·o_i` (nine coordinates)
/// against zero, `C` their covariance ([`room::centres_covariance`]).
fn centres_chi2(
    terms: &room::RoomTerms,
    state: &room::RoomState,
    cov: &room::RoomCovariance,
    eta: usize,
) -> f64 {
    let r = terms.rotations[eta].matrix();
    let mut e = nalgebra::DVector::<f64>::zeros(9);
    for i in 0..3 {
        let c = state.delta_m[eta] + r * state.offsets_m[eta][i];
        e.rows_mut(3 * i, 3).copy_from(&c);
    }
    let c = room::centres_covariance(&cov.geometry(eta), r);
    c.cholesky()
        .map_or(f64::INFINITY, |ch| e.dot(&ch.solve(&e)))
}

/// [`GeometrySelection`] from the solution with every unknown in `problem`
/// and `state`, which become the kept set's; and the solver's iterations.
/// A simpler set passes where its test's p-value is at least `alpha`; none
/// is tried where every unknown fails its own χ² test (p below `alpha` and
/// 1e-4).
/// `unseen` counts the directions of the coil centres that only the priors
/// fix in every set (the scene's similarity without prisms): the field
/// fixes that many fewer coordinates of the surveyed set's giving up.
pub(crate) fn select_geometry(
    problem: &mut JointProblem,
    state: &mut JointState,
    sensors: &[SensorStart],
    solver: &SolveOptions,
    alpha: f64,
    unseen: usize,
) -> Result<(GeometrySelection, u32), SolveError> {
    let all_test = residuals::consistency(problem, &block_residuals(problem, state));
    let all_statistic = all_test.statistic;
    let terms = problem.room.as_ref().expect("a room").clone();
    let rs = state.room.as_ref().expect("a room state").clone();
    let mut all = Vec::new();
    let mut all_centres_chi2 = Vec::new();
    let mut tests = Vec::new();
    let mut kept = room::GeometryUnknowns::All;
    let mut iterations = 0;
    let full = room::GeometryUnknowns::All.identified_per_sensor();
    // Where every unknown does not explain the data, fewer will not either:
    // nothing is tried (a model that cannot fit spends its iterations).
    let fits = all_test.p_value >= alpha.min(1e-4);
    for geometry in [
        room::GeometryUnknowns::Surveyed,
        room::GeometryUnknowns::Positions,
    ]
    .into_iter()
    .filter(|_| fits)
    {
        let mut simpler = problem.clone();
        let t = simpler.room.as_mut().expect("a room");
        t.geometry = geometry;
        let mut next = state.clone();
        next.room = Some(t.held_at_zero(&rs));
        let given_up = (full - geometry.identified_per_sensor()) * sensors.len();
        let dof = match geometry {
            room::GeometryUnknowns::Surveyed => given_up.saturating_sub(unseen).max(1),
            _ => given_up,
        };
        let increase = match sparse_lm::solve(&simpler, &mut next, solver) {
            Ok(report) => {
                iterations += report.iterations;
                residuals::consistency(&simpler, &block_residuals(&simpler, &next)).statistic
                    - all_statistic
            }
            Err(_) => f64::INFINITY,
        };
        let p_value = chi2::survival(increase.max(0.0), dof as f64);
        let passed = p_value >= alpha;
        tests.push(NestedTest {
            geometry,
            increase,
            dof,
            p_value,
            passed,
        });
        if passed {
            // What the kept set holds, as the fit with every unknown
            // estimated it (where every unknown is kept, the calibration's
            // own estimates are these).
            let cov = room::covariance(problem, state)?;
            all = room_estimate(&terms, &rs, &cov, sensors, 0.0).sensors;
            all_centres_chi2 = (0..sensors.len())
                .map(|eta| centres_chi2(&terms, &rs, &cov, eta))
                .collect();
            kept = geometry;
            *problem = simpler;
            *state = next;
            break;
        }
    }
    Ok((
        GeometrySelection {
            kept,
            all_statistic,
            all,
            all_centres_chi2,
            tests,
        },
        iterations,
    ))
}

#[cfg(test)]
mod tests;
