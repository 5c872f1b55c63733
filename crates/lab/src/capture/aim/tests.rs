use super::*;
use localize::rotation::tx_body_rotation;

fn body() -> [Vector3<f64>; 3] {
    [
        Vector3::new(0.12, 0.0, 0.08),
        Vector3::new(-0.06, 0.104, 0.08),
        Vector3::new(-0.06, -0.104, 0.08),
    ]
}

#[test]
fn directions_follow_the_geocom_convention() {
    let s = Vector3::new(1.0, 1.0, 1.0);
    let (hz, v) = direction(&s, &Vector3::new(1.0, 2.0, 1.0));
    assert!(hz.abs() < 1e-12 && (v - PI / 2.0).abs() < 1e-12);
    let (hz, _) = direction(&s, &Vector3::new(2.0, 1.0, 1.0));
    assert!((hz - PI / 2.0).abs() < 1e-12);
    let (hz, v) = direction(&s, &Vector3::new(0.0, 1.0, 2.0));
    assert!((hz - 1.5 * PI).abs() < 1e-12 && (v - PI / 4.0).abs() < 1e-12);
}

#[test]
fn two_prisms_and_the_normal_put_the_third_at_one_of_two_points() {
    let r = tx_body_rotation(0.7, -0.4, 1.9);
    let t = Vector3::new(3.0, 2.0, 1.2);
    let truth = body().map(|b| t + r * b);
    // The normal as the field gives it: a few degrees off, either sign.
    let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), 0.08);
    for normal in [tilt * r * Vector3::z(), -(tilt * r * Vector3::z())] {
        for (a, b, c) in [(0, 1, 2), (2, 0, 1), (1, 2, 0), (1, 0, 2)] {
            let cands = third_candidates(&body(), truth[a], truth[b], &normal);
            assert_eq!(cands.len(), 2, "{cands:?}");
            let nearest = cands
                .iter()
                .map(|p| (p - truth[c]).norm())
                .fold(f64::INFINITY, f64::min);
            // A normal 0.08 rad off moves the point by about that much
            // of the triangle's height (0.18 m).
            assert!(nearest < 0.02, "{nearest}");
        }
    }
}

#[test]
fn the_circle_about_two_prisms_passes_the_third_whatever_the_normal() {
    let r = tx_body_rotation(0.7, -0.4, 1.9);
    let t = Vector3::new(3.0, 2.0, 1.2);
    let truth = body().map(|b| t + r * b);
    let off = Rotation3::from_axis_angle(&Vector3::y_axis(), 1.0) * r * Vector3::z();
    let points = third_circle(&body(), truth[0], truth[1], &off);
    // 20° steps on a circle of 0.18 m: within 0.032 m of any point on it.
    let nearest = points
        .iter()
        .map(|p| (p - truth[2]).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(nearest < 0.035, "{nearest}");
    assert!(points.len() >= 16 && points.len() <= 18, "{}", points.len());
}

#[test]
fn unnamed_prisms_get_the_handedness_nearer_the_prior() {
    let r = tx_body_rotation(1.0, 0.5, 0.3);
    let t = Vector3::new(2.0, 3.0, 1.0);
    let truth = body().map(|b| t + r * b);
    let shuffled = [truth[2], truth[0], truth[1]];
    let mirrored = [truth[1], truth[0], truth[2]];
    for m in [shuffled, mirrored] {
        let ((_, fit), mirror) =
            fit_unnamed(&body(), &m, &(t + Vector3::new(0.05, 0.0, 0.0))).unwrap();
        let (_, other) = mirror.expect("an equilateral triangle fits both ways");
        assert!((other.pose.position_m - t).norm() > 0.15);
        assert!((fit.pose.position_m - t).norm() < 1e-9);
        assert!((fit.pose.normal.into_inner() - r * Vector3::z()).norm() < 1e-9);
    }
}
