//! The tracker: the filter of [`super::filter`] run epoch by epoch, with a
//! status for every epoch and a recovery that needs no reference.
//!
//! A track starts from a global search of the room over the first epoch's
//! field alone ([`crate::solver::fit_pose_global`]), accepted when its cost
//! passes the fit's χ² test. Each later epoch predicts the state to the
//! epoch's time and updates it from the sensors that answered; an update
//! whose innovations fail their χ² test is not taken (the epoch reports the
//! prediction, not "ok"), and after a few such epochs in a row the track is
//! lost: the TX was carried out of range, shaken, or the model no longer
//! holds. A lost track searches the room every epoch until a fit passes
//! again; every re-acquisition is counted and timed.

use super::filter::{ProcessNoise, TimedObservation, TrackState, UpdateOutcome};
use super::smoother::{FilterStep, smooth};
use crate::solver::{FitProblem, Observation, SolverOptions, fit_pose_global};

use nalgebra::Vector3;

/// How the tracker judges and recovers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerSettings {
    /// The process noise when the TX changes its motion.
    pub process_noise: ProcessNoise,
    /// The process noise while the TX moves as predicted.
    pub quiet_process_noise: ProcessNoise,
    /// Levels above the quiet one, the last [`Self::process_noise`]; every
    /// epoch takes the level under which its innovations are most likely.
    pub noise_levels: u32,
    /// The turn model's jerk, m²/s⁵: its quietest level (a TX on an arc
    /// at constant speed and turn rate, which the model follows exactly)
    /// and its highest (an acceleration that steps, at a corner's entry).
    pub turn_jerk_quiet_m2_per_s5: f64,
    pub turn_jerk_m2_per_s5: f64,
    /// Levels of the turn model's ladder above its quietest.
    pub turn_levels: u32,
    /// How much more likely (in `−2 ln L`) a level above the quiet one must
    /// make the innovations to be taken: a single epoch's innovations are
    /// a noisy estimate of the process noise, and without this margin a
    /// still TX would take a higher level in a third of its epochs.
    pub switch_cost: f64,
    pub moment_am2: f64,
    pub sigma_a_per_m: f64,
    /// The box a search covers (the room), m.
    pub search_box_m: (Vector3<f64>, Vector3<f64>),
    /// Sensors configured: an epoch with fewer is "partial".
    pub expected_sensors: usize,
    /// An update whose innovations are less likely than this is refused.
    pub gate_p: f64,
    /// Refused updates in a row after which the track is lost.
    pub lost_after: u32,
    /// A search's fit is accepted when its χ² p-value is at least this.
    pub acquire_p: f64,
    /// Fewer sensors than this are not searched (5 DoF and a phase each).
    pub min_search_sensors: usize,
    /// A track whose position σ grows beyond this without updates is lost, m.
    pub lost_sigma_m: f64,
    /// What is taken as known at an acquisition: the search's pose to
    /// within these, the rates to within the next two.
    pub start_position_sigma_m: f64,
    pub start_angle_sigma_rad: f64,
    pub start_velocity_sigma_m_s: f64,
    pub start_normal_rate_sigma_rad_s: f64,
    /// Keep every epoch's filter step, for [`Tracker::smoothed`].
    pub keep_history: bool,
}

impl TrackerSettings {
    /// The defaults for a hand-carried TX in a room.
    pub fn new(
        moment_am2: f64,
        sigma_a_per_m: f64,
        search_box_m: (Vector3<f64>, Vector3<f64>),
        expected_sensors: usize,
    ) -> Self {
        Self {
            process_noise: ProcessNoise::HAND_CARRIED,
            quiet_process_noise: ProcessNoise::QUIET,
            noise_levels: 16,
            turn_jerk_quiet_m2_per_s5: 1e-6,
            turn_jerk_m2_per_s5: 10.0,
            turn_levels: 14,
            switch_cost: 10.0,
            moment_am2,
            sigma_a_per_m,
            search_box_m,
            expected_sensors,
            gate_p: 1e-6,
            lost_after: 3,
            acquire_p: 1e-4,
            min_search_sensors: 4,
            lost_sigma_m: 0.5,
            start_position_sigma_m: 0.05,
            start_angle_sigma_rad: 0.1,
            start_velocity_sigma_m_s: 1.0,
            start_normal_rate_sigma_rad_s: 3.0,
            keep_history: false,
        }
    }
}

