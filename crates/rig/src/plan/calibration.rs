//! `rig plan calibration`: the calibration poses that lower the bound
//! including the calibration's own uncertainty over a trajectory or a
//! volume, before the calibration is captured. The information model is
//! `calib::design`'s; `localize::design::calibration` chooses the points
//! (greedy, then exchange, also from the given poses).

use super::{LabSource, Targets, load_lab, targets};
use anyhow::{Context, Result, bail};
use calib::design::{CalibrationModel, Prediction};
use fixtures::poses::TxPose;
use localize::design::calibration::{
    ExchangeOptions, PointSelection, choose_points, exchange_from,
};
use localize::{CMatrix3, Pose};
use nalgebra::Vector3;
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::path::PathBuf;

/// `rig plan calibration`.
#[derive(Debug)]
pub struct CalibrationPlanRequest {
    pub lab: LabSource,
    /// Calibration poses to choose (at least 3).
    pub points: usize,
    /// What the calibration is for.
    pub target: Targets,
    pub out: PathBuf,
    /// Replace the poses lists and scenario.toml of `out`.
    pub force: bool,
    /// Candidate poses drawn in the room.
    pub candidates: usize,
    /// Least distance of a pose from the room's surfaces, m.
    pub margin: Option<f64>,
    /// Least distance of a pose from every sensor, m.
    pub min_distance: Option<f64>,
    /// With a rig.toml: a calibration whose G the plan uses.
    pub calibration: Option<PathBuf>,
    /// Seed of the candidate poses.
    pub seed: u64,
    /// Passes of the exchange at most.
    pub passes: usize,
    /// Rounds of refinement over poses near the chosen ones.
    pub refine: usize,
}

/// Each pose with its roll, as `calib::design` takes them.
pub fn rolled(poses: &[TxPose]) -> Vec<(Pose, f64)> {
    poses.iter().map(|p| (p.pose, p.roll_rad)).collect()
}

/// A small deterministic generator for the candidate pool (splitmix64), so
/// that a plan is repeated exactly from its seed.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Where a calibration pose may be: in the room shrunk by `margin_m`, at
/// least `min_distance_m` from every sensor (a nearer one saturates).
#[derive(Debug, Clone, Copy)]
pub struct Allowed<'a> {
    pub room_m: Vector3<f64>,
    pub sensors_m: &'a [Vector3<f64>],
    pub margin_m: f64,
    pub min_distance_m: f64,
}

/// `count` candidate poses: positions uniform in the room shrunk by
/// `margin_m`, at least `min_distance_m` from every sensor; normals uniform
/// on the sphere; rolls uniform.
pub fn candidate_poses(
    room_m: Vector3<f64>,
    sensors_m: &[Vector3<f64>],
    margin_m: f64,
    min_distance_m: f64,
    count: usize,
    seed: u64,
) -> Result<Vec<TxPose>> {
    let lo = Vector3::repeat(margin_m);
    let hi = room_m - lo;
    if (0..3).any(|i| hi[i] < lo[i]) {
        bail!("a margin of {margin_m} m leaves no room in a room of {room_m:?} m");
    }
    let mut rng = SplitMix(seed ^ 0x6361_6c69_6272_6174);
    let mut out = Vec::with_capacity(count);
    let mut draws = 0usize;
    while out.len() < count {
        draws += 1;
        if draws > 1000 * count.max(1) {
            bail!(
                "no candidate pose at least {min_distance_m} m from every sensor within a margin of {margin_m} m"
            );
        }
        let p = Vector3::from_fn(|i, _| lo[i] + (hi[i] - lo[i]) * rng.next());
        if sensors_m.iter().any(|s| (s - p).norm() < min_distance_m) {
            continue;
        }
        let cos_t = 2.0 * rng.next() - 1.0;
        let azimuth = PI - 2.0 * PI * rng.next();
        let roll = PI - 2.0 * PI * rng.next();
        out.push(TxPose::from_angles(
            p,
            cos_t.clamp(-1.0, 1.0).acos(),
            azimuth,
            roll,
        ));
    }
    Ok(out)
}

