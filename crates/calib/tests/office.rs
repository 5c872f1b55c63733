//! The office that the phasor-level tests and benchmarks read
//! (`localize::testkit`, `calib::joint::synthetic`) is office.toml itself,
//! read by a small reader of its own; this test holds that reader to the
//! scenario loader of the virtual lab, figure by figure.

use calib::joint::synthetic::{SyntheticSetup, office_coil};
use fixtures::Scenario;
use localize::testkit::office;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn the_tests_office_is_the_labs_office() {
    let lab = Scenario::office().expect("office.toml");
    let file = &lab.file;
    let o = office();
    assert!(close(o.moment_am2, lab.moment_am2()));
    assert!(close(o.sigma_a_per_m, lab.sigma_1024_a_per_m()));
    assert_eq!(o.room_m, lab.room_size_m());
    assert_eq!(o.sensor_positions_m.len(), lab.sensors.len());
    for ((p, r), s) in o
        .sensor_positions_m
        .iter()
        .zip(&o.sensor_rotations_deg)
        .zip(&lab.sensors)
    {
        assert_eq!(p.as_slice(), s.position_m.as_slice(), "{}", s.address);
        assert_eq!(*r, s.rotation_deg, "{}", s.address);
    }
    assert_eq!(o.prisms_m, file.tachymeter.prisms_m);
    assert_eq!(o.waypoints.as_slice(), file.trajectory.waypoints.as_slice());
    assert_eq!(office_coil(), file.node.nominal_coil());
    let setup = SyntheticSetup::office(1, 0.7);
    assert_eq!(setup.room_m, lab.room_size_m());
    assert!(close(setup.moment_am2, lab.moment_am2()));
    for (s, spec) in setup.sensors.iter().zip(&lab.sensors) {
        assert_eq!(s.position_m.as_slice(), spec.position_m.as_slice());
        assert_eq!(s.rotation_deg, spec.rotation_deg);
    }
}
