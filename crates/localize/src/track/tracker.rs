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
//!
//! The filter chooses each epoch's motion model and process-noise level
//! from that epoch's innovations alone (the marginal likelihood, `χ² +
//! ln det` of the innovations' covariance, plus a margin per change of
//! motion). The fixed-interval smoother ([`Tracker::smoothed`]) chooses
//! them again with hindsight: the sequence of models over the whole run
//! that minimises the same cost summed over the run, `−2 ln` of the run's
//! likelihood and the margins' prior, searched by a beam of sequences;
//! then Rauch-Tung-Striebel over that sequence's steps.

use super::filter::{ProcessNoise, StateMatrix, TimedObservation, TrackState, UpdateOutcome};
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
    /// Sequences of models the smoother keeps while it chooses them again
    /// with hindsight (1: the filter's own choice). 16 finds on the office
    /// walk what 32 and 64 find; each costs a filter epoch per epoch.
    pub smoother_beam: usize,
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
            smoother_beam: 16,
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

#[derive(Debug, Clone, PartialEq)]
struct HistoryEntry {
    run: usize,
    step: FilterStep,
    /// The epoch's measurements as the filter took them, for the
    /// smoother's own choice of models.
    measurements: Vec<TimedObservation>,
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

/// One way to take an epoch: a motion model and its noise, the prediction
/// under it and the update from it.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    noise: ProcessNoise,
    predicted: TrackState,
    transition: StateMatrix,
    updated: Option<(TrackState, UpdateOutcome)>,
    /// `−2 ln L` of the innovations plus the level's margin; infinite
    /// without an update.
    cost: f64,
}

