//! Localization of every point of a capture (Section IV-D): each sensor's
//! `V_RX` turned into a field estimate by its `G`, sensors with a saturated
//! coil dropped and counted, and the pose of eq. (38) searched either from
//! the previous estimate (recursive, as in the paper) or from each point's
//! reference pose, the normal kept in the hemisphere of the start.

use crate::capture::{Capture, CaptureRecord};
use crate::poses_csv::PoseRow;
use crate::room_fit::RoomFitProblem;
use crate::solver::{FieldModel, Fit, FitProblem, Observation, SolverOptions};
use crate::{Pose, Sensor, SensorAddress};
use nalgebra::Vector3;

/// Where each point's search starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartMode {
    /// From the previous estimate; the first point from its reference if it
    /// has one, else from a coarse search of the room.
    Recursive,
    /// From each point's own reference pose.
    Reference,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LocalizeError {
    #[error("point k={k}: sensor {address} is in the capture but not in the configuration")]
    UnknownSensor { k: u32, address: SensorAddress },
    #[error("point k={k} has no reference pose, which --start reference needs")]
    NoReference { k: u32 },
}

/// The sensors with their G and what the fit needs to know about the TX.
#[derive(Debug, Clone)]
pub struct Localizer {
    pub sensors: Vec<Sensor>,
    pub moment_am2: f64,
    pub sigma_a_per_m: f64,
    pub options: SolverOptions,
    /// Box searched when no start is known (the room), m.
    pub search_box_m: (Vector3<f64>, Vector3<f64>),
    /// A fit whose cost is less likely than this under the noise model
    /// (χ² test) is flagged `converged = false`: the model does not explain
    /// the data, so the pose is not a good one whatever the solver says.
    pub consistency_p: f64,
    /// The room's field model (crate::room) where it is not model.md's
    /// point dipole; `None` is the point dipole.
    pub room: Option<crate::room_fit::RoomSetup>,
}

/// The χ² test of a fit's cost. The cost is `½χ²` of `6N` real residuals
/// (each of variance ½ after whitening) less 5 pose and N phase unknowns.
pub fn consistency_p_value(cost: f64, sensors_used: usize) -> f64 {
    let dof = 5.0 * sensors_used as f64 - 5.0;
    if dof <= 0.0 || !cost.is_finite() {
        return f64::NAN;
    }
    crate::chi2::survival(2.0 * cost, dof)
}

/// The whitening of each sensor for each of the eight ways its three coils
/// can have been read (amplifier or divider each), made on first use: for
/// the many points of a capture, one Cholesky factor and inverse per sensor
/// and way instead of per sensor and point. It holds for the localizer it
/// was used with, unchanged.
#[derive(Debug, Clone, Default)]
pub struct WhiteningCache(Vec<Option<crate::CMatrix3>>);

impl WhiteningCache {
    fn get(
        &mut self,
        sensor: usize,
        paths: &[crate::capture::SignalPath; 3],
        make: impl FnOnce() -> crate::CMatrix3,
    ) -> crate::CMatrix3 {
        let way = paths.iter().enumerate().fold(0, |acc, (i, p)| {
            acc | usize::from(*p == crate::capture::SignalPath::At) << i
        });
        let at = sensor * 8 + way;
        if self.0.len() <= at {
            self.0.resize(at + 1, None);
        }
        *self.0[at].get_or_insert_with(make)
    }
}

/// The field estimates of one point.
#[derive(Debug, Clone, PartialEq)]
pub struct PointObservations {
    pub observations: Vec<Observation>,
    pub dropped: usize,
}

impl Localizer {
    /// `G·V_RX` of every sensor of `record` that has no saturated coil.
    pub fn observations(&self, record: &CaptureRecord) -> Result<PointObservations, LocalizeError> {
        Ok(self
            .observations_of_sensors(record, &mut WhiteningCache::default())?
            .0)
    }

    /// [`Self::observations`] with the sensor of each observation.
    fn observations_of_sensors(
        &self,
        record: &CaptureRecord,
        cache: &mut WhiteningCache,
    ) -> Result<(PointObservations, Vec<&Sensor>), LocalizeError> {
        let mut observations = Vec::with_capacity(record.sensors.len());
        let mut used = Vec::with_capacity(record.sensors.len());
        let mut dropped = 0;
        for reading in &record.sensors {
            let index = self
                .sensors
                .iter()
                .position(|s| s.address == reading.address)
                .ok_or(LocalizeError::UnknownSensor {
                    k: record.k,
                    address: reading.address,
                })?;
            let sensor = &self.sensors[index];
            // G mixes all three coils, so one saturated coil spoils the
            // sensor's whole field estimate.
            if reading.any_saturated() {
                dropped += 1;
                continue;
            }
            let whitening = sensor.adc.map(|adc| {
                cache.get(index, &reading.path, || {
                    crate::noise::whitening(
                        &sensor.g,
                        self.sigma_a_per_m,
                        &adc.floor_v(&reading.path),
                    )
                })
            });
            observations.push(Observation {
                position_m: sensor.position_m,
                field: sensor.g * reading.v_rx(),
                whitening,
            });
            used.push(sensor);
        }
        Ok((
            PointObservations {
                observations,
                dropped,
            },
            used,
        ))
    }

