//! `rig plan`: the layout of the sensors, the calibration poses and the TX
//! drive that the Cramér-Rao bound recommends, before anything is mounted
//! or captured. The design math is `localize::design` (greedy log-det, then
//! exchange; for the calibration poses [`calibration`]); this module reads
//! the scenario or rig.toml, chooses the target poses and writes the plan.

pub mod calibration;

use anyhow::{Context, Result, bail};
use lab::config::{RigConfig, SensorConfig};
use localize::Pose;
use localize::design::{self, Surface};
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `rig plan`, its arguments checked.
#[derive(Debug)]
pub enum PlanRequest {
    Sensors(SensorsPlanRequest),
    Calibration(calibration::CalibrationPlanRequest),
    Tx(TxPlanRequest),
}

pub use calibration::CalibrationPlanRequest;

/// Where the lab comes from.
#[derive(Debug, Clone)]
pub enum LabSource {
    /// A scenario of the virtual lab.
    Scenario(PathBuf),
    /// A lab's rig.toml.
    Config(PathBuf),
}

/// Which poses the bound is planned for.
#[derive(Debug, Clone)]
pub enum Targets {
    /// A box's grid points, each with the TX normal along x, y and z.
    Volume {
        lo: Vector3<f64>,
        hi: Vector3<f64>,
        grid: usize,
    },
    /// A truth file (.json) or a capture with references (.jsonl).
    Trajectory(PathBuf),
    /// The scenario's own trajectory.
    ScenarioTrajectory,
}

/// `rig plan sensors`.
#[derive(Debug)]
pub struct SensorsPlanRequest {
    pub lab: LabSource,
    pub target: Targets,
    pub count: usize,
    pub out: PathBuf,
    /// Replace the rig.toml and scenario.toml of `out`.
    pub force: bool,
    pub surfaces: Vec<Surface>,
    /// Distance of a sensor from its surface, m.
    pub offset: f64,
    /// Spacing of the candidate grid, m.
    pub spacing: f64,
    pub min_distance: Option<f64>,
}

/// `rig plan tx`.
#[derive(Debug)]
pub struct TxPlanRequest {
    pub lab: LabSource,
    pub target: Targets,
    pub target_cm: f64,
}

pub fn command(c: &PlanRequest) -> Result<()> {
    match c {
        PlanRequest::Sensors(a) => {
            let plan = plan_sensors(a)?;
            print!("{}", plan.summary());
            Ok(())
        }
        PlanRequest::Calibration(a) => {
            let plan = calibration::plan_calibration(a)?;
            print!("{}", plan.summary());
            Ok(())
        }
        PlanRequest::Tx(a) => {
            print!("{}", plan_tx(a)?);
            Ok(())
        }
    }
}

/// The lab as loaded: the host's configuration, and the scenario if it
/// came from one.
struct Lab {
    config: RigConfig,
    scenario: Option<fixtures::scenario::Scenario>,
}

fn load_lab(a: &LabSource) -> Result<Lab> {
    match a {
        LabSource::Scenario(s) => {
            let scenario = fixtures::scenario::Scenario::load(s)?;
            Ok(Lab {
                config: crate::sim::host_config(&scenario.host_view()),
                scenario: Some(scenario),
            })
        }
        LabSource::Config(c) => Ok(Lab {
            config: RigConfig::read(c)?,
            scenario: None,
        }),
    }
}

fn targets(a: &Targets, lab: &Lab) -> Result<Vec<Pose>> {
    match (a, &lab.scenario) {
        (Targets::Volume { lo, hi, grid }, _) => Ok(design::volume_targets(*lo, *hi, *grid)),
        (Targets::Trajectory(t), _) if t.extension().is_some_and(|e| e == "jsonl") => {
            let capture = crate::inputs::read_capture(t)?;
            Ok(lab::pipeline::reference_poses(&capture, None)
                .with_context(|| format!("{} as a trajectory", t.display()))?
                .into_iter()
                .map(|(_, p)| p)
                .collect())
        }
        (Targets::Trajectory(t), _) => {
            let truth = localize::truth::Truth::read(t)?;
            Ok(truth.points.iter().map(|p| p.pose()).collect())
        }
        (Targets::ScenarioTrajectory, Some(s)) => Ok(fixtures::poses::trajectory_poses(s)?
            .into_iter()
            .map(|p| p.pose)
            .collect()),
        (Targets::ScenarioTrajectory, None) => {
            bail!("with --config, give --volume or --trajectory")
        }
    }
}

