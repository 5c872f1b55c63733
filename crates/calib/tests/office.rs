//! The synthetic office of the calibration's tests and benchmarks
//! (`calib::joint::synthetic`) is office.toml as the virtual lab's scenario
//! loader reads it: this test holds it to the scenario, figure by figure.

use calib::joint::synthetic::{SyntheticSetup, office_coil};
use fixtures::Scenario;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn the_tests_office_is_the_labs_office() {
    let lab = Scenario::office().expect("office.toml");
    assert_eq!(office_coil(), lab.file.node.nominal_coil());
    let setup = SyntheticSetup::office(1, 0.7);
    assert_eq!(setup.room_m, lab.room_size_m());
    assert!(close(setup.moment_am2, lab.moment_am2()));
    assert!(close(setup.sigma_a_per_m, lab.sigma_1024_a_per_m()));
    assert_eq!(setup.prism_offsets_m, lab.file.tachymeter.prisms_m);
    assert_eq!(setup.sensors.len(), lab.sensors.len());
    for (s, spec) in setup.sensors.iter().zip(&lab.sensors) {
        assert_eq!(s.position_m.as_slice(), spec.position_m.as_slice());
        assert_eq!(s.rotation_deg, spec.rotation_deg);
    }
}