/// `per_pose` poses near each of `poses`: moved up to `radius_m` and
/// turned up to `angle_rad`, within the same margins and sensor distance.
pub fn neighbour_poses(
    poses: &[TxPose],
    room: &Allowed<'_>,
    per_pose: usize,
    (radius_m, angle_rad): (f64, f64),
    seed: u64,
) -> Vec<TxPose> {
    let mut rng = SplitMix(seed ^ 0x6e65_6967_6862_6f75);
    let lo = Vector3::repeat(room.margin_m);
    let hi = room.room_m - lo;
    let mut out = Vec::with_capacity(poses.len() * per_pose);
    for p in poses {
        let mut made = 0;
        for _ in 0..50 * per_pose {
            if made == per_pose {
                break;
            }
            let d = Vector3::from_fn(|_, _| 2.0 * rng.next() - 1.0);
            if d.norm() > 1.0 {
                continue;
            }
            let q = p.pose.position_m + d * radius_m;
            if (0..3).any(|i| q[i] < lo[i] || q[i] > hi[i])
                || room
                    .sensors_m
                    .iter()
                    .any(|s| (s - q).norm() < room.min_distance_m)
            {
                continue;
            }
            // A turn about a random axis across the normal.
            let n = p.pose.normal.into_inner();
            let (u, v) = localize::pose::tangent_basis(&n);
            let phi = 2.0 * PI * rng.next();
            let axis = nalgebra::Unit::new_normalize(u * phi.cos() + v * phi.sin());
            let turn = nalgebra::Rotation3::from_axis_angle(&axis, angle_rad * rng.next());
            let normal = turn * n;
            let roll = PI - 2.0 * PI * rng.next();
            out.push(TxPose {
                pose: Pose {
                    position_m: q,
                    normal: nalgebra::Unit::new_normalize(normal),
                },
                roll_rad: roll,
            });
            made += 1;
        }
    }
    out
}

/// A pose as a scenario lists it: `[x, y, z, elevation_deg, azimuth_deg,
/// roll_deg]`, rounded to 0.1 mm and 0.001°.
pub fn pose_row(p: &TxPose) -> Vec<f64> {
    let m = |x: f64| (x * 1e4).round() / 1e4;
    let d = |x: f64| (x.to_degrees() * 1e3).round() / 1e3;
    let q = p.pose.position_m;
    vec![
        m(q.x),
        m(q.y),
        m(q.z),
        d(p.pose.elevation_rad()),
        d(p.pose.azimuth_rad()),
        d(p.roll_rad),
    ]
}

fn from_row(r: &[f64]) -> TxPose {
    TxPose::from_angles(
        Vector3::new(r[0], r[1], r[2]),
        r[3].to_radians(),
        r[4].to_radians(),
        r.get(5).copied().unwrap_or(0.0).to_radians(),
    )
}

/// What `rig plan calibration` found and wrote.
#[derive(Debug, Clone)]
pub struct CalibrationPlan {
    /// As the scenario lists them (degrees).
    pub poses: Vec<Vec<f64>>,
    /// The predicted RMS position bound including the calibration's
    /// uncertainty, m: with the given poses (from a scenario), greedy, planned.
    pub given_m: Option<f64>,
    pub greedy_m: f64,
    /// After the exchange over the pool, before the refinement.
    pub exchanged_m: f64,
    /// Swaps the refinement accepted.
    pub refine_swaps: usize,
    pub planned_m: f64,
    /// The same bound with G known exactly, m: what no calibration beats.
    pub known_g_m: f64,
    pub selection: PointSelection,
    pub candidates: usize,
    pub targets: usize,
    pub files: Vec<PathBuf>,
}

impl CalibrationPlan {
    pub fn ratio(&self) -> Option<f64> {
        self.given_m.map(|g| self.planned_m / g)
    }

    pub fn summary(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{} candidate poses, {} target poses; greedy then exchange ({} swaps, from {})",
            self.candidates,
            self.targets,
            self.selection.swaps,
            if self.selection.from_start == 0 {
                "the greedy set"
            } else {
                "the given poses"
            }
        );
        let _ = writeln!(
            s,
            "RMS position bound with the calibration's uncertainty: greedy {:.5} cm, exchanged {:.5} cm, refined ({} swaps) {:.5} cm (G known: {:.5} cm)",
            self.greedy_m * 100.0,
            self.exchanged_m * 100.0,
            self.refine_swaps,
            self.planned_m * 100.0,
            self.known_g_m * 100.0
        );
        if let (Some(given), Some(r)) = (self.given_m, self.ratio()) {
            let _ = writeln!(
                s,
                "the given {} poses: {:.5} cm; planned {:.3}× the given",
                self.poses.len(),
                given * 100.0,
                r
            );
        }
        let names: Vec<String> = self.files.iter().map(|f| f.display().to_string()).collect();
        let _ = writeln!(s, "wrote {}", names.join(", "));
        s
    }
}