/// One planned sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedSensor {
    pub address: u8,
    pub position_m: [f64; 3],
    pub rotation_deg: [f64; 3],
    pub surface: Surface,
}

/// What `rig plan sensors` found and wrote.
#[derive(Debug, Clone)]
pub struct SensorPlan {
    pub sensors: Vec<PlannedSensor>,
    /// RMS position bound over the targets, m: the given layout, greedy, planned.
    pub given_rms_m: f64,
    pub greedy_rms_m: f64,
    pub planned_rms_m: f64,
    pub swaps: usize,
    /// From a scenario: the bound with the ADC floor over its trajectory
    /// (true G, a noise-free run of the virtual lab), the given and the
    /// planned layout, m. The plan minimises the σ-only bound; this is what
    /// the lab's node then allows.
    pub adc_rms_m: Option<(f64, f64)>,
    pub candidates: usize,
    pub targets: usize,
    pub files: Vec<PathBuf>,
}

impl SensorPlan {
    pub fn ratio(&self) -> f64 {
        self.planned_rms_m / self.given_rms_m
    }

    pub fn summary(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{} candidate places, {} target poses; greedy log-det then {} exchange swaps",
            self.candidates, self.targets, self.swaps
        );
        for p in &self.sensors {
            let _ = writeln!(
                s,
                "sensor {:>3}: position [{:.2}, {:.2}, {:.2}] m, rotation [{:.1}, {:.1}, {:.1}]°, {}",
                p.address,
                p.position_m[0],
                p.position_m[1],
                p.position_m[2],
                p.rotation_deg[0],
                p.rotation_deg[1],
                p.rotation_deg[2],
                p.surface
            );
        }
        let _ = writeln!(
            s,
            "RMS position bound (field noise σ): given layout {:.5} cm, greedy {:.5} cm, planned {:.5} cm ({:.3}× the given)",
            self.given_rms_m * 100.0,
            self.greedy_rms_m * 100.0,
            self.planned_rms_m * 100.0,
            self.ratio()
        );
        if let Some((given, planned)) = self.adc_rms_m {
            let _ = writeln!(
                s,
                "with the ADC floor, over the scenario's trajectory: given layout {:.5} cm, planned {:.5} cm ({:.3}× the given)",
                given * 100.0,
                planned * 100.0,
                planned / given
            );
        }
        let names: Vec<String> = self.files.iter().map(|f| f.display().to_string()).collect();
        let _ = writeln!(s, "wrote {}", names.join(", "));
        s
    }
}

