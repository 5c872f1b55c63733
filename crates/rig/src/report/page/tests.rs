use super::*;
use localize::design::MapCell;

/// A small page with made-up numbers, the same on every run.
fn synthetic() -> Page {
    let trajectory: Vec<[f64; 3]> = (0..12)
        .map(|k| {
            let t = f64::from(k) / 11.0;
            [1.5 + 4.0 * t, 1.2 + 2.6 * t * t, 1.0 + 0.4 * t]
        })
        .collect();
    let method = |name: &str, scale: f64| {
        let errors: Vec<(u32, f64)> = (0..12u32)
            .map(|k| (k, scale * (1.0 + 0.5 * (f64::from(k) * 0.7).sin())))
            .collect();
        Method {
            series: Series {
                name: name.to_owned(),
                positions_m: trajectory
                    .iter()
                    .zip(&errors)
                    .map(|(p, (_, e))| [p[0] + e / 100.0, p[1] - e / 200.0, p[2]])
                    .collect(),
                errors_cm: errors,
            },
            angle_errors_deg: vec![scale * 0.3; 12],
            converged: 12,
        }
    };
    Page {
        title: "Report of a test".into(),
        against: "the virtual lab's truth".into(),
        room_m: [7.0, 5.0, 3.0],
        sensors_m: vec![
            [0.3, 0.3, 0.3],
            [6.7, 0.3, 2.7],
            [6.7, 4.7, 0.3],
            [0.3, 4.7, 2.7],
        ],
        calibration_m: vec![[2.0, 2.0, 1.0], [4.0, 3.0, 2.0], [5.0, 1.0, 1.5]],
        trajectory_m: trajectory.clone(),
        methods: vec![
            method("uncalibrated", 40.0),
            method("joint calibration", 0.05),
        ],
        bounds: vec![BoundRow {
            name: "Cramér-Rao bound (field noise σ)".into(),
            position_cm: 0.0144,
            angle_deg: 0.0064,
        }],
        band: (0..12u32)
            .map(|k| (k, 0.04 + 0.001 * f64::from(k)))
            .collect(),
        band_name: "bound at the estimates of joint calibration".into(),
        residuals: vec![Residuals {
            method: "joint calibration".into(),
            costs: vec![(1, 70.0), (2, 85.0), (3, 78.0), (4, 90.0)],
        }],
        map: Some(BoundMap {
            title: "Cramér-Rao bound (field noise σ)".into(),
            room_m: [7.0, 5.0, 3.0],
            z_m: 1.2,
            step_m: 1.0,
            cells: (0..35)
                .map(|i| MapCell {
                    x_m: 0.5 + f64::from(i % 7),
                    y_m: 0.5 + f64::from(i / 7),
                    position_m: 1e-4 * (1.0 + f64::from(i % 7 + i / 7)),
                })
                .collect(),
            sensors_m: vec![[0.3, 0.3, 0.3]],
        }),
        room_model: None,
        room_estimates: None,
        files: vec!["rig.toml".into()],
    }
}

/// An SVG's structure: how many of each element, and its texts in order.
fn structure(svg: &str) -> String {
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    let mut texts = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find('<') {
        rest = &rest[i + 1..];
        let name: String = rest
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric())
            .collect();
        if name.is_empty() {
            continue;
        }
        if name == "text" {
            if let (Some(a), Some(b)) = (rest.find('>'), rest.find("</text>")) {
                texts.push(rest[a + 1..b].trim().to_owned());
            }
        }
        *counts.entry(name).or_default() += 1;
    }
    let mut out = String::new();
    for (k, v) in counts {
        let _ = writeln!(out, "{k}: {v}");
    }
    let _ = writeln!(out, "texts: {}", texts.join(" | "));
    out
}

#[test]
fn figure_structure_is_pinned() {
    for (id, _, svg) in synthetic().figures().unwrap() {
        insta::assert_snapshot!(format!("figure_{id}"), structure(&svg));
    }
}

