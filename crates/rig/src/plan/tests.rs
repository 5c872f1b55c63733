use super::*;

/// The shipped office as `--scenario` names it.
pub(super) fn office_lab() -> LabSource {
    LabSource::Scenario(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/scenarios/office.toml"),
    )
}

/// The office's rig.toml written into `dir`, as a lab's own would be.
pub(super) fn office_rig_toml(dir: &Path) -> PathBuf {
    let office = fixtures::scenario::Scenario::office().unwrap();
    let config = crate::sim::host_config(&office.host_view());
    let rig = dir.join("lab.toml");
    std::fs::write(&rig, config.to_toml()).unwrap();
    rig
}

/// The targets as by default: the scenario's trajectory.
/// The walls and `more`, as `--surfaces` gives them (sorted).
fn walls_and<const N: usize>(more: [Surface; N]) -> Vec<Surface> {
    let mut all: Vec<Surface> = Surface::WALLS.into_iter().chain(more).collect();
    all.sort();
    all
}

fn args(out: &Path, surfaces: &[Surface], spacing: f64) -> SensorsPlanRequest {
    SensorsPlanRequest {
        lab: office_lab(),
        target: Targets::ScenarioTrajectory,
        count: 8,
        out: out.to_owned(),
        force: false,
        surfaces: surfaces.to_vec(),
        offset: 0.3,
        spacing,
        min_distance: None,
    }
}

#[test]
fn a_coarse_office_plan_beats_the_edges_and_writes_a_loadable_lab() {
    let dir = tempfile::tempdir().unwrap();
    let plan = plan_sensors(&args(dir.path(), &walls_and([Surface::Ceiling]), 1.2)).unwrap();
    assert!(plan.ratio() < 0.5, "{}", plan.summary());
    // Each sensor's surface as a person says it, not as the code names it.
    let summary = plan.summary();
    assert!(summary.contains(", on the "), "{summary}");
    assert!(
        !summary.contains("Wall") && !summary.contains("Ceiling"),
        "{summary}"
    );
    let scenario = fixtures::scenario::Scenario::load(&dir.path().join("scenario.toml")).unwrap();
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
    let rms = design::rms_position_bound(&planned, &t, config.moment_am2, config.sigma_a_per_m());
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
    let every = walls_and([Surface::Ceiling, Surface::Floor]);
    let no_floor = walls_and([Surface::Ceiling]);
    for (surfaces, most) in [(every, 0.15), (no_floor, 0.25)] {
        let dir = tempfile::tempdir().unwrap();
        let plan = plan_sensors(&args(dir.path(), &surfaces, 0.25)).unwrap();
        print!("{surfaces:?}:\n{}", plan.summary());
        assert!(plan.ratio() <= most, "{surfaces:?}: {}", plan.ratio());
        let scenario =
            fixtures::scenario::Scenario::load(&dir.path().join("scenario.toml")).unwrap();
        let out = dir.path().join("lab");
        let demo = crate::experiment::run_demo(&scenario, &out, None).unwrap();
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
        assert!(joint <= 1.2 * bound, "{surfaces:?}: {joint} vs {bound}");
        assert!((sigma_only / plan.planned_rms_m - 1.0).abs() < 0.05);
    }
}

#[test]
fn a_rig_toml_plans_over_a_volume_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let rig = office_rig_toml(dir.path());
    let out = dir.path().join("plan");
    let request = crate::cli::tests::request(&[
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
    let crate::commands::Request::Plan(PlanRequest::Sensors(a)) = request else {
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
    // Refused where it is parsed, before x.toml is looked for.
    let e = crate::cli::tests::request(&[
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
    .unwrap_err()
    .to_string();
    assert!(e.contains("--volume"), "{e}");
}

#[test]
fn tx_plan_scales_the_current_by_the_bound_ratio() {
    let a = TxPlanRequest {
        lab: office_lab(),
        target: Targets::ScenarioTrajectory,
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

#[test]
fn a_plan_does_not_write_over_a_rig_toml_unless_forced() {
    let dir = tempfile::tempdir().unwrap();
    let kept = "# a rig.toml someone edited by hand\n";
    std::fs::write(dir.path().join("rig.toml"), kept).unwrap();
    let mut a = args(dir.path(), &walls_and([Surface::Ceiling]), 1.2);
    let e = plan_sensors(&a).unwrap_err().to_string();
    assert!(
        e.contains("rig.toml exists: rig does not write over it (--force replaces it)"),
        "{e}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.path().join("rig.toml")).unwrap(),
        kept
    );
    a.force = true;
    plan_sensors(&a).unwrap();
    assert_ne!(
        std::fs::read_to_string(dir.path().join("rig.toml")).unwrap(),
        kept
    );
}
