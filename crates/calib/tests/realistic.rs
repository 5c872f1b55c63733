//! The joint calibration on realistic captures of the office from the
//! virtual lab (`fixtures::simulate`): the coil voltages through the node's
//! signal chain (paths, 12-bit ADC, flat-top DFT) and the tachymeter.
//!
//! The ADC's quantisation leaves about 0.08 LSB on every coil's DFT value
//! (`localize::noise`), ten times σ on the divider path, so model.md's bound
//! (σ alone) is out of reach here whatever the calibration. The trajectory
//! is localized with each calibration (weighted by the ADC floors, as the
//! rig does) and held against the bound with those floors (G known), the
//! same bound with the calibration's uncertainty, and the localization with
//! the true G.
//!
//! `cargo test -p calib --test realistic -- --nocapture` prints the numbers.

mod common;

use calib::joint::{JointCalibration, JointOptions, calibrate_joint};
use calib::paper::{PaperOptions, calibrate_capture};
use common::Office;
use fixtures::simulate::Simulation;
use localize::CMatrix3;

impl Office {
    fn joint(&self, sim: &Simulation, adc: bool) -> JointCalibration {
        let t = &self.host.tachymeter;
        calibrate_joint(
            &sim.calibration.capture,
            &self.starts(adc),
            self.lab.moment_am2(),
            self.sigma(),
            t.prisms_m,
            t.sigma_m,
            &JointOptions::default(),
        )
        .expect("joint calibration")
    }

    fn paper(&self, sim: &Simulation) -> Vec<CMatrix3> {
        calibrate_capture(
            &sim.calibration.capture,
            &self.starts(true),
            self.lab.moment_am2(),
            self.sigma(),
            &PaperOptions::default(),
        )
        .expect("paper calibration")
        .iter()
        .map(|f| f.fit.g)
        .collect()
    }
}

#[test]
fn joint_calibration_of_realistic_office_captures() {
    let office = Office::new(None);
    for seed in [1u64, 2, 3] {
        let sim = office.lab.simulate(seed, false).expect("simulates");
        let joint = office.joint(&sim, true);
        assert!(joint.converged);
        assert!(joint.flagged.is_empty(), "seed {seed}: {:?}", joint.flagged);
        let plain = office.joint(&sim, false);
        let runs = office.trajectories(&sim, seed);
        let [crb, floor_bound, cal_bound] = office.bounds(&runs, &joint.sensors, &joint.covariance);
        let truth = office.localize(&runs, &office.g_true(&sim));
        let with_joint = office.localize(&runs, &joint.g());
        let with_plain = office.localize(&runs, &plain.g());
        let with_paper = office.localize(&runs, &office.paper(&sim));
        println!(
            "seed {seed}: bounds: CRB(σ) {} | with ADC floors {} | + calibration {}\n  localized with true G {} | joint {} ({:.2}×/{:.2}× floor bound, {:.2}×/{:.2}× + calibration) | joint ignoring the floors {} | paper {}\n  joint χ²: {:.0} for {:.0} dof (p {:.2}); ignoring the floors {:.0}",
            crb.show(),
            floor_bound.show(),
            cal_bound.show(),
            truth.show(),
            with_joint.show(),
            with_joint.position_m / floor_bound.position_m,
            with_joint.angle_rad / floor_bound.angle_rad,
            with_joint.position_m / cal_bound.position_m,
            with_joint.angle_rad / cal_bound.angle_rad,
            with_plain.show(),
            with_paper.show(),
            joint.consistency.statistic,
            joint.consistency.dof,
            joint.consistency.p_value,
            plain.consistency.statistic,
        );
        // Weighing by the floors, the joint calibration is consistent with
        // its noise model and close to what the data allow.
        assert!(joint.consistency.p_value > 1e-4, "{:?}", joint.consistency);
        assert!(
            with_joint.position_m < 2.0 * cal_bound.position_m,
            "seed {seed}"
        );
        assert!(
            with_joint.angle_rad < 2.0 * cal_bound.angle_rad,
            "seed {seed}"
        );
        assert!(
            with_paper.position_m > 10.0 * with_joint.position_m,
            "seed {seed}"
        );
    }
}
