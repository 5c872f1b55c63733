//! `rig plan`: the layout of the sensors, the calibration poses and the TX
//! drive that the Cramér-Rao bound recommends, before anything is mounted
//! or captured. The design math is `localize::design` (greedy log-det, then
//! exchange; for the calibration poses [`calibration`]); this module reads
//! the scenario or rig.toml, chooses the target poses and writes the plan.

pub mod calibration;

use crate::config::{RigConfig, SensorConfig};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use localize::Pose;
use localize::design::{self, Surface};
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Debug, Subcommand)]
pub enum PlanCommand {
    /// Place N sensors (positions and rotations) to minimise the RMS bound
    /// over the trajectory or a volume; write rig.toml (and from a scenario
    /// the scenario) with that layout and the bound maps of both layouts.
    Sensors(PlanSensorsArgs),
    /// Choose K calibration poses (position and TX normal) that minimise the
    /// RMS bound including the calibration's uncertainty over the trajectory
    /// or a volume; write them for the positioner and, from a scenario, the
    /// scenario with them.
    Calibration(calibration::PlanCalibrationArgs),
    /// The TX current (or turns) that brings the RMS bound over the targets to X cm.
    Tx(PlanTxArgs),
}

/// Where the lab comes from: a scenario of the virtual lab or a rig.toml.
#[derive(Debug, Args, Clone)]
pub struct LabArgs {
    /// Scenario file (TOML) of the virtual lab.
    #[arg(long, conflicts_with = "config", required_unless_present = "config")]
    pub scenario: Option<PathBuf>,
    /// rig.toml of a lab.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Which poses the bound is planned for.
#[derive(Debug, Args, Clone)]
pub struct TargetArgs {
    /// A box `x0,y0,z0,x1,y1,z1` (m): its grid points, each with the TX
    /// normal along x, y and z.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        conflicts_with = "trajectory"
    )]
    pub volume: Option<Vec<f64>>,
    /// Points per axis of the --volume grid.
    #[arg(long, default_value_t = 4)]
    pub grid: usize,
    /// A trajectory: a truth file (.json) or a capture with references (.jsonl).
    /// Default with --scenario: the scenario's trajectory.
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct PlanSensorsArgs {
    #[command(flatten)]
    pub lab: LabArgs,
    #[command(flatten)]
    pub target: TargetArgs,
    /// Sensors to place.
    #[arg(long)]
    pub count: usize,
    /// Folder for rig.toml, scenario.toml and the bound maps.
    #[arg(long)]
    pub out: PathBuf,
    /// Surfaces a sensor may be mounted on: walls, ceiling, floor.
    #[arg(long, value_delimiter = ',', default_value = "walls,ceiling,floor")]
    pub surfaces: Vec<String>,
    /// Distance of a sensor from its surface (and from the others), m.
    #[arg(long, default_value_t = 0.3)]
    pub offset: f64,
    /// Spacing of the candidate grid on each surface, m.
    #[arg(long, default_value_t = 0.25)]
    pub spacing: f64,
    /// Least distance of a sensor from every target pose, m (default: the
    /// scenario's calibration.min_sensor_distance_m, else 1 m): a nearer
    /// sensor saturates.
    #[arg(long)]
    pub min_distance: Option<f64>,
}

#[derive(Debug, Args)]
pub struct PlanTxArgs {
    #[command(flatten)]
    pub lab: LabArgs,
    #[command(flatten)]
    pub target: TargetArgs,
    /// The RMS position bound to reach, cm.
    #[arg(long)]
    pub target_cm: f64,
}