/// A room-aware calibration's panel shows each estimate with its σ and
/// says what the calibration held; a file without a room has none.
#[test]
fn the_room_panel_shows_estimates_and_what_was_held() {
    let scenario = fixtures::scenario::Scenario::office().unwrap();
    let config = crate::sim::host_config(&scenario.host_view());
    let g = localize::CMatrix3::identity();
    let mut moved = calib::SensorCalibration::new(config.sensors[0].sensor_address(), &g, 1.0, 40);
    let surveyed = config.sensors[0].position();
    moved.position_m = Some((surveyed + Vector3::new(0.002, -0.001, 0.0)).into());
    moved.position_sigma_m = Some([0.0005; 3]);
    let held = calib::SensorCalibration::new(config.sensors[1].sensor_address(), &g, 1.0, 40);
    let plain = CalibrationFile::new("joint", vec![held.clone()]);
    assert_eq!(RoomEstimates::from_file("c.toml", &plain, &config), None);
    let mut cal = CalibrationFile::new("joint", vec![moved, held]);
    cal.conductors.push(calib::file::ConductorCalibration {
        plane_z_m: -0.05,
        side: localize::room::Side::Below,
        p_m: [0.356, -0.356],
        p_sigma_m: Some([0.0004, 0.0002]),
    });
    let r = RoomEstimates::from_file("c.toml", &cal, &config).expect("a room");
    let (d, sigma) = r.sensors[0].correction_mm.expect("estimated");
    assert!((d[0] - 2.0).abs() < 1e-9 && (d[1] + 1.0).abs() < 1e-9 && d[2].abs() < 1e-9);
    assert_eq!(sigma, [0.5; 3]);
    assert_eq!(r.sensors[1].correction_mm, None);
    let html = r.html();
    assert!(
        html.contains("<td>2.00, -1.00, 0.00</td><td>0.50, 0.50, 0.50</td>"),
        "{html}"
    );
    assert!(html.contains("the survey (held)") && html.contains("concentric (held)"));
    assert!(
        html.contains(
            "<td>below z = -0.050 m</td><td>0.3560 − 0.3560j</td><td>0.0004, 0.0002</td>"
        ),
        "{html}"
    );
    // Offsets: without the covariance their own σ, marked so; with it
    // the centre's, δ and the offset together (1 mm each here: √2 mm).
    cal.sensors[0].coil_offsets_m = Some([[0.01, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.0]]);
    cal.sensors[0].coil_offsets_sigma_m = Some([[0.004; 3]; 3]);
    let html = RoomEstimates::from_file("c.toml", &cal, &config)
        .unwrap()
        .html();
    assert!(html.contains("<td>4.00 (offset)</td>"), "{html}");
    cal.room_covariance = Some(calib::file::RoomCovarianceRecord::new(
        cal.sensors.iter().map(|s| s.address).collect(),
        1,
        &nalgebra::DMatrix::identity(62, 62).scale(1e-6),
    ));
    let html = RoomEstimates::from_file("c.toml", &cal, &config)
        .unwrap()
        .html();
    assert!(
        html.contains("<td>10.00, 0.00, 0.00</td><td>0.00, 20.00, 0.00</td>"),
        "{html}"
    );
    assert!(html.contains("<td>1.41</td>"), "{html}");
}

#[test]
fn the_page_is_self_contained_and_holds_every_figure() {
    let html = synthetic().html().unwrap();
    for id in ["top", "side", "error", "cdf", "residuals", "map"] {
        assert!(html.contains(&format!("<figure id=\"{id}\">")), "{id}");
    }
    assert!(!html.contains("src=") && !html.contains("href="));
    assert_eq!(html.matches("<svg").count(), 6);
}

#[test]
fn the_demo_page_says_what_the_demo_table_says() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = fixtures::scenario::Scenario::office().unwrap();
    let demo = crate::experiment::run_demo(&scenario, dir.path(), None).unwrap();
    let page = Page::from_dir(dir.path()).unwrap();
    let cases: Vec<_> = demo.rows.iter().filter(|r| r.converged.is_some()).collect();
    assert_eq!(page.methods.len(), cases.len());
    // The demo evaluates its poses before writing them; the page reads
    // the poses files, whose digits agree to about 1e-9.
    for (m, row) in page.methods.iter().zip(&cases) {
        assert_eq!(m.series.name, row.case);
        assert!(
            (m.rmse_position_cm() / (row.rmse_position_m * 100.0) - 1.0).abs() < 1e-7,
            "{}: {} cm vs {} m",
            row.case,
            m.rmse_position_cm(),
            row.rmse_position_m
        );
        assert!((m.rmse_angle_deg() / row.rmse_angle_deg - 1.0).abs() < 1e-7);
        assert_eq!(Some((m.converged, m.series.errors_cm.len())), row.converged);
    }
    let bounds: Vec<_> = demo.rows.iter().filter(|r| r.is_bound()).collect();
    assert_eq!(page.bounds.len(), bounds.len());
    for (b, row) in page.bounds.iter().zip(&bounds) {
        assert_eq!(b.name, row.case);
        assert!((b.position_cm / (row.rmse_position_m * 100.0) - 1.0).abs() < 1e-12);
    }
    // The table prints what the figures plot.
    let html = page.html().unwrap();
    for m in &page.methods {
        assert!(html.contains(&format!("<td>{:.4}</td>", m.rmse_position_cm())));
    }
    assert_eq!(page.calibration_m.len(), 40);
    assert_eq!(page.trajectory_m.len(), 100);
    assert_eq!(page.residuals.len(), 3);
}

