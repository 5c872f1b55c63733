//! The one Levenberg-Marquardt driver of the workspace: the pose fit of
//! eq. (38) (5 unknowns), the per-sensor calibration of eq. (36)
//! (18 unknowns) and the joint and self-calibrations (every G and every pose,
//! solved by a Schur complement in `calib::joint`) all steer their damping
//! here. The problems differ in how they solve one damped step and how a
//! step moves the state, not in how the damping is steered, so the driver
//! takes both as closures: [`minimize_with`] for any problem, [`minimize`]
//! for a small dense one with fixed-size normal equations.
//!
//! The damping rules: an accepted step divides λ by 3 (down to a floor), a
//! rejected one multiplies it by 4, a damped system that cannot be solved by
//! 10; past 1e12 the search ends (no step along the gradient lowers the cost:
//! a minimum to the precision of the arithmetic, or a system that no damping
//! makes solvable).

use nalgebra::{SMatrix, SVector};

/// λ is divided by this after an accepted step.
const DECREASE: f64 = 3.0;
/// λ is multiplied by this after a step that did not lower the cost.
const INCREASE: f64 = 4.0;
/// λ is multiplied by this when the damped system cannot be solved.
const INCREASE_SINGULAR: f64 = 10.0;
/// Past this λ a search ends.
const MAX_LAMBDA: f64 = 1e12;

/// How the damping starts and when a search stops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmSettings {
    pub max_iterations: u32,
    pub initial_lambda: f64,
    /// The damping never falls below this.
    pub min_lambda: f64,
    /// The smallest diagonal entry damping scales from, so that an unknown
    /// the data do not touch still gets some ([`minimize`] only).
    pub diagonal_floor: f64,
}

/// The damping schedule of [`minimize_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Damping {
    pub max_iterations: u32,
    pub initial_lambda: f64,
    /// λ never falls below this after an accepted step.
    pub min_lambda: f64,
    /// A raise of λ starts from at least this, so that a λ that fell to
    /// `min_lambda` comes back within a few rejected steps.
    pub raise_from: f64,
}

impl From<&LmSettings> for Damping {
    fn from(s: &LmSettings) -> Self {
        Self {
            max_iterations: s.max_iterations,
            initial_lambda: s.initial_lambda,
            min_lambda: s.min_lambda,
            raise_from: s.min_lambda,
        }
    }
}

/// Why a search ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// An accepted step met the caller's stopping rule.
    Converged,
    /// No damped step lowered the cost up to the largest damping: a minimum
    /// to the precision of the arithmetic.
    NoDescent,
    /// The damped system could not be solved up to the largest damping.
    Singular,
    /// The iteration limit.
    IterationLimit,
    /// The cost at the state is not finite.
    NotFinite,
}

/// How a search went; the state is where it ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmReport {
    pub cost: f64,
    pub iterations: u32,
    /// A stopping rule was met (not the iteration limit, not a breakdown).
    pub converged: bool,
    pub ending: Ending,
}

/// The end of a search of [`minimize`].
#[derive(Debug, Clone, PartialEq)]
pub struct LmOutcome<S> {
    pub state: S,
    pub cost: f64,
    pub iterations: u32,
    /// A stopping rule was met (not the iteration limit, not a breakdown).
    pub converged: bool,
    pub ending: Ending,
}

/// Minimise from `state`, which it leaves at the last accepted step (also
/// when the step fails: what was reached is kept).
///
/// - `linearize(state)` gives the cost at a state and whatever the step
///   needs from there (the normal equations, their factors);
/// - `damped_step(state, linearization, λ)` solves one step damped by λ and
///   gives the moved state with the step itself, `Ok(None)` where the
///   damped system cannot be solved (λ is then raised), or an error that
///   ends the search;
/// - `done(state, step, cost_before, cost_after)` says, after an accepted
///   step, whether to stop.
pub fn minimize_with<S, L, D, E>(
    state: &mut S,
    damping: &Damping,
    linearize: impl FnMut(&S) -> (f64, L),
    damped_step: impl FnMut(&S, &L, f64) -> Result<Option<(S, D)>, E>,
    mut done: impl FnMut(&S, &D, f64, f64) -> bool,
) -> Result<LmReport, E> {
    minimize_with_seeing(
        state,
        damping,
        linearize,
        damped_step,
        |s, step, before, after, _| done(s, step, before, after),
    )
}

/// [`minimize_with`] whose `done(state, step, cost_before, cost_after,
/// linearization)` also sees the linearization at the new state.
pub fn minimize_with_seeing<S, L, D, E>(
    state: &mut S,
    damping: &Damping,
    mut linearize: impl FnMut(&S) -> (f64, L),
    mut damped_step: impl FnMut(&S, &L, f64) -> Result<Option<(S, D)>, E>,
    mut done: impl FnMut(&S, &D, f64, f64, &L) -> bool,
) -> Result<LmReport, E> {
    let (mut cost, mut lin) = linearize(state);
    let mut lambda = damping.initial_lambda;
    let mut iterations = 0;
    let mut ending = Ending::IterationLimit;
    while iterations < damping.max_iterations {
        if !cost.is_finite() {
            break;
        }
        iterations += 1;
        let Some((candidate, step)) = damped_step(state, &lin, lambda)? else {
            lambda = lambda.max(damping.raise_from) * INCREASE_SINGULAR;
            if lambda > MAX_LAMBDA {
                ending = Ending::Singular;
                break;
            }
            continue;
        };
        let (c_new, lin_new) = linearize(&candidate);
        if c_new.is_finite() && c_new <= cost {
            let stop = done(state, &step, cost, c_new, &lin_new);
            *state = candidate;
            cost = c_new;
            lin = lin_new;
            lambda = (lambda / DECREASE).max(damping.min_lambda);
            if stop {
                ending = Ending::Converged;
                break;
            }
        } else {
            lambda = lambda.max(damping.raise_from) * INCREASE;
            if lambda > MAX_LAMBDA {
                ending = Ending::NoDescent;
                break;
            }
        }
    }
    if !cost.is_finite() {
        ending = Ending::NotFinite;
    }
    Ok(LmReport {
        cost,
        iterations,
        converged: matches!(ending, Ending::Converged | Ending::NoDescent),
        ending,
    })
}

