use super::*;
use crate::plan::tests::{office_lab, office_rig_toml};
use fixtures::scenario::Scenario;
use lab::config::RigConfig;
use lab::pipeline::{self, CalibrationMethod};
use localize::localizer::StartMode;
use nalgebra::DMatrix;
use std::path::Path;

fn office_model(office: &Scenario) -> (RigConfig, CalibrationModel) {
    let config = crate::sim::host_config(&office.host_view());
    let lab = fixtures::simulate::VirtualLab::new(office).unwrap();
    let g = config
        .sensors
        .iter()
        .map(|c| {
            lab.sensor(localize::SensorAddress(c.address))
                .unwrap()
                .g_true
        })
        .collect();
    let model = CalibrationModel::new(&config.host(), g).unwrap();
    (config, model)
}

fn trajectory(office: &Scenario) -> Vec<Pose> {
    fixtures::poses::trajectory_poses(office)
        .unwrap()
        .into_iter()
        .map(|p| p.pose)
        .collect()
}

/// The paths and saturations the plan predicts are the virtual lab's
/// (noise-free office calibration, every sensor at every pose).
#[test]
fn predicted_paths_are_the_labs() {
    let office = Scenario::office().unwrap();
    let (_, model) = office_model(&office);
    let run = fixtures::simulate::VirtualLab::new(&office)
        .unwrap()
        .run(localize::capture::CaptureKind::Calibration, 1, true)
        .unwrap();
    let poses = fixtures::poses::calibration_poses(&office).unwrap();
    let (mut same, mut all, mut saturated) = (0, 0, 0);
    for (record, pose) in run.capture.records.iter().zip(&poses) {
        for (i, addr) in office.sensors.iter().map(|s| s.address).enumerate() {
            let r = record.reading(addr).unwrap();
            let predicted = model.reading(i, &pose.pose);
            all += 1;
            saturated += usize::from(r.any_saturated());
            match predicted {
                None => same += usize::from(r.any_saturated()),
                Some(p) => {
                    same += usize::from(!r.any_saturated() && p.paths == r.path);
                }
            }
        }
    }
    assert!(same * 100 >= all * 97, "{same} of {all} agree");
    assert!(saturated < all);
}

/// Calibrate in the virtual lab with `poses` listed and localize the
/// trajectory: the RMS bound including the joint calibration's own
/// covariance, and the joint calibration's RMS position error, m.
fn in_the_lab(s: &Scenario, seed: u64) -> (f64, f64) {
    let sim = fixtures::simulate::simulate(s, seed, false).unwrap();
    let config = crate::sim::host_config(&s.host_view());
    let mut cal = sim.calibration.capture.clone();
    crate::inputs::resolve_labels(&config, &mut cal).unwrap();
    let joint = pipeline::calibrate_with(&config, &cal, CalibrationMethod::Joint)
        .unwrap()
        .file;
    let traj = &sim.trajectory;
    let b = pipeline::bound(&config, &traj.capture, Some(&traj.truth), Some(&joint)).unwrap();
    let poses =
        pipeline::localize(&config, &traj.capture, Some(&joint), StartMode::Recursive).unwrap();
    let e = pipeline::evaluate(&traj.capture, &poses, Some(&traj.truth)).unwrap();
    (b.calibrated_rmse_position_m.unwrap(), e.rmse_position_m)
}

fn args(out: &Path, candidates: usize, passes: usize, refine: usize) -> CalibrationPlanRequest {
    CalibrationPlanRequest {
        lab: office_lab(),
        points: 40,
        target: Targets::ScenarioTrajectory,
        out: out.to_owned(),
        force: false,
        candidates,
        margin: None,
        min_distance: None,
        calibration: None,
        seed: 1,
        passes,
        refine,
    }
}