/// A headless Chromium, where one is installed.
fn browser() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("MLPS_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|d| {
            ["chromium", "chromium-browser", "google-chrome"]
                .into_iter()
                .map(move |n| d.join(n))
        })
        .find(|p| p.is_file())
}

#[test]
fn every_figure_shows_its_data_in_a_browser() {
    let Some(chromium) = browser() else {
        // CI installs the browser (.ci/run): there a missing one is a failure.
        assert!(
            std::env::var_os("CI").is_none(),
            "no chromium on PATH under CI (set MLPS_CHROMIUM to one)"
        );
        eprintln!("skipped: no chromium on PATH (set MLPS_CHROMIUM to one)");
        return;
    };
    let page = synthetic();
    let dir = tempfile::tempdir().unwrap();
    let html = dir.path().join("report.html");
    std::fs::write(&html, page.html().unwrap()).unwrap();
    let out = std::process::Command::new(&chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
        ])
        .arg(format!(
            "--user-data-dir={}",
            dir.path().join("profile").display()
        ))
        .arg("--dump-dom")
        .arg(format!("file://{}", html.display()))
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&out.stdout);
    assert!(
        dom.contains("<figure"),
        "no page from {}: {}",
        chromium.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let count = |id: &str, tag: &str| -> usize {
        let start = dom
            .find(&format!("id=\"{id}\""))
            .unwrap_or_else(|| panic!("{id} missing"));
        let head = &dom[dom[..start].rfind("<figure").unwrap()..];
        let head = &head[..head.find('>').unwrap()];
        let key = format!("data-{tag}s=\"");
        let at = head
            .find(&key)
            .unwrap_or_else(|| panic!("{id}: the script did not run: {head}"));
        head[at + key.len()..]
            .split('"')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let points: usize = page
        .methods
        .iter()
        .map(|m| m.series.positions_m.len())
        .sum();
    for view in ["top", "side"] {
        // Every estimate drawn, plus a legend key per method.
        assert!(count(view, "circle") >= points, "{view}");
        assert!(count(view, "polyline") >= 1, "{view}: no trajectory");
    }
    assert!(count("error", "polyline") >= page.methods.len());
    assert!(count("error", "polygon") >= 1, "no bound band");
    assert!(count("cdf", "polyline") >= page.methods.len());
    let bars: usize = page.residuals.iter().map(|r| r.costs.len()).sum();
    assert!(count("residuals", "rect") > bars);
    let cells = page.map.as_ref().unwrap().cells.len();
    assert!(count("map", "rect") > cells);
    assert!(count("map", "polygon") >= 1, "no sensor on the map");
}

#[test]
fn every_case_of_the_demo_has_a_colour_of_its_own_whatever_the_figure() {
    let colours: Vec<_> = KNOWN
        .iter()
        .map(|(_, case)| {
            let c = figures::colour_of(case);
            (c.0, c.1, c.2)
        })
        .collect();
    for (i, a) in colours.iter().enumerate() {
        for (j, b) in colours.iter().enumerate().skip(i + 1) {
            assert_ne!(a, b, "{} and {} share a colour", KNOWN[i].1, KNOWN[j].1);
        }
    }
    // By name, not by place: the joint calibration is blue wherever it is.
    assert_eq!(
        figures::colour_of("joint calibration, recursive"),
        figures::colour_of("joint calibration")
    );
}
