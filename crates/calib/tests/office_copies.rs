//! The office that the phasor-level tests and benchmarks use
//! (`localize::testkit`, `calib::joint::synthetic`) is a copy of
//! `crates/fixtures/scenarios/office.toml`, kept so that those crates need no
//! scenario loader; this test ties every copied figure to the file, so that a
//! change of the office shows here rather than as a silent drift.

use calib::joint::synthetic::{
    OFFICE_PRISMS_M, OFFICE_ROTATIONS_DEG, OFFICE_WAYPOINTS, SyntheticSetup, office_coil,
};
use fixtures::Scenario;
use localize::testkit::{OFFICE_MOMENT_AM2, office_sensor_positions, office_sigma};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn the_copied_office_is_office_toml() {
    let office = Scenario::office().expect("office.toml");
    let file = &office.file;
    assert!(close(OFFICE_MOMENT_AM2, office.moment_am2()));
    assert!(close(office_sigma(), office.sigma_1024_a_per_m()));
    let positions = office_sensor_positions();
    assert_eq!(positions.len(), office.sensors.len());
    for ((p, r), s) in positions
        .iter()
        .zip(OFFICE_ROTATIONS_DEG)
        .zip(&office.sensors)
    {
        assert_eq!(p.as_slice(), s.position_m.as_slice(), "{}", s.address);
        assert_eq!(r, s.rotation_deg, "{}", s.address);
    }
    assert_eq!(OFFICE_PRISMS_M, file.tachymeter.prisms_m);
    assert_eq!(
        OFFICE_WAYPOINTS.as_slice(),
        file.trajectory.waypoints.as_slice()
    );
    let setup = SyntheticSetup::office(1, 0.7);
    assert_eq!(setup.room_m, office.room_size_m());
    assert!(close(setup.moment_am2, office.moment_am2()));
    assert_eq!(office_coil(), file.node.nominal_coil());
    for (s, spec) in setup.sensors.iter().zip(&office.sensors) {
        assert_eq!(s.position_m.as_slice(), spec.position_m.as_slice());
        assert_eq!(s.rotation_deg, spec.rotation_deg);
    }
}