impl TrackerSettings {
    /// Level `k` of the process-noise ladder: geometric from the quiet
    /// noise (0) to the hand-carried one (`noise_levels`).
    pub fn noise_level(&self, k: u32) -> ProcessNoise {
        let f = f64::from(k) / f64::from(self.noise_levels.max(1));
        let geo = |lo: f64, hi: f64| lo * (hi / lo).powf(f);
        ProcessNoise {
            position_m2_per_s3: geo(
                self.quiet_process_noise.position_m2_per_s3,
                self.process_noise.position_m2_per_s3,
            ),
            normal_rad2_per_s3: geo(
                self.quiet_process_noise.normal_rad2_per_s3,
                self.process_noise.normal_rad2_per_s3,
            ),
            turn_jerk_m2_per_s5: None,
        }
    }

    /// Level `k` of the turn model's ladder, geometric from its quietest
    /// jerk (0) to its highest (`turn_levels`), the position's white
    /// acceleration quiet, the normal's at level `normal` of
    /// [`Self::noise_level`].
    pub fn turn_level(&self, k: u32, normal: u32) -> ProcessNoise {
        let f = f64::from(k) / f64::from(self.turn_levels.max(1));
        let (lo, hi) = (self.turn_jerk_quiet_m2_per_s5, self.turn_jerk_m2_per_s5);
        ProcessNoise {
            position_m2_per_s3: self.quiet_process_noise.position_m2_per_s3,
            normal_rad2_per_s3: self.noise_level(normal).normal_rad2_per_s3,
            turn_jerk_m2_per_s5: Some(lo * (hi / lo).powf(f)),
        }
    }
}

/// The state of a track at one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackStatus {
    /// Every configured sensor took part and the innovations passed.
    Ok,
    /// A pose, but from fewer sensors than configured, or a prediction
    /// without an accepted update: its covariance says how much less it knows.
    Partial,
    /// No pose: not yet found, or lost and searching.
    Lost,
}

impl TrackStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Partial => "partial",
            Self::Lost => "lost",
        }
    }
}

/// What the tracker says about one epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackEpoch {
    pub t_s: f64,
    pub status: TrackStatus,
    /// The estimate, where there is one.
    pub state: Option<TrackState>,
    /// `P(χ²)` of this epoch's innovations (of the search's fit at an
    /// acquisition); NaN where nothing was tested.
    pub chi2_p: f64,
    pub sensors_used: usize,
    /// This epoch started the track from a search.
    pub acquired: bool,
}

/// One recovery of a lost track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reacquisition {
    /// The epoch the track was declared lost.
    pub lost_at_s: f64,
    /// The epoch a search found it again.
    pub found_at_s: f64,
    /// Searches run in between (epochs with enough sensors).
    pub searches: u32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct HistoryEntry {
    run: usize,
    step: FilterStep,
}

/// The tracker.
#[derive(Debug, Clone)]
pub struct Tracker {
    settings: TrackerSettings,
    state: Option<TrackState>,
    failures: u32,
    lost_at_s: Option<f64>,
    searches: u32,
    run: usize,
    /// The last accepted update was under the turn model.
    turning: bool,
    reacquisitions: Vec<Reacquisition>,
    history: Vec<Option<HistoryEntry>>,
}

/// Whether an observation holds more than noise: `2‖Wz‖²` is χ² with six
/// degrees of freedom under noise alone; a field 15 dB above the noise
/// passes, and in a room every sensor sees the TX 40 dB or more above it.
fn has_field(o: &Observation, sigma: f64) -> bool {
    let power = match &o.whitening {
        Some(w) => (w * o.field).norm_squared(),
        None => o.field.norm_squared() / (sigma * sigma),
    };
    crate::chi2::survival(2.0 * power, 6.0) < 1e-6
}

impl Tracker {
    pub fn new(settings: TrackerSettings) -> Self {
        Self {
            settings,
            state: None,
            failures: 0,
            lost_at_s: None,
            searches: 0,
            run: 0,
            turning: false,
            reacquisitions: Vec::new(),
            history: Vec::new(),
        }
    }

    pub fn settings(&self) -> &TrackerSettings {
        &self.settings
    }

    /// Every re-acquisition so far (the first acquisition is not one).
    pub fn reacquisitions(&self) -> &[Reacquisition] {
        &self.reacquisitions
    }

    /// The current estimate, if the track holds.
    pub fn state(&self) -> Option<&TrackState> {
        self.state.as_ref()
    }

    fn status_for(&self, sensors: usize) -> TrackStatus {
        if sensors >= self.settings.expected_sensors {
            TrackStatus::Ok
        } else {
            TrackStatus::Partial
        }
    }

