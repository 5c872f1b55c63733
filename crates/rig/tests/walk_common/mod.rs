//! The walk of the tracking tests (tracking, track_live).

use fixtures::motion::{MotionConfig, default_epoch_s};

/// The TX walked along the trajectory at 0.5 m/s, turning at 45°/s, one
/// epoch at the radio's rate for eight nodes.
pub fn walk_motion() -> MotionConfig {
    MotionConfig {
        speed_m_s: Some(0.5),
        turn_rate_deg_s: Some(45.0),
        poses: None,
        epoch_s: default_epoch_s(),
        stagger_s: 0.0,
        out_of_range_s: vec![],
    }
}