/// Plan the calibration poses and write them (module doc).
pub fn plan_calibration(a: &CalibrationPlanRequest) -> Result<CalibrationPlan> {
    for name in [
        "calibration-poses.csv",
        "calibration-poses.toml",
        "scenario.toml",
    ] {
        crate::inputs::refuse_to_overwrite(&a.out.join(name), a.force)?;
    }
    let lab = load_lab(&a.lab)?;
    let targets = targets(&a.target, &lab)?;
    if targets.is_empty() {
        bail!("no target poses to plan for");
    }
    let config = &lab.config;
    // The G to plan with: the lab's true G (a virtual lab knows it), a
    // calibration's, or the nominal one.
    let g: Vec<CMatrix3> = match (&lab.scenario, &a.calibration) {
        (Some(s), _) => {
            let vlab = fixtures::simulate::VirtualLab::new(s)?;
            config
                .sensors
                .iter()
                .map(|c| {
                    vlab.sensor(localize::SensorAddress(c.address))
                        .map(|l| l.g_true)
                })
                .collect::<Result<_, _>>()?
        }
        (None, Some(path)) => {
            let LabSource::Config(config_path) = &a.lab else {
                unreachable!("a scenario's lab is matched above")
            };
            let cal = crate::inputs::read_calibration(
                path,
                config,
                config_path,
                calib::CalibrationFile::read,
            )?;
            config
                .sensors
                .iter()
                .map(|c| {
                    cal.sensor(localize::SensorAddress(c.address))
                        .map(|s| s.g())
                        .with_context(|| format!("{}: no sensor {}", path.display(), c.address))
                })
                .collect::<Result<_>>()?
        }
        (None, None) => config.sensors.iter().map(|s| s.nominal_g()).collect(),
    };
    let model = CalibrationModel::new(&config.host(), g)?;
    let (margin, min_d) = match &lab.scenario {
        Some(s) => (
            a.margin.unwrap_or(s.file.calibration.margin_m),
            a.min_distance
                .unwrap_or(s.file.calibration.min_sensor_distance_m),
        ),
        None => (a.margin.unwrap_or(0.4), a.min_distance.unwrap_or(1.0)),
    };
    let room = Vector3::from(config.room.size_m);
    let mut pool = candidate_poses(
        room,
        &model.sensors_m,
        margin,
        min_d,
        a.candidates.max(a.points),
        a.seed,
    )?;
    let candidates = pool.len();
    // The given poses join the pool as a second start of the exchange, so
    // the plan is never predicted worse than them.
    let given: Vec<TxPose> = match &lab.scenario {
        Some(s) => fixtures::poses::calibration_poses(s)?,
        None => Vec::new(),
    };
    let given_idx: Vec<usize> = (pool.len()..pool.len() + given.len()).collect();
    pool.extend(given.iter().copied());
    let steps = crate::report::Steps::new("plan");
    let prediction = Prediction::new(&model, &rolled(&pool), &targets)?;
    steps.done(format_args!(
        "{candidates} candidate poses and {} given predicted for {} targets",
        given.len(),
        targets.len()
    ));
    let starts = if given.len() == a.points {
        vec![given_idx.clone()]
    } else {
        Vec::new()
    };
    let selection = choose_points(
        &prediction.factors,
        &prediction.base,
        &prediction.weight,
        a.points,
        &starts,
        &ExchangeOptions {
            max_passes: a.passes,
        },
    )
    .context("choosing the calibration poses")?;
    let mut chosen: Vec<TxPose> = selection.chosen.iter().map(|&i| pool[i]).collect();
    let exchanged_m = (prediction.known + selection.value).sqrt();
    steps.done(format_args!(
        "{} poses chosen by the exchange: {:.5} cm",
        a.points,
        exchanged_m * 100.0
    ));
    let mut refine_swaps = 0;
    for round in 0..a.refine {
        // Nearer with each round: the pool's spacing, then half of it.
        let scale = 0.5f64.powi(round as i32);
        let mut near = chosen.clone();
        near.extend(neighbour_poses(
            &chosen,
            &Allowed {
                room_m: room,
                sensors_m: &model.sensors_m,
                margin_m: margin,
                min_distance_m: min_d,
            },
            6,
            (0.3 * scale, (20.0f64).to_radians() * scale),
            a.seed.wrapping_add(round as u64),
        ));
        let p = Prediction::new(&model, &rolled(&near), &targets)?;
        let (set, _, swaps) = exchange_from(
            &p.factors,
            &p.base,
            &p.weight,
            (0..chosen.len()).collect(),
            &ExchangeOptions {
                max_passes: a.passes,
            },
        )
        .context("refining the calibration poses")?;
        refine_swaps += swaps;
        chosen = set.iter().map(|&i| near[i]).collect();
        steps.done(format_args!(
            "refinement {} of {}: {swaps} swaps",
            round + 1,
            a.refine
        ));
    }
    let poses: Vec<Vec<f64>> = chosen.iter().map(pose_row).collect();
    // The bound of the poses as written (rounded).
    let written: Vec<TxPose> = poses.iter().map(|r| from_row(r)).collect();
    let check = Prediction::new(&model, &rolled(&written), &targets)?;
    let all: Vec<usize> = (0..written.len()).collect();
    let planned_m = check.bound(&all);
    let given_m = (!given.is_empty()).then(|| prediction.bound(&given_idx));

    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut files = Vec::new();
    let csv = a.out.join("calibration-poses.csv");
    std::fs::write(&csv, poses_csv(&poses))
        .with_context(|| format!("cannot write {}", csv.display()))?;
    files.push(csv);
    let table = a.out.join("calibration-poses.toml");
    std::fs::write(&table, poses_toml(&poses, margin, min_d))
        .with_context(|| format!("cannot write {}", table.display()))?;
    files.push(table);
    if let Some(s) = &lab.scenario {
        let planned = planned_scenario(s, &poses)?;
        let path = a.out.join("scenario.toml");
        let text = format!(
            "# {}, its calibration poses chosen by `rig plan calibration` for the lowest\n\
             # bound including the calibration's uncertainty over its trajectory.\n\n{}",
            s.name(),
            toml::to_string(&planned.file).context("cannot write the planned scenario")?
        );
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        files.push(path);
    }
    Ok(CalibrationPlan {
        poses,
        given_m,
        greedy_m: (prediction.known + selection.greedy_value).sqrt(),
        exchanged_m,
        refine_swaps,
        planned_m,
        known_g_m: prediction.known.sqrt(),
        selection,
        candidates,
        targets: targets.len(),
        files,
    })
}

