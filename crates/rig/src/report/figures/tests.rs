use super::*;

#[test]
fn wrap_breaks_at_spaces_within_the_width() {
    assert_eq!(
        wrap("self-calibration (no references), recursive", 30),
        vec!["self-calibration (no", "references), recursive"]
    );
    assert_eq!(wrap("sensors", 30), vec!["sensors"]);
    assert_eq!(
        wrap("averyveryverylongword x", 5),
        vec!["averyveryverylongword", "x"]
    );
}

/// The `cx` of every circle of radius `r` in an SVG.
fn circles(svg: &str, r: &str) -> Vec<f64> {
    svg.split("<circle")
        .skip(1)
        .filter(|c| c.contains(&format!("r=\"{r}\"")))
        .map(|c| {
            let at = c.find("cx=\"").unwrap() + 4;
            c[at..].split('"').next().unwrap().parse().unwrap()
        })
        .collect()
}

#[test]
fn the_room_views_keep_their_legend_beside_the_data() {
    let sensors = [[0.3, 0.3, 0.3], [6.7, 4.7, 2.7], [6.7, 0.3, 2.7]];
    let trajectory: Vec<[f64; 3]> = (0..20)
        .map(|k| [0.4 + 0.32 * f64::from(k), 4.6, 2.6])
        .collect();
    let series = [Series {
        name: "an estimate in the upper right corner".into(),
        positions_m: trajectory.clone(),
        errors_cm: vec![],
    }];
    let view = RoomView {
        room_m: [7.0, 5.0, 3.0],
        sensors_m: &sensors,
        calibration_m: &[[6.6, 4.6, 2.6]],
        trajectory_m: &trajectory,
        series: &series,
    };
    let edge = f64::from(W - LEGEND_W);
    for axes in [(0, 1), (0, 2)] {
        let svg = room_view(&view, axes).unwrap();
        let data = circles(&svg, "2");
        assert_eq!(data.len(), 20);
        assert!(data.iter().all(|&x| x < edge), "{data:?}");
        let keys = circles(&svg, "3");
        assert_eq!(keys.len(), 1);
        assert!(keys[0] > edge);
        // Every legend text starts in the legend column.
        for t in svg.split("<text").skip(1) {
            if t.contains(">sensors<") || t.contains(">calibration poses<") {
                let at = t.find("x=\"").unwrap() + 3;
                let x: f64 = t[at..].split('"').next().unwrap().parse().unwrap();
                assert!(x > edge, "{t}");
            }
        }
    }
}