/// Plan the sensors and write the plan's files (module doc).
pub fn plan_sensors(a: &SensorsPlanRequest) -> Result<SensorPlan> {
    for name in ["rig.toml", "scenario.toml"] {
        crate::inputs::refuse_to_overwrite(&a.out.join(name), a.force)?;
    }
    let lab = load_lab(&a.lab)?;
    let targets = targets(&a.target, &lab)?;
    let surfaces = &a.surfaces;
    let config = &lab.config;
    let room = Vector3::from(config.room.size_m);
    let min_d = a.min_distance.unwrap_or_else(|| {
        lab.scenario
            .as_ref()
            .map_or(1.0, |s| s.file.calibration.min_sensor_distance_m)
    });
    let candidates: Vec<design::Candidate> =
        design::surface_candidates(room, surfaces, a.offset, a.spacing)
            .into_iter()
            .filter(|c| {
                targets
                    .iter()
                    .all(|t| (t.position_m - c.position_m).norm() >= min_d)
            })
            .collect();
    let positions: Vec<Vector3<f64>> = candidates.iter().map(|c| c.position_m).collect();
    let moment = config.moment_am2;
    let sigma = config.sigma_a_per_m();
    let placement = design::place_sensors(&positions, &targets, a.count, moment, sigma)?;
    let given: Vec<Vector3<f64>> = config.sensors.iter().map(|s| s.position()).collect();
    let given_rms = design::rms_position_bound(&given, &targets, moment, sigma);
    let centre = targets
        .iter()
        .map(|t| t.position_m)
        .fold(Vector3::zeros(), |a, b| a + b)
        / targets.len() as f64;
    let addresses = addresses_for(config, a.count)?;
    let sensors: Vec<PlannedSensor> = placement
        .chosen
        .iter()
        .zip(&addresses)
        .map(|(&i, &address)| {
            let p = candidates[i].position_m;
            let round = |x: f64| (x * 1000.0).round() / 1000.0;
            PlannedSensor {
                address,
                position_m: [round(p.x), round(p.y), round(p.z)],
                rotation_deg: design::facing_rotation_deg(&p, &centre),
                surface: candidates[i].surface,
            }
        })
        .collect();

    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut files = Vec::new();
    let rig_toml = a.out.join("rig.toml");
    let mut adc_rms_m = None;
    let (planned_config, name) = match &lab.scenario {
        Some(s) => {
            let planned = planned_scenario(s, &sensors)?;
            adc_rms_m = Some((adc_bound(s)?, adc_bound(&planned)?));
            let path = a.out.join("scenario.toml");
            let text = format!(
                "# {}, its sensors placed by `rig plan sensors` for the lowest bound;\n\
                 # the calibration poses are drawn by its [calibration] rules for this layout.\n\n{}",
                s.name(),
                toml::to_string(&planned.file).context("cannot write the planned scenario")?
            );
            std::fs::write(&path, text)
                .with_context(|| format!("cannot write {}", path.display()))?;
            files.push(path);
            (
                crate::sim::host_config(&planned.host_view()),
                planned.name().to_owned(),
            )
        }
        None => (planned_config(config, &sensors), "planned".to_owned()),
    };
    std::fs::write(
        &rig_toml,
        crate::sim::with_comment(&planned_config.to_toml(), &name),
    )
    .with_context(|| format!("cannot write {}", rig_toml.display()))?;
    files.push(rig_toml);
    let z = centre.z;
    let planned_positions: Vec<Vector3<f64>> = sensors
        .iter()
        .map(|s| Vector3::from(s.position_m))
        .collect();
    for (label, layout) in [("given", &given), ("planned", &planned_positions)] {
        let map = design::bound_map(layout, room, z, 0.25, moment, sigma);
        let path = a.out.join(format!("bound-map.{label}.csv"));
        std::fs::write(&path, map_csv(&map, z))
            .with_context(|| format!("cannot write {}", path.display()))?;
        files.push(path);
    }
    Ok(SensorPlan {
        sensors,
        given_rms_m: given_rms,
        greedy_rms_m: placement.greedy_rms_m,
        planned_rms_m: placement.rms_m,
        swaps: placement.swaps,
        adc_rms_m,
        candidates: candidates.len(),
        targets: targets.len(),
        files,
    })
}

/// The RMS bound with the ADC floor over a scenario's trajectory, m: a
/// noise-free run of its virtual lab carries each coil's signal path.
fn adc_bound(s: &fixtures::scenario::Scenario) -> Result<f64> {
    let run = fixtures::simulate::VirtualLab::new(s)?.run(
        localize::capture::CaptureKind::Trajectory,
        s.seed(),
        true,
    )?;
    let config = crate::sim::host_config(&s.host_view());
    let b = lab::pipeline::bound(&config, &run.capture, Some(&run.truth), None)?;
    b.adc_rmse_position_m
        .context("the bound with the ADC floor needs the node's ADC settings")
}

/// The given layout's addresses, then new ones after the highest.
fn addresses_for(config: &RigConfig, count: usize) -> Result<Vec<u8>> {
    let mut out: Vec<u8> = config
        .sensors
        .iter()
        .map(|s| s.address)
        .take(count)
        .collect();
    let mut next = config.sensors.iter().map(|s| s.address).max().unwrap_or(0);
    while out.len() < count {
        next = next
            .checked_add(1)
            .context("no sensor address left (at most 255)")?;
        out.push(next);
    }
    Ok(out)
}