pub fn command(c: &PlanCommand) -> Result<()> {
    match c {
        PlanCommand::Sensors(a) => {
            let plan = plan_sensors(a)?;
            print!("{}", plan.summary());
            Ok(())
        }
        PlanCommand::Calibration(a) => {
            let plan = calibration::plan_calibration(a)?;
            print!("{}", plan.summary());
            Ok(())
        }
        PlanCommand::Tx(a) => {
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

fn load_lab(a: &LabArgs) -> Result<Lab> {
    match (&a.scenario, &a.config) {
        (Some(s), _) => {
            let scenario = fixtures::scenario::Scenario::load(s)?;
            Ok(Lab {
                config: RigConfig::from_host_view(&scenario.host_view()),
                scenario: Some(scenario),
            })
        }
        (None, Some(c)) => Ok(Lab {
            config: RigConfig::read(c)?,
            scenario: None,
        }),
        (None, None) => bail!("give --scenario or --config"),
    }
}

fn targets(a: &TargetArgs, lab: &Lab) -> Result<Vec<Pose>> {
    if let Some(v) = &a.volume {
        if v.len() != 6 {
            bail!(
                "--volume: expected six numbers x0,y0,z0,x1,y1,z1, got {}",
                v.len()
            );
        }
        let lo = Vector3::new(v[0], v[1], v[2]);
        let hi = Vector3::new(v[3], v[4], v[5]);
        if (0..3).any(|i| lo[i] > hi[i]) {
            bail!("--volume {v:?}: expected x0,y0,z0 ≤ x1,y1,z1");
        }
        return Ok(design::volume_targets(lo, hi, a.grid));
    }
    if let Some(t) = &a.trajectory {
        if t.extension().is_some_and(|e| e == "jsonl") {
            let capture = crate::commands::read_capture(t)?;
            return Ok(crate::pipeline::reference_poses(&capture, None)
                .with_context(|| format!("{} as a trajectory", t.display()))?
                .into_iter()
                .map(|(_, p)| p)
                .collect());
        }
        let truth = localize::truth::Truth::read(t)?;
        return Ok(truth.points.iter().map(|p| p.pose()).collect());
    }
    match &lab.scenario {
        Some(s) => Ok(fixtures::poses::trajectory_poses(s)?
            .into_iter()
            .map(|p| p.pose)
            .collect()),
        None => bail!("with --config, give --volume or --trajectory"),
    }
}

fn parse_surfaces(names: &[String]) -> Result<Vec<Surface>> {
    let mut out = Vec::new();
    for n in names {
        match n.trim() {
            "walls" => out.extend(Surface::WALLS),
            "ceiling" => out.push(Surface::Ceiling),
            "floor" => out.push(Surface::Floor),
            other => bail!("--surfaces: unknown surface {other:?}; expected walls, ceiling, floor"),
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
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
                "sensor {:>3}: position [{:.2}, {:.2}, {:.2}] m, rotation [{:.1}, {:.1}, {:.1}]°, {:?}",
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
pub fn plan_sensors(a: &PlanSensorsArgs) -> Result<SensorPlan> {
    let lab = load_lab(&a.lab)?;
    let targets = targets(&a.target, &lab)?;
    let surfaces = parse_surfaces(&a.surfaces)?;
    let config = &lab.config;
    let room = Vector3::from(config.room.size_m);
    let min_d = a.min_distance.unwrap_or_else(|| {
        lab.scenario
            .as_ref()
            .map_or(1.0, |s| s.file.calibration.min_sensor_distance_m)
    });
    let candidates: Vec<design::Candidate> =
        design::surface_candidates(room, &surfaces, a.offset, a.spacing)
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
                RigConfig::from_host_view(&planned.host_view()),
                planned.name().to_owned(),
            )
        }
        None => (planned_config(config, &sensors), "planned".to_owned()),
    };
    std::fs::write(
        &rig_toml,
        crate::config::with_comment(&planned_config.to_toml(), &name),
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
    let config = RigConfig::from_host_view(&s.host_view());
    let b = crate::pipeline::bound(&config, &run.capture, Some(&run.truth), None)?;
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
pub fn plan_tx(a: &PlanTxArgs) -> Result<String> {
    if !(a.target_cm.is_finite() && a.target_cm > 0.0) {
        bail!("--target-cm {}: expected a positive bound", a.target_cm);
    }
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
mod tests {
    use super::*;

    /// The shipped office as `--scenario` names it.
    pub(super) fn office_lab() -> LabArgs {
        LabArgs {
            scenario: Some(
                Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/scenarios/office.toml"),
            ),
            config: None,
        }
    }

    /// The office's rig.toml written into `dir`, as a lab's own would be.
    pub(super) fn office_rig_toml(dir: &Path) -> PathBuf {
        let office = fixtures::scenario::Scenario::office().unwrap();
        let config = RigConfig::from_host_view(&office.host_view());
        let rig = dir.join("lab.toml");
        std::fs::write(&rig, config.to_toml()).unwrap();
        rig
    }

    /// The targets as by default: the scenario's trajectory.
    fn default_targets() -> TargetArgs {
        TargetArgs {
            volume: None,
            grid: 4,
            trajectory: None,
        }
    }

    fn args(out: &Path, surfaces: &str, spacing: f64) -> PlanSensorsArgs {
        PlanSensorsArgs {
            lab: office_lab(),
            target: default_targets(),
            count: 8,
            out: out.to_owned(),
            surfaces: surfaces.split(',').map(str::to_owned).collect(),
            offset: 0.3,
            spacing,
            min_distance: None,
        }
    }

    #[test]
    fn a_coarse_office_plan_beats_the_edges_and_writes_a_loadable_lab() {
        let dir = tempfile::tempdir().unwrap();
        let plan = plan_sensors(&args(dir.path(), "walls,ceiling", 1.2)).unwrap();
        assert!(plan.ratio() < 0.5, "{}", plan.summary());
        let scenario =
            fixtures::scenario::Scenario::load(&dir.path().join("scenario.toml")).unwrap();
        assert_eq!(scenario.sensors.len(), 8);
        for (s, p) in scenario.sensors.iter().zip(&plan.sensors) {
            assert_eq!(s.position_m, Vector3::from(p.position_m));
            assert!(matches!(p.surface, Surface::Ceiling) || Surface::WALLS.contains(&p.surface));
        }
        // The sensors that stayed keep their listed impairments.
        let office = fixtures::scenario::Scenario::office().unwrap();
        assert_eq!(
            scenario.sensors[0].impairments,
            office.sensors[0].impairments
        );
        let config = RigConfig::read(&dir.path().join("rig.toml")).unwrap();
        let planned: Vec<_> = config.sensors.iter().map(|s| s.position()).collect();
        let t: Vec<_> = fixtures::poses::trajectory_poses(&office)
            .unwrap()
            .into_iter()
            .map(|p| p.pose)
            .collect();
        let rms =
            design::rms_position_bound(&planned, &t, config.moment_am2, config.sigma_a_per_m());
        assert!((rms / plan.planned_rms_m - 1.0).abs() < 1e-3);
        let (given_adc, planned_adc) = plan.adc_rms_m.unwrap();
        assert!(planned_adc < given_adc, "{}", plan.summary());
        let map = std::fs::read_to_string(dir.path().join("bound-map.planned.csv")).unwrap();
        assert_eq!(map.lines().count(), 1 + 28 * 20);
    }

    /// The office at the default candidate grid: the plan's ratios, and the
    /// virtual lab built from the planned scenario, calibrated (joint) and
    /// localized end to end, against the bound it predicts for that lab.
    /// `cargo test --release -p rig --lib plan::tests::office -- --ignored --nocapture`
    #[test]
    #[ignore = "the full office plans and two demos, about 10 s"]
    fn office_plans_and_their_labs() {
        for (surfaces, most) in [("walls,ceiling,floor", 0.15), ("walls,ceiling", 0.25)] {
            let dir = tempfile::tempdir().unwrap();
            let plan = plan_sensors(&args(dir.path(), surfaces, 0.25)).unwrap();
            print!("{surfaces}:\n{}", plan.summary());
            assert!(plan.ratio() <= most, "{surfaces}: {}", plan.ratio());
            let scenario =
                fixtures::scenario::Scenario::load(&dir.path().join("scenario.toml")).unwrap();
            let out = dir.path().join("lab");
            let demo = crate::commands::run_demo(&scenario, &out, None).unwrap();
            let row = |name: &str| {
                demo.rows
                    .iter()
                    .find(|r| r.case.trim() == name)
                    .unwrap()
                    .rmse_position_m
            };
            let joint = row("joint calibration, recursive");
            let bound = row("and the joint G's uncertainty");
            let sigma_only = row("Cramér-Rao bound (field noise σ)");
            println!(
                "lab: joint calibration {:.5} cm, its bound {:.5} cm ({:.3}×); σ-only bound {:.5} cm (plan {:.5} cm)",
                joint * 100.0,
                bound * 100.0,
                joint / bound,
                sigma_only * 100.0,
                plan.planned_rms_m * 100.0
            );
            assert!(joint <= 1.2 * bound, "{surfaces}: {joint} vs {bound}");
            assert!((sigma_only / plan.planned_rms_m - 1.0).abs() < 0.05);
        }
    }

    #[test]
    fn a_rig_toml_plans_over_a_volume_from_the_command_line() {
        use clap::Parser;
        let dir = tempfile::tempdir().unwrap();
        let rig = office_rig_toml(dir.path());
        let out = dir.path().join("plan");
        let cli = crate::cli::Cli::try_parse_from([
            "rig",
            "plan",
            "sensors",
            "--config",
            rig.to_str().unwrap(),
            "--volume",
            "1.5,1.2,1.0,5.5,3.8,1.4",
            "--grid",
            "2",
            "--count",
            "6",
            "--surfaces",
            "walls",
            "--spacing",
            "1.0",
            "--out",
            out.to_str().unwrap(),
        ])
        .unwrap();
        let crate::cli::Command::Plan(PlanCommand::Sensors(a)) = cli.command else {
            panic!("not plan sensors");
        };
        let plan = plan_sensors(&a).unwrap();
        assert_eq!(plan.targets, 2 * 2 * 2 * 3);
        assert!(plan.adc_rms_m.is_none());
        let planned = RigConfig::read(&out.join("rig.toml")).unwrap();
        assert_eq!(planned.sensors.len(), 6);
        assert!(planned.sensors.iter().all(|s| {
            let p = s.position_m;
            (p[0] - 0.3).abs() < 1e-9
                || (p[0] - 6.7).abs() < 1e-9
                || (p[1] - 0.3).abs() < 1e-9
                || (p[1] - 4.7).abs() < 1e-9
        }));
        assert!(!out.join("scenario.toml").exists());
        let bad = crate::cli::Cli::try_parse_from([
            "rig",
            "plan",
            "tx",
            "--config",
            "x.toml",
            "--volume",
            "1,2,3",
            "--target-cm",
            "1",
        ])
        .unwrap();
        let crate::cli::Command::Plan(PlanCommand::Tx(t)) = bad.command else {
            panic!("not plan tx");
        };
        let e = plan_tx(&t).unwrap_err().to_string();
        assert!(e.contains("x.toml") || e.contains("--volume"), "{e}");
    }

    #[test]
    fn tx_plan_scales_the_current_by_the_bound_ratio() {
        let a = PlanTxArgs {
            lab: office_lab(),
            target: default_targets(),
            target_cm: 0.007,
        };
        let text = plan_tx(&a).unwrap();
        // About 0.014 cm now (README): half of that needs about twice the current.
        let line = text.lines().find(|l| l.starts_with("TX current")).unwrap();
        let new: f64 = line
            .split("→ ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!((1.6..2.4).contains(&(new / 0.422)), "{text}");
    }
}
