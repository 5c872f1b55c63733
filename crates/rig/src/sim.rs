//! The virtual lab as its host sees it: the rig.toml a host of a scenario
//! starts from, written on the lab's side so that the configuration itself
//! knows nothing of scenarios.

use fixtures::scenario::HostView;
use lab::config::{
    CoilConfig, ConductorConfig, NodeConfig, NoiseConfig, PathMode, RigConfig, RoomConfig,
    SensorConfig, TxConfig,
};
use vocab::{CoilModelKey, TxModelKey};

/// The configuration a host of the virtual lab starts from: only what a
/// person in the lab would know (nominal electronics, no impairments).
pub fn host_config(view: &HostView) -> RigConfig {
    let coil = |c: &localize::sensor_model::Coil| CoilConfig {
        area_m2: c.area_m2,
        inductance_h: c.inductance_h,
        resistance_ohm: c.resistance_ohm,
        capacitance_f: c.capacitance_f,
    };
    RigConfig {
        frequency_hz: view.frequency_hz,
        moment_am2: view.moment_am2,
        noise: NoiseConfig {
            sigma_a_per_m: view.sigma_h_a_per_m * (f64::from(view.dft_length) / 1024.0).sqrt(),
        },
        room: RoomConfig {
            size_m: view.room_size_m,
            survey_sigma_m: None,
            coil_offset_sigma_m: None,
        },
        node: NodeConfig {
            dft_length: view.dft_length,
            adc_bits: view.adc_bits,
            adc_full_scale_v: view.adc_full_scale_v,
            sample_rate_hz: view.sample_rate_hz,
            adc_noise_floor: true,
            mux_threshold: view.mux_threshold,
            path_mode: PathMode::Auto,
            coil_model: view.room.coil_model,
            coil_radius_m: (view.room.coil_model != CoilModelKey::Point)
                .then_some(view.room.coil_radius_m),
        },
        tx: (view.room.tx_model != TxModelKey::Dipole).then_some(TxConfig {
            model: view.room.tx_model,
            coil_radius_m: view.room.tx_coil_radius_m,
        }),
        conductors: view
            .room
            .conductors
            .iter()
            .map(|c| ConductorConfig {
                plane_z_m: c.plane_z_m,
                side: c.side,
            })
            .collect(),
        devices: None,
        capture: None,
        tachymeter: Some(view.tachymeter.clone()),
        sensors: view
            .sensors
            .iter()
            .map(|s| SensorConfig {
                address: s.address.0,
                position_m: s.position_m,
                rotation_deg: s.rotation_deg,
                coils: [coil(&s.coil), coil(&s.coil), coil(&s.coil)],
                amp_gain: [s.amp_gain; 3],
                at_gain: [s.at_gain; 3],
            })
            .collect(),
    }
}

/// A header that says what the file is, before the generated TOML.
pub fn with_comment(toml_text: &str, scenario: &str) -> String {
    format!(
        "# rig.toml: the lab configuration the host starts from (scenario {scenario}).\n\
         # Nominal electronics only: the impairments are what calibration finds.\n\
         # noise.sigma_a_per_m is σ for a DFT of 1024 samples; N samples give σ·sqrt(1024/N).\n\n{toml_text}"
    )
}