/// Lab ratios (planned / office's poses) over `seeds`: of the mean squared
/// bound with the calibration and of the mean squared error, as RMS ratios.
fn lab_ratios(planned: &Scenario, seeds: &[u64]) -> (f64, f64) {
    let office = Scenario::office().unwrap();
    let (mut b, mut e) = ([0.0; 2], [0.0; 2]);
    for &seed in seeds {
        for (i, s) in [&office, planned].into_iter().enumerate() {
            let (bound, err) = in_the_lab(s, seed);
            println!(
                "seed {seed}, {}: bound with the calibration {:.5} cm, joint calibration's error {:.5} cm",
                ["office.toml's poses", "planned poses"][i],
                bound * 100.0,
                err * 100.0
            );
            b[i] += bound * bound;
            e[i] += err * err;
        }
    }
    ((b[1] / b[0]).sqrt(), (e[1] / e[0]).sqrt())
}

/// A coarse plan (a small pool, one exchange pass) still lowers the bound
/// the joint calibration reaches in the lab.
#[test]
fn a_coarse_office_plan_calibrates_better_in_the_lab() {
    let dir = tempfile::tempdir().unwrap();
    let plan = plan_calibration(&args(dir.path(), 80, 1, 0)).unwrap();
    let predicted = plan.ratio().unwrap();
    assert!(predicted < 0.97, "{}", plan.summary());
    let planned = Scenario::load(&dir.path().join("scenario.toml")).unwrap();
    assert_eq!(planned.file.calibration.poses.as_ref().unwrap().len(), 40);
    // Everything but the calibration poses is the office's.
    let office = Scenario::office().unwrap();
    assert_eq!(planned.file.sensor, office.file.sensor);
    assert_eq!(planned.file.trajectory, office.file.trajectory);
    let (bound, _) = lab_ratios(&planned, &[7]);
    assert!(bound < 0.97, "lab: {bound:.3}× (predicted {predicted:.3}×)");
    let csv = std::fs::read_to_string(dir.path().join("calibration-poses.csv")).unwrap();
    assert_eq!(csv.lines().count(), 41);
}

/// `log det(I + L S⁻¹ Lᵀ)`: how much a point adds to `log det S`.
fn log_det_gain(s_inv: &DMatrix<f64>, l: &DMatrix<f64>) -> f64 {
    let mut c = l * s_inv * l.transpose();
    for i in 0..c.nrows() {
        c[(i, i)] += 1.0;
    }
    let chol = c.cholesky().unwrap();
    2.0 * chol.l().diagonal().iter().map(|x| x.ln()).sum::<f64>()
}