    fn problem<'a>(&self, obs: &'a [Observation]) -> FitProblem<'a> {
        FitProblem {
            observations: obs,
            moment_am2: self.moment_am2,
            sigma_a_per_m: self.sigma_a_per_m,
        }
    }

    /// Fit one point from `start`, the normal turned into `start`'s hemisphere.
    pub fn locate(
        &self,
        record: &CaptureRecord,
        start: Option<&Pose>,
    ) -> Result<PoseRow, LocalizeError> {
        self.locate_with(record, start, &mut WhiteningCache::default())
    }

    /// [`Self::locate`] with the whitenings of `cache`, which the points of
    /// one capture share.
    pub fn locate_with(
        &self,
        record: &CaptureRecord,
        start: Option<&Pose>,
        cache: &mut WhiteningCache,
    ) -> Result<PoseRow, LocalizeError> {
        let (po, used) = self.observations_of_sensors(record, cache)?;
        let problem = self.problem(&po.observations);
        // The field model, chosen once for the fit and its bound.
        let (fit, pose, bound) = match self.room.as_ref().filter(|r| !r.is_point_dipole()) {
            Some(r) => {
                let geometry: Vec<_> = used
                    .iter()
                    .map(|s| r.geometry(s.address, s.position_m, s.rotation))
                    .collect();
                let room = RoomFitProblem {
                    base: problem,
                    model: &r.model,
                    geometry: &geometry,
                };
                self.fit_and_bound(&room, start)
            }
            None => self.fit_and_bound(&problem, start),
        };
        let chi2_p = consistency_p_value(fit.cost, po.observations.len());
        Ok(PoseRow {
            k: record.k,
            pose,
            cost: fit.cost,
            converged: fit.converged && fit.cost.is_finite() && chi2_p >= self.consistency_p,
            chi2_p,
            iterations: fit.iterations,
            sensors_used: po.observations.len(),
            sensors_dropped: po.dropped,
            bound_position_m: bound.map_or(f64::NAN, |b| b.position_m),
            bound_angle_rad: bound.map_or(f64::NAN, |b| b.angle_rad),
        })
    }

    /// The fit of one point with `model`, the normal turned into `start`'s
    /// hemisphere, and the bound there from the sensors the fit used with
    /// their weights: the uncertainty of this pose if the model holds.
    fn fit_and_bound<M: FieldModel>(
        &self,
        model: &M,
        start: Option<&Pose>,
    ) -> (Fit, Pose, Option<crate::bound::PoseBound>) {
        let (min_m, max_m) = &self.search_box_m;
        let fit = match start {
            // Two sensors give 12 real equations for 5 + 2 unknowns; fewer
            // cannot determine a pose.
            _ if model.problem().observations.len() < 2 => Fit {
                pose: start.copied().unwrap_or(Pose::new(*min_m, Vector3::z())),
                cost: f64::NAN,
                iterations: 0,
                converged: false,
            },
            Some(s) => model.fit(s, &self.options),
            None => model.fit_global(min_m, max_m, &self.options),
        };
        let pose = match start {
            Some(s) => fit.pose.in_hemisphere_of(&s.normal),
            None => fit.pose,
        };
        (fit, pose, crate::bound::pose_bound_of(model, &pose))
    }

    /// Fit every point of a capture.
    pub fn locate_capture(
        &self,
        capture: &Capture,
        mode: StartMode,
    ) -> Result<Vec<PoseRow>, LocalizeError> {
        self.locate_records(&capture.records, mode)
    }

    /// [`Self::locate_capture`] of `records` alone (a chunk of a capture:
    /// its first point has no pose before it).
    pub(crate) fn locate_records(
        &self,
        records: &[CaptureRecord],
        mode: StartMode,
    ) -> Result<Vec<PoseRow>, LocalizeError> {
        let mut rows: Vec<PoseRow> = Vec::with_capacity(records.len());
        let mut cache = WhiteningCache::default();
        for record in records {
            let row = self.locate_after(record, rows.last(), mode, &mut cache)?;
            rows.push(row);
        }
        Ok(rows)
    }

    /// The pose of `record`, started as `mode` says after `previous`, the
    /// pose fitted before it.
    pub(crate) fn locate_after(
        &self,
        record: &CaptureRecord,
        previous: Option<&PoseRow>,
        mode: StartMode,
        cache: &mut WhiteningCache,
    ) -> Result<PoseRow, LocalizeError> {
        let reference = record.reference.as_ref().map(|r| r.pose());
        let start = match mode {
            StartMode::Reference => {
                Some(reference.ok_or(LocalizeError::NoReference { k: record.k })?)
            }
            StartMode::Recursive => previous.map(|r| r.pose).or(reference),
        };
        self.locate_with(record, start.as_ref(), cache)
    }
}

#[cfg(test)]
mod tests {
    use super::consistency_p_value;

    #[test]
    fn the_expected_cost_passes_and_a_model_error_does_not() {
        // 8 sensors: E[cost] = (48 − 13)/2 = 17.5.
        let p = consistency_p_value(17.5, 8);
        assert!((0.3..0.7).contains(&p), "{p}");
        assert!(consistency_p_value(60.0, 8) < 1e-6);
        assert!(consistency_p_value(1.0, 1).is_nan());
    }
}