    /// Take one epoch: the sensors that answered, each at its own time, and
    /// the epoch's time `t_s` at which the pose is reported.
    pub fn epoch(&mut self, t_s: f64, measurements: &[TimedObservation]) -> TrackEpoch {
        let s = self.settings;
        // A TX out of range leaves noise only; the filter would explain
        // noise by a TX moved far away, so an epoch without the field at
        // enough sensors is no measurement at all.
        let with_field = measurements
            .iter()
            .filter(|m| has_field(&m.observation, s.sigma_a_per_m))
            .count();
        let measurements = if with_field < s.min_search_sensors {
            &[]
        } else {
            measurements
        };
        if let Some(state) = self.state {
            // The process noise adapts, as an adaptive low-pass does: of a
            // geometric ladder from the quiet level to the hand-carried one,
            // the epoch takes the level under which its innovations are most
            // likely (`χ² + ln det` of their covariance, the marginal
            // likelihood). A level is not a test to pass: a low one that
            // still passes χ² lags behind a turn by a few σ, which a
            // higher level explains at a smaller cost.
            let try_with = |noise: &ProcessNoise| {
                let (predicted, transition) = state.predict(t_s, noise);
                let updated = if measurements.is_empty() {
                    None
                } else {
                    predicted.update(measurements, s.moment_am2, s.sigma_a_per_m)
                };
                (predicted, transition, updated)
            };
            let cost_of = |a: &(TrackState, _, Option<(TrackState, UpdateOutcome)>)| {
                a.2.map_or(f64::INFINITY, |(_, o)| o.chi2 + o.log_det_ratio)
            };
            let mut attempt = if measurements.is_empty() {
                try_with(&s.process_noise)
            } else {
                try_with(&s.quiet_process_noise)
            };
            let mut chosen = if measurements.is_empty() {
                s.process_noise
            } else {
                s.quiet_process_noise
            };
            if !measurements.is_empty() {
                let mut best = cost_of(&attempt);
                // `−2 ln L` of one innovation is `ν²/s + ln s`, unimodal in
                // the level: a climb stops once it has risen at two levels
                // in a row, so a steady TX costs a few updates, not all.
                // Every raised level, and a turn begun, costs `switch_cost`.
                let mut climb = |levels: u32,
                                 noise_at: &dyn Fn(u32) -> ProcessNoise,
                                 margin_at: &dyn Fn(u32) -> f64,
                                 from: u32| {
                    // The ladder's own best level, whether or not it wins.
                    let (mut own, mut own_best) = (from, f64::INFINITY);
                    let mut previous = f64::INFINITY;
                    let mut rises = 0;
                    for level in from..=levels {
                        let noise = noise_at(level);
                        let next = try_with(&noise);
                        let raw = cost_of(&next);
                        if raw + margin_at(level) < own_best {
                            (own, own_best) = (level, raw + margin_at(level));
                        }
                        if raw + margin_at(level) < best {
                            best = raw + margin_at(level);
                            (attempt, chosen) = (next, noise);
                        }
                        rises = if raw > previous { rises + 1 } else { 0 };
                        previous = raw;
                        if rises >= 2 {
                            break;
                        }
                    }
                    own
                };
                // The constant-velocity ladder, position and normal together.
                climb(s.noise_levels, &|k| s.noise_level(k), &|_| s.switch_cost, 1);
                // The turn model, the normal quiet: continuing a turn is
                // free, beginning one is a switch.
                let begin = if self.turning { 0.0 } else { s.switch_cost };
                let turn = climb(
                    s.turn_levels,
                    &|k| s.turn_level(k, 0),
                    &|k| if k == 0 { begin } else { s.switch_cost },
                    0,
                );
                // And the normal's own ladder under the turn's best level.
                let base = if turn == 0 { begin } else { s.switch_cost };
                climb(
                    s.noise_levels,
                    &|j| s.turn_level(turn, j),
                    &|_| base + s.switch_cost,
                    1,
                );
            }
            let (predicted, transition, updated) = attempt;
            let accepted = updated.filter(|(_, o)| o.p_value >= s.gate_p);
            let (filtered, status, chi2_p, sensors_used) = match (accepted, updated) {
                (Some((post, o)), _) => {
                    self.failures = 0;
                    self.turning = chosen.turn_jerk_m2_per_s5.is_some();
                    (post, self.status_for(o.sensors), o.p_value, o.sensors)
                }
                (None, refused) => {
                    // No field is as much a failure as a refused update:
                    // a track without measurements must end.
                    self.failures += 1;
                    let p = refused.map_or(f64::NAN, |(_, o)| o.p_value);
                    (predicted, TrackStatus::Partial, p, 0)
                }
            };
            if self.failures < s.lost_after && filtered.position_sigma_m() <= s.lost_sigma_m {
                self.state = Some(filtered);
                self.push_history(FilterStep {
                    predicted,
                    transition,
                    filtered,
                });
                return TrackEpoch {
                    t_s,
                    status,
                    state: Some(filtered),
                    chi2_p,
                    sensors_used,
                    acquired: false,
                };
            }
            // Lost: search this very epoch, the TX may simply have jumped.
            self.state = None;
            self.failures = 0;
            self.lost_at_s = Some(t_s);
            self.searches = 0;
            self.run += 1;
        }
        self.search(t_s, measurements)
    }