/// D-optimality on G alone, for comparison: greedy on `log det S`, then
/// the exchange on it, over the same pool; it does not look at the targets.
fn d_optimal(p: &Prediction, count: usize) -> Vec<usize> {
    let n = p.base.nrows();
    let info = |set: &[usize]| localize::design::calibration::information(&p.factors, &p.base, set);
    let mean_diag =
        p.factors.iter().map(|l| l.norm_squared()).sum::<f64>() / (p.factors.len() * n) as f64;
    let ridge = DMatrix::<f64>::identity(n, n) * 1e-9 * mean_diag;
    let mut chosen: Vec<usize> = Vec::new();
    while chosen.len() < count {
        let s_inv = (info(&chosen) + &ridge).cholesky().unwrap().inverse();
        let best = (0..p.factors.len())
            .filter(|c| !chosen.contains(c))
            .max_by(|&a, &b| {
                log_det_gain(&s_inv, &p.factors[a]).total_cmp(&log_det_gain(&s_inv, &p.factors[b]))
            })
            .unwrap();
        chosen.push(best);
    }
    for _ in 0..5 {
        let mut improved = false;
        for slot in 0..count {
            let out = chosen[slot];
            let without: Vec<usize> = chosen.iter().copied().filter(|&c| c != out).collect();
            let s_inv = info(&without).cholesky().unwrap().inverse();
            let keep = log_det_gain(&s_inv, &p.factors[out]);
            let best = (0..p.factors.len())
                .filter(|c| !chosen.contains(c))
                .map(|c| (c, log_det_gain(&s_inv, &p.factors[c])))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            if best.1 > keep + 1e-9 {
                chosen[slot] = best.0;
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    chosen
}

/// The office, 40 poses at the default pool: predicted and measured in the
/// lab over five noise draws; D-optimality on G alone over the same pool,
/// predicted, for comparison.
/// `cargo test --release -p rig --lib plan::calibration::tests::office -- --ignored --nocapture`
#[test]
#[ignore = "the full plan and ten lab calibrations, about three minutes"]
fn office_calibration_plan_in_the_lab() {
    let dir = tempfile::tempdir().unwrap();
    let plan = plan_calibration(&args(dir.path(), 400, 20, 2)).unwrap();
    print!("{}", plan.summary());
    let predicted = plan.ratio().unwrap();
    let planned = Scenario::load(&dir.path().join("scenario.toml")).unwrap();
    let (bound, error) = lab_ratios(&planned, &[1, 2, 3, 4, 5]);
    println!(
        "predicted {predicted:.3}×; lab: bound with the calibration {bound:.3}×, joint calibration's RMS error {error:.3}×"
    );
    let office = Scenario::office().unwrap();
    let (_, model) = office_model(&office);
    let mut pool = candidate_poses(
        Vector3::new(7.0, 5.0, 3.0),
        &model.sensors_m,
        0.4,
        1.0,
        400,
        1,
    )
    .unwrap();
    let given = fixtures::poses::calibration_poses(&office).unwrap();
    pool.extend(given.iter().copied());
    let p = Prediction::new(&model, &rolled(&pool), &trajectory(&office)).unwrap();
    let given_idx: Vec<usize> = (400..440).collect();
    let d = p.bound(&d_optimal(&p, 40)) / p.bound(&given_idx);
    println!("D-optimal on G alone over the same pool: predicted {d:.3}× the given");
    assert!(predicted <= 0.9, "predicted {predicted}");
    assert!(bound <= 0.9, "lab bound {bound}");
    assert!(
        predicted < d,
        "the targets' weight should beat D-optimality"
    );
    assert!(error < 1.0, "lab error {error}");
}

#[test]
fn candidates_keep_the_margins_and_the_sensor_distance() {
    let office = Scenario::office().unwrap();
    let sensors: Vec<_> = office.sensors.iter().map(|s| s.position_m).collect();
    let room = Vector3::new(7.0, 5.0, 3.0);
    let c = candidate_poses(room, &sensors, 0.4, 1.0, 300, 3).unwrap();
    assert_eq!(c.len(), 300);
    for p in &c {
        let q = p.pose.position_m;
        assert!((0..3).all(|i| q[i] >= 0.4 && q[i] <= room[i] - 0.4), "{q}");
        assert!(sensors.iter().all(|s| (s - q).norm() >= 1.0));
    }
    assert_eq!(
        c,
        candidate_poses(room, &sensors, 0.4, 1.0, 300, 3).unwrap()
    );
    assert!(candidate_poses(room, &sensors, 3.0, 1.0, 5, 3).is_err());
}

#[test]
fn a_rig_toml_plans_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let rig = office_rig_toml(dir.path());
    let out = dir.path().join("plan");
    let request = crate::cli::tests::request(&[
        "rig",
        "plan",
        "calibration",
        "--config",
        rig.to_str().unwrap(),
        "--points",
        "12",
        "--for",
        "2,1.5,1,5,3.5,1.6",
        "--grid",
        "2",
        "--candidates",
        "40",
        "--passes",
        "1",
        "--refine",
        "1",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    let crate::commands::Request::Plan(crate::plan::PlanRequest::Calibration(a)) = request else {
        panic!("not plan calibration");
    };
    let plan = plan_calibration(&a).unwrap();
    assert_eq!(plan.poses.len(), 12);
    assert!(plan.given_m.is_none());
    assert!(plan.planned_m.is_finite() && plan.planned_m > plan.known_g_m);
    assert!(!out.join("scenario.toml").exists());
    let table: toml::Table =
        toml::from_str(&std::fs::read_to_string(out.join("calibration-poses.toml")).unwrap())
            .unwrap();
    assert_eq!(table["calibration"]["poses"].as_array().unwrap().len(), 12);
}