/// The scenario with `poses` as its listed calibration poses; all else
/// (room, sensors and their impairments, trajectory, faults) kept.
pub fn planned_scenario(
    s: &fixtures::scenario::Scenario,
    poses: &[Vec<f64>],
) -> Result<fixtures::scenario::Scenario> {
    let mut file = s.file.clone();
    file.calibration.points = u32::try_from(poses.len()).context("too many poses")?;
    file.calibration.poses = Some(poses.to_vec());
    let text = toml::to_string(&file).context("cannot write the planned scenario")?;
    Ok(fixtures::scenario::Scenario::from_toml_str(
        &text,
        std::path::Path::new("planned scenario"),
    )?)
}

/// The positioner's plan: one pose per line, by the index `MOVE CAL,<i>` takes.
pub fn poses_csv(poses: &[Vec<f64>]) -> String {
    let mut s = String::from("index,x_m,y_m,z_m,elevation_deg,azimuth_deg,roll_deg\n");
    for (i, p) in poses.iter().enumerate() {
        let _ = writeln!(
            s,
            "{i},{},{},{},{},{},{}",
            p[0], p[1], p[2], p[3], p[4], p[5]
        );
    }
    s
}

/// The scenario's `[calibration]` table with the poses listed.
fn poses_toml(poses: &[Vec<f64>], margin_m: f64, min_distance_m: f64) -> String {
    let mut s = format!(
        "# Calibration poses chosen by `rig plan calibration`: [x_m, y_m, z_m, elevation_deg, azimuth_deg, roll_deg].\n\
         [calibration]\npoints = {}\nmargin_m = {margin_m}\nmin_sensor_distance_m = {min_distance_m}\nposes = [\n",
        poses.len()
    );
    for p in poses {
        let _ = writeln!(
            s,
            "  [{}, {}, {}, {}, {}, {}],",
            p[0], p[1], p[2], p[3], p[4], p[5]
        );
    }
    s += "]\n";
    s
}

#[cfg(test)]
mod tests;