/// Minimise a small dense problem from `state`. `eval` gives `(cost, JᵀJ,
/// Jᵀr)` at a state, `retract` moves a state by a step, and `done(step,
/// cost_before, cost_after)` says, after an accepted step, whether to stop.
/// The damping adds `λ·max(JᵀJ_ii, diagonal_floor)` to each diagonal entry.
pub fn minimize<const N: usize, S: Clone>(
    state: S,
    settings: &LmSettings,
    eval: impl Fn(&S) -> (f64, SMatrix<f64, N, N>, SVector<f64, N>),
    retract: impl Fn(&S, &SVector<f64, N>) -> S,
    done: impl Fn(&SVector<f64, N>, f64, f64) -> bool,
) -> LmOutcome<S> {
    minimize_seeing(
        state,
        settings,
        eval,
        retract,
        |step, before, after, _, _| done(step, before, after),
    )
}

/// [`minimize`] whose `done(step, cost_before, cost_after, JᵀJ, Jᵀr)` also
/// sees the normal equations at the new state, for a rule on the step that
/// would come next.
pub fn minimize_seeing<const N: usize, S: Clone>(
    mut state: S,
    settings: &LmSettings,
    eval: impl Fn(&S) -> (f64, SMatrix<f64, N, N>, SVector<f64, N>),
    retract: impl Fn(&S, &SVector<f64, N>) -> S,
    done: impl Fn(&SVector<f64, N>, f64, f64, &SMatrix<f64, N, N>, &SVector<f64, N>) -> bool,
) -> LmOutcome<S> {
    let report = minimize_with_seeing(
        &mut state,
        &Damping::from(settings),
        |s| {
            let (cost, jtj, jtr) = eval(s);
            (cost, (jtj, jtr))
        },
        |s, (jtj, jtr), lambda| {
            let mut damped = *jtj;
            for i in 0..N {
                damped[(i, i)] += lambda * jtj[(i, i)].max(settings.diagonal_floor);
            }
            Ok::<_, std::convert::Infallible>(damped.cholesky().map(|chol| {
                let step = -chol.solve(jtr);
                (retract(s, &step), step)
            }))
        },
        |_, step, before, after, (jtj, jtr)| done(step, before, after, jtj, jtr),
    );
    let report = match report {
        Ok(r) => r,
        Err(never) => match never {},
    };
    LmOutcome {
        state,
        cost: report.cost,
        iterations: report.iterations,
        converged: report.converged,
        ending: report.ending,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};

    fn rosenbrock(p: &Vector2<f64>) -> (f64, Matrix2<f64>, Vector2<f64>) {
        // r = (10(y − x²), 1 − x): the classic curved valley.
        let r = Vector2::new(10.0 * (p.y - p.x * p.x), 1.0 - p.x);
        let j = Matrix2::new(-20.0 * p.x, 10.0, -1.0, 0.0);
        (r.norm_squared(), j.transpose() * j, j.transpose() * r)
    }

    const SETTINGS: LmSettings = LmSettings {
        max_iterations: 200,
        initial_lambda: 1e-3,
        min_lambda: 1e-12,
        diagonal_floor: 1e-12,
    };

    #[test]
    fn minimises_rosenbrock() {
        let out = minimize(
            Vector2::new(-1.2, 1.0),
            &SETTINGS,
            rosenbrock,
            |p, s| p + s,
            |s, _, _| s.norm() < 1e-12,
        );
        assert!(out.converged);
        assert!(
            (out.state - Vector2::new(1.0, 1.0)).norm() < 1e-8,
            "{:?}",
            out.state
        );
    }

    #[test]
    fn a_system_no_damping_solves_ends_as_singular() {
        // JᵀJ = 0 with a zero floor: every damped system is singular.
        let out = minimize(
            Vector2::new(0.0, 0.0),
            &LmSettings {
                diagonal_floor: 0.0,
                ..SETTINGS
            },
            |_| (1.0, Matrix2::zeros(), Vector2::new(1.0, 0.0)),
            |p, s| p + s,
            |_, _, _| false,
        );
        assert_eq!(out.ending, Ending::Singular);
        assert!(!out.converged);
        assert!(out.iterations < 30, "{}", out.iterations);
    }

    #[test]
    fn an_error_of_the_step_ends_the_search() {
        let mut x = 1.0;
        let out: Result<LmReport, &str> = minimize_with(
            &mut x,
            &Damping::from(&SETTINGS),
            |x| (x * x, ()),
            |_, _, _| Err("broke"),
            |_, _: &f64, _, _| false,
        );
        assert_eq!(out, Err("broke"));
    }

    #[test]
    fn a_step_that_never_lowers_the_cost_ends_at_a_minimum() {
        // Every move, however small, costs more than staying.
        let out = minimize(
            Vector2::new(0.0, 0.0),
            &SETTINGS,
            |p| {
                let cost = if *p == Vector2::zeros() { 1.0 } else { 2.0 };
                (cost, Matrix2::identity(), Vector2::new(1.0, 1.0))
            },
            |p, s| p - s,
            |_, _, _| false,
        );
        assert_eq!(out.ending, Ending::NoDescent);
        assert!(out.converged);
        assert_eq!(out.state, Vector2::zeros());
    }
}