    fn push_history(&mut self, step: FilterStep) {
        if self.settings.keep_history {
            self.history.push(Some(HistoryEntry {
                run: self.run,
                step,
            }));
        }
    }

    fn search(&mut self, t_s: f64, measurements: &[TimedObservation]) -> TrackEpoch {
        let s = self.settings;
        let lost = TrackEpoch {
            t_s,
            status: TrackStatus::Lost,
            state: None,
            chi2_p: f64::NAN,
            sensors_used: 0,
            acquired: false,
        };
        if measurements.len() < s.min_search_sensors {
            if s.keep_history {
                self.history.push(None);
            }
            return lost;
        }
        self.searches += 1;
        let observations: Vec<Observation> = measurements.iter().map(|m| m.observation).collect();
        let problem = FitProblem {
            observations: &observations,
            moment_am2: s.moment_am2,
            sigma_a_per_m: s.sigma_a_per_m,
        };
        let fit = fit_pose_global(
            &problem,
            &s.search_box_m.0,
            &s.search_box_m.1,
            &SolverOptions::default(),
        );
        // The fit assumes one pose for every sensor; sensors acquired at
        // different times of a moving TX do not fit one pose to the noise.
        // So the fit is only the start of a filter update from a broad
        // prior, which takes each sensor at its own time, and the update's
        // χ² decides.
        let mut start_cov = nalgebra::Matrix5::zeros();
        for i in 0..3 {
            start_cov[(i, i)] = s.start_position_sigma_m.powi(2);
        }
        for i in 3..5 {
            start_cov[(i, i)] = s.start_angle_sigma_rad.powi(2);
        }
        let prior = TrackState::new(
            t_s,
            fit.pose,
            &start_cov,
            s.start_velocity_sigma_m_s,
            s.start_normal_rate_sigma_rad_s,
        );
        let updated = prior.update(measurements, s.moment_am2, s.sigma_a_per_m);
        let Some((state, outcome)) = updated.filter(|(_, o)| o.p_value >= s.acquire_p) else {
            if s.keep_history {
                self.history.push(None);
            }
            return TrackEpoch {
                chi2_p: updated.map_or(f64::NAN, |(_, o)| o.p_value),
                ..lost
            };
        };
        let p = outcome.p_value;
        if let Some(lost_at_s) = self.lost_at_s.take() {
            self.reacquisitions.push(Reacquisition {
                lost_at_s,
                found_at_s: t_s,
                searches: self.searches,
            });
        }
        self.state = Some(state);
        self.failures = 0;
        self.turning = false;
        self.push_history(FilterStep {
            predicted: state,
            transition: super::filter::StateMatrix::identity(),
            filtered: state,
        });
        TrackEpoch {
            t_s,
            status: self.status_for(observations.len()),
            state: Some(state),
            chi2_p: p,
            sensors_used: observations.len(),
            acquired: true,
        }
    }

    /// The smoothed state of every epoch taken so far (`None` where the
    /// track was lost), each continuous run smoothed on its own. Needs
    /// `keep_history`.
    pub fn smoothed(&self) -> Vec<Option<TrackState>> {
        let mut out = vec![None; self.history.len()];
        let mut i = 0;
        while i < self.history.len() {
            let Some(first) = self.history[i] else {
                i += 1;
                continue;
            };
            let mut j = i;
            let mut steps = Vec::new();
            while let Some(Some(e)) = self.history.get(j) {
                if e.run != first.run {
                    break;
                }
                steps.push(e.step);
                j += 1;
            }
            for (k, st) in smooth(&steps).into_iter().enumerate() {
                out[i + k] = Some(st);
            }
            i = j;
        }
        out
    }
}
