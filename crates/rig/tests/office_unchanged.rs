//! The room's keys default to model.md's room: office.toml's simulation
//! (seed 7, with noise) writes the very bytes it wrote before the room
//! existed. The hashes are FNV-1a 64 of the files main's `rig simulate`
//! wrote before the room model landed.

use rig::experiment::simulate_into;
use std::path::Path;

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[test]
fn office_captures_do_not_change_by_a_bit() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/scenarios/office.toml");
    let files = simulate_into(&scenario, dir.path(), Some(7), false).unwrap();
    for (path, expected) in [
        (&files.calibration, 0x29c6_d50a_7ce0_6cc1u64),
        (&files.trajectory, 0xd237_ca4a_d684_d8e6),
        (&files.calibration_truth, 0x2bb8_11e6_34f4_44d9),
        (&files.trajectory_truth, 0x3cd2_312f_e020_8508),
        (&files.config, 0xce4e_f935_29de_fa1e),
    ] {
        let got = fnv1a(&std::fs::read(path).unwrap());
        assert_eq!(got, expected, "{} changed: {got:#x}", path.display());
    }
}
