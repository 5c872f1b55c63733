//! The fixed-interval (Rauch-Tung-Striebel) smoother over a run of filter
//! steps: each epoch's estimate from all epochs before and after it.
//!
//! With `x̂ₖ, Pₖ` the filtered state, `x̂ₖ₊₁⁻, Pₖ₊₁⁻` the prediction of the
//! next epoch and `F` the transition between their error coordinates,
//! `Cₖ = Pₖ·Fᵀ·(Pₖ₊₁⁻)⁻¹`, `x̂ₖˢ = x̂ₖ ⊕ Cₖ·(x̂ₖ₊₁ˢ ⊖ x̂ₖ₊₁⁻)` and
//! `Pₖˢ = Pₖ + Cₖ·(Pₖ₊₁ˢ − Pₖ₊₁⁻)·Cₖᵀ`, every covariance carried into the
//! tangent basis of the state it belongs to.
//!
//! The steps are conditioned on a motion model and process noise per
//! epoch; the tracker hands it those it chose with hindsight over the whole
//! run, not the filter's own epoch-by-epoch choice
//! ([`super::tracker::Tracker::smoothed`]).

use super::filter::{StateMatrix, TrackState, basis_change, rotate_blocks as rotate};

/// One epoch of a continuous run of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterStep {
    /// The prediction from the previous step (the first step's own start).
    pub predicted: TrackState,
    /// The transition from the previous step's filtered error coordinates
    /// to `predicted`'s.
    pub transition: StateMatrix,
    pub filtered: TrackState,
}

/// The smoothed states of a continuous run, in order.
pub fn smooth(steps: &[FilterStep]) -> Vec<TrackState> {
    let Some(last) = steps.last() else {
        return Vec::new();
    };
    let mut out = vec![last.filtered; steps.len()];
    for k in (0..steps.len() - 1).rev() {
        let filt = &steps[k].filtered;
        let next = &steps[k + 1];
        let pred = &next.predicted;
        let Some(pred_chol) = pred.covariance.cholesky() else {
            out[k] = *filt;
            continue;
        };
        // C = P·Fᵀ·(P⁻)⁻¹, as (P⁻)⁻¹·F·P transposed.
        let gain = pred_chol
            .solve(&(next.transition * filt.covariance))
            .transpose();
        let later = &out[k + 1];
        let diff = pred.difference(later);
        let t = rotate(&basis_change(&later.pose.normal, &pred.pose.normal));
        let later_cov = t * later.covariance * t.transpose();
        let mut s = filt.retract(&(gain * diff));
        s.t_s = filt.t_s;
        let cov = filt.covariance + gain * (later_cov - pred.covariance) * gain.transpose();
        let t = rotate(&basis_change(&filt.pose.normal, &s.pose.normal));
        s.covariance = t * cov * t.transpose();
        s.covariance = (s.covariance + s.covariance.transpose()) * 0.5;
        out[k] = s;
    }
    out
}
