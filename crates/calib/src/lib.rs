//! Calibration of the field sensors: finding each sensor's `G = (M·R_bn)⁻¹`
//! (eq. 32) from measurements at known TX poses, as the maximum-likelihood
//! problem of eq. (36), and the calibration file of model.md that carries
//! the result to the localization.
//!
//! [`paper`] is the paper's calibration (the tachymeter's poses taken as
//! exact); [`joint`] estimates the poses together with G, the prisms as
//! their observations, and gives the uncertainty of G; [`selfcal`] needs no
//! tachymeter at all: the field, the sensors' positions and the moment.

pub mod design;
pub mod file;
pub mod host;
pub mod joint;
pub mod paper;
pub mod selfcal;

pub use file::{CalibrationFile, SensorCalibration};
pub use joint::{
    CalibratedBound, FlaggedPoint, GCovariance, JointCalibration, JointError, JointOptions,
    JointSensor, RefinedPose, bound_with_calibration, calibrate_joint,
};
pub use paper::{
    CalibrateError, CalibrationPoint, PaperOptions, SensorFit, SensorStart, calibrate_capture,
    calibrate_sensor,
};
pub use selfcal::{
    PrismGeometry, SelfCalError, SelfCalOptions, SelfCalPose, SelfCalibration, calibrate_self,
};
