//! The real-hardware tier: built to run with the `hardware-tests` feature,
//! where the instruments' ports are named by environment variables
//! (MLPS_GATEWAY_PORT, MLPS_TX_PORT and optionally MLPS_TACHYMETER_PORT,
//! MLPS_POSITIONER_PORT, MLPS_BAUD) and MLPS_RIG_TOML names the lab's
//! rig.toml. Without the feature every test here is reported as ignored,
//! never as a pass; with it, a variable that is missing fails the test.
//! See TESTING.md.

use lab::capture::LinkMode;
use lab::config::{DevicesConfig, PortConfig, RigConfig};
use std::path::PathBuf;

fn lab_config() -> RigConfig {
    let var = |k: &str| std::env::var(k).ok();
    let (Some(gateway), Some(tx), Some(toml)) = (
        var("MLPS_GATEWAY_PORT"),
        var("MLPS_TX_PORT"),
        var("MLPS_RIG_TOML"),
    ) else {
        panic!(
            "the hardware tier needs MLPS_GATEWAY_PORT, MLPS_TX_PORT and MLPS_RIG_TOML (see TESTING.md)"
        );
    };
    let baud = var("MLPS_BAUD")
        .and_then(|b| b.parse().ok())
        .unwrap_or(115_200);
    let port = |p: String| PortConfig {
        path: PathBuf::from(p),
        baud,
    };
    let mut config = RigConfig::read(&PathBuf::from(toml)).expect("MLPS_RIG_TOML reads");
    config.devices = Some(DevicesConfig {
        gateway: port(gateway),
        tx: port(tx),
        tachymeter: var("MLPS_TACHYMETER_PORT").map(port),
        positioner: var("MLPS_POSITIONER_PORT").map(port),
    });
    config
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs the lab's instruments and --features hardware-tests"
)]
fn every_configured_device_answers() {
    let config = lab_config();
    let r = lab::capture::commands::devices_report(&config, &LinkMode::Serial).unwrap();
    print!("{r}");
    assert!(r.all_answered());
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs the lab's instruments and --features hardware-tests"
)]
fn the_nodes_take_the_configured_settings() {
    let config = lab_config();
    let nodes = lab::capture::commands::configure(&config, &LinkMode::Serial).unwrap();
    assert_eq!(nodes.len(), config.sensors.len());
}