/// The scenario with its sensors moved: a sensor that stays keeps its
/// impairments, a new one has them drawn by the [impairments] rules; the
/// listed calibration poses were made for the old layout, so the planned
/// scenario draws them by its [calibration] rules.
fn planned_scenario(
    s: &fixtures::scenario::Scenario,
    sensors: &[PlannedSensor],
) -> Result<fixtures::scenario::Scenario> {
    let mut file = s.file.clone();
    let old = file.sensor.clone();
    file.sensor = sensors
        .iter()
        .map(|p| {
            let mut c = old
                .iter()
                .find(|o| o.address == i64::from(p.address))
                .cloned()
                .unwrap_or(fixtures::scenario::SensorConfig {
                    address: i64::from(p.address),
                    position_m: p.position_m,
                    rotation_deg: p.rotation_deg,
                    misalignment_deg: None,
                    coupling: None,
                    detuning: None,
                    area_scale: None,
                    coil_offsets_m: None,
                    survey_error_m: None,
                });
            c.position_m = p.position_m;
            c.rotation_deg = p.rotation_deg;
            c
        })
        .collect();
    file.calibration.poses = None;
    let text = toml::to_string(&file).context("cannot write the planned scenario")?;
    Ok(fixtures::scenario::Scenario::from_toml_str(
        &text,
        Path::new("planned scenario"),
    )?)
}

/// rig.toml with its sensors moved; a new sensor takes the nominal
/// electronics of the first.
fn planned_config(config: &RigConfig, sensors: &[PlannedSensor]) -> RigConfig {
    let mut out = config.clone();
    out.sensors = sensors
        .iter()
        .map(|p| {
            let mut c: SensorConfig = config
                .sensors
                .iter()
                .find(|o| o.address == p.address)
                .or(config.sensors.first())
                .cloned()
                .expect("a rig.toml has at least one sensor");
            c.address = p.address;
            c.position_m = p.position_m;
            c.rotation_deg = p.rotation_deg;
            c
        })
        .collect();
    out
}

/// A bound map as CSV: `x_m,y_m,z_m,position_bound_cm`.
pub fn map_csv(map: &[design::MapCell], z_m: f64) -> String {
    let mut s = String::from("x_m,y_m,z_m,position_bound_cm\n");
    for c in map {
        let _ = writeln!(
            s,
            "{:.3},{:.3},{:.3},{:.6}",
            c.x_m,
            c.y_m,
            z_m,
            c.position_m * 100.0
        );
    }
    s
}

/// `rig plan tx`: the bound now and the TX drive for the target.
pub fn plan_tx(a: &TxPlanRequest) -> Result<String> {
    let lab = load_lab(&a.lab)?;
    let targets = targets(&a.target, &lab)?;
    let config = &lab.config;
    let sensors: Vec<Vector3<f64>> = config.sensors.iter().map(|s| s.position()).collect();
    let rms = design::rms_position_bound(
        &sensors,
        &targets,
        config.moment_am2,
        config.sigma_a_per_m(),
    );
    if !rms.is_finite() {
        bail!("the sensors do not determine every target pose");
    }
    let k = design::moment_scale_for_target(rms, a.target_cm / 100.0);
    let mut s = format!(
        "RMS position bound (field noise σ) over {} target poses: {:.5} cm at the moment {:.4} A·m²\n\
         for {:.5} cm: the moment ×{:.4} = {:.4} A·m²\n",
        targets.len(),
        rms * 100.0,
        config.moment_am2,
        a.target_cm,
        k,
        k * config.moment_am2
    );
    if let Some(sc) = &lab.scenario {
        let tx = &sc.file.tx;
        let _ = writeln!(
            s,
            "TX current {:.4} A → {:.4} A at {} turns, or {:.1} turns at {:.4} A",
            tx.current_a,
            tx.current_a * k,
            tx.turns,
            f64::from(tx.turns) * k,
            tx.current_a
        );
    }
    s += "the bound is ∝ σ/(I·N): the field and its derivatives scale with the moment, the noise does not\n";
    Ok(s)
}

#[cfg(test)]
mod tests;
