//! Live tracking of the TX: a filter over the stream of measurements, a
//! fixed-interval smoother, and a tracker that starts and recovers from the
//! field alone.
//!
//! The paper localizes every point on its own (eq. 38) and names a Kalman
//! filter as the next step; here it is, updated from each sensor's phasor
//! with its phase removed as in eq. (42), not from a finished pose.

pub mod capture;
pub mod filter;
pub mod smoother;
pub mod tracker;

pub use capture::{TrackOutput, settings_for, track_capture, track_capture_with};
pub use filter::{ProcessNoise, TimedObservation, TrackState, UpdateOutcome};
pub use smoother::{FilterStep, smooth};
pub use tracker::{Reacquisition, TrackEpoch, TrackStatus, Tracker, TrackerSettings};

#[cfg(test)]
mod tests;