/// The model and level an epoch takes from `state` (the track turning or
/// not), and each ladder's own best (the quiet constant-velocity model
/// first), among which the chosen one is.
///
/// The process noise adapts, as an adaptive low-pass does: of a geometric
/// ladder from the quiet level to the hand-carried one, the epoch takes the
/// level under which its innovations are most likely (`χ² + ln det` of
/// their covariance, the marginal likelihood). A level is not a test to
/// pass: a low one that still passes χ² lags behind a turn by a few σ,
/// which a higher level explains at a smaller cost.
fn choose(
    s: &TrackerSettings,
    state: &TrackState,
    turning: bool,
    t_s: f64,
    measurements: &[TimedObservation],
) -> (Candidate, Vec<Candidate>) {
    let try_with = |noise: ProcessNoise, margin: f64| {
        let (predicted, transition) = state.predict(t_s, &noise);
        let updated = if measurements.is_empty() {
            None
        } else {
            predicted.update(measurements, s.moment_am2, s.sigma_a_per_m)
        };
        let cost = updated.map_or(f64::INFINITY, |(_, o)| o.chi2 + o.log_det_ratio) + margin;
        Candidate {
            noise,
            predicted,
            transition,
            updated,
            cost,
        }
    };
    if measurements.is_empty() {
        return (try_with(s.process_noise, 0.0), Vec::new());
    }
    let quiet = try_with(s.quiet_process_noise, 0.0);
    let mut best = quiet;
    let mut own_bests = vec![quiet];
    // `−2 ln L` of one innovation is `ν²/s + ln s`, unimodal in the level:
    // a climb stops once it has risen at two levels in a row, so a steady
    // TX costs a few updates, not all. Every raised level, and a turn
    // begun, costs `switch_cost`.
    let mut climb = |levels: u32,
                     noise_at: &dyn Fn(u32) -> ProcessNoise,
                     margin_at: &dyn Fn(u32) -> f64,
                     from: u32| {
        // The ladder's own best level, whether or not it wins.
        let (mut own, mut own_best) = (from, None::<Candidate>);
        let mut previous = f64::INFINITY;
        let mut rises = 0;
        for level in from..=levels {
            let next = try_with(noise_at(level), margin_at(level));
            if next.cost < own_best.map_or(f64::INFINITY, |c| c.cost) {
                (own, own_best) = (level, Some(next));
            }
            if next.cost < best.cost {
                best = next;
            }
            let raw = next.cost - margin_at(level);
            rises = if raw > previous { rises + 1 } else { 0 };
            previous = raw;
            if rises >= 2 {
                break;
            }
        }
        own_bests.extend(own_best);
        own
    };
    // The constant-velocity ladder, position and normal together.
    climb(s.noise_levels, &|k| s.noise_level(k), &|_| s.switch_cost, 1);
    // The turn model, the normal quiet: continuing a turn is free,
    // beginning one is a switch.
    let begin = if turning { 0.0 } else { s.switch_cost };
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
    (best, own_bests)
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
            let (chosen, _) = choose(&s, &state, self.turning, t_s, measurements);
            let Candidate {
                noise: chosen,
                predicted,
                transition,
                updated,
                ..
            } = chosen;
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
                self.push_history(
                    FilterStep {
                        predicted,
                        transition,
                        filtered,
                    },
                    measurements,
                );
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

    fn push_history(&mut self, step: FilterStep, measurements: &[TimedObservation]) {
        if self.settings.keep_history {
            self.history.push(Some(HistoryEntry {
                run: self.run,
                step,
                measurements: measurements.to_vec(),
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
        self.push_history(
            FilterStep {
                predicted: state,
                transition: StateMatrix::identity(),
                filtered: state,
            },
            measurements,
        );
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
    ///
    /// The filter chooses each epoch's model and level from that epoch's
    /// innovations alone. The smoother may use the whole run, so it
    /// chooses them again with hindsight ([`choose_in_hindsight`]) and
    /// runs Rauch-Tung-Striebel over the steps of that choice.
    pub fn smoothed(&self) -> Vec<Option<TrackState>> {
        self.smoothed_with(&mut |_| {})
    }

    /// [`Self::smoothed`], telling `progress` how many epochs of the history
    /// have been chosen again so far: that choice is the smoother's work
    /// (milliseconds an epoch), so a long capture can show its progress.
    pub fn smoothed_with(&self, progress: &mut dyn FnMut(usize)) -> Vec<Option<TrackState>> {
        let mut out = vec![None; self.history.len()];
        let mut i = 0;
        while i < self.history.len() {
            let Some(first) = &self.history[i] else {
                i += 1;
                continue;
            };
            let mut j = i + 1;
            while let Some(Some(e)) = self.history.get(j) {
                if e.run != first.run {
                    break;
                }
                j += 1;
            }
            let run: Vec<&HistoryEntry> = self.history[i..j].iter().flatten().collect();
            let steps = choose_in_hindsight(&self.settings, &run, &mut |k| progress(i + k));
            for (k, st) in smooth(&steps).into_iter().enumerate() {
                out[i + k] = Some(st);
            }
            i = j;
        }
        out
    }
}

/// The filter steps of a run under the sequence of models and levels that
/// makes the whole run's measurements most likely, as far as a beam of
/// [`TrackerSettings::smoother_beam`] sequences finds it.
///
/// The filter's rule, summed over the run: a sequence's cost is the sum of
/// its epochs' `χ² + ln det(P⁻·P⁺⁻¹)` (the innovations' `−2 ln L`, whose
/// sum over a run is `−2 ln` of the run's likelihood, the innovations of a
/// Kalman filter being independent) and of its margins (`switch_cost` per
/// raised level and turn begun, a prior on changes of motion). The filter
/// minimises it greedily, epoch by epoch; here every kept sequence is
/// continued with each ladder's own best level, and the cheapest
/// sequences, the cheapest turning and the cheapest not turning among
/// them, are kept. So a level the filter had to take late, once a change
/// of motion had grown into a lag, can be taken where the change was, and
/// a model the filter left for one epoch (dropping the turn's learned
/// acceleration) can be kept through it when the next epochs say so. A
/// beam of one is the filter's own choice.
fn choose_in_hindsight(
    s: &TrackerSettings,
    run: &[&HistoryEntry],
    progress: &mut dyn FnMut(usize),
) -> Vec<FilterStep> {
    let Some((first, rest)) = run.split_first() else {
        return Vec::new();
    };
    #[derive(Clone, Copy)]
    struct Sequence {
        state: TrackState,
        turning: bool,
        cost: f64,
        /// Its last step in `steps`.
        node: usize,
    }
    // Every sequence's steps as a tree: each step with its parent.
    let mut steps: Vec<(usize, FilterStep)> = vec![(usize::MAX, first.step)];
    let mut beam = vec![Sequence {
        state: first.step.filtered,
        turning: false,
        cost: 0.0,
        node: 0,
    }];
    let width = s.smoother_beam.max(1);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    for (k, e) in rest.iter().enumerate() {
        progress(k + 1);
        let t_s = e.step.filtered.t_s;
        let expand = |q: &Sequence| {
            let (best, own_bests) = choose(s, &q.state, q.turning, t_s, &e.measurements);
            let mut next: Vec<(Sequence, FilterStep)> = own_bests
                .iter()
                .filter_map(|c| {
                    let (post, _) = c.updated.filter(|(_, o)| o.p_value >= s.gate_p)?;
                    Some((
                        Sequence {
                            state: post,
                            turning: c.noise.turn_jerk_m2_per_s5.is_some(),
                            cost: q.cost + c.cost,
                            node: q.node,
                        },
                        FilterStep {
                            predicted: c.predicted,
                            transition: c.transition,
                            filtered: post,
                        },
                    ))
                })
                .collect();
            if next.is_empty() {
                // No update passes: the prediction, as the filter takes it.
                let cost = if best.cost.is_finite() {
                    best.cost
                } else {
                    0.0
                };
                next.push((
                    Sequence {
                        cost: q.cost + cost,
                        state: best.predicted,
                        ..*q
                    },
                    FilterStep {
                        predicted: best.predicted,
                        transition: best.transition,
                        filtered: best.predicted,
                    },
                ));
            }
            next
        };
        // The sequences are continued independently: on every core, each
        // its share, gathered in order (the same result on any machine).
        let mut next: Vec<(Sequence, FilterStep)> = if threads > 1 && beam.len() > 1 {
            let expand = &expand;
            std::thread::scope(|scope| {
                let parts: Vec<_> = beam
                    .chunks(beam.len().div_ceil(threads))
                    .map(|part| {
                        scope.spawn(move || part.iter().flat_map(expand).collect::<Vec<_>>())
                    })
                    .collect();
                parts
                    .into_iter()
                    .flat_map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                    .collect()
            })
        } else {
            beam.iter().flat_map(expand).collect()
        };
        next.sort_by(|a, b| a.0.cost.total_cmp(&b.0.cost));
        // The cheapest of each kind first, so a beam never holds only
        // sequences that turn, or only ones that do not.
        let mut order: Vec<usize> = [true, false]
            .iter()
            .filter_map(|&t| next.iter().position(|(q, _)| q.turning == t))
            .collect();
        order.sort_unstable();
        for k in 0..next.len() {
            if order.len() >= width {
                break;
            }
            if !order.contains(&k) {
                order.push(k);
            }
        }
        order.truncate(width);
        order.sort_unstable();
        beam = order
            .into_iter()
            .map(|k| {
                let (mut q, step) = next[k];
                steps.push((q.node, step));
                q.node = steps.len() - 1;
                q
            })
            .collect();
    }
    let best = beam
        .iter()
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
        .expect("a beam is never empty");
    let mut out = Vec::with_capacity(run.len());
    let mut node = best.node;
    while node != usize::MAX {
        out.push(steps[node].1);
        node = steps[node].0;
    }
    out.reverse();
    out
}
