//! Choosing calibration points for the bound that includes the
//! calibration's own uncertainty.
//!
//! A calibration point `k` adds to the information about the sensors'
//! parameters `g` (every sensor's G, 18 real numbers each) a positive
//! semidefinite term `L_kᵀ L_k`: its field rows (eq. 36, the phase removed
//! by eq. 42) and prism rows after its own pose has been eliminated (the
//! Schur complement; the pose is a nuisance). With `B` what every
//! calibration has anyway (the phase gauge of each G), the information of a
//! set `P` of points is `S(P) = B + Σ_{k∈P} L_kᵀ L_k` and the covariance of
//! `g` is proportional to `S(P)⁻¹`.
//!
//! A trajectory pose localized with the calibrated G moves by `A_p·Δg` for
//! an error `Δg` (the first-order sensitivity of the pose fit, eq. 38), so
//! the calibration adds `A_p S⁻¹ A_pᵀ` to its bound. Averaged over the
//! targets, the position part is `tr(M·S(P)⁻¹)` with `M = mean_p A_pᵀ E A_p`
//! (E picks the position rows): an L-optimal criterion, linear in the
//! covariance and weighted by what the targets are sensitive to. D-optimality
//! on `S` alone (`log det S`) ignores `M` and spends points on parameters the
//! targets do not feel.
//!
//! [`choose_points`] minimises `tr(M·S(P)⁻¹)` over `|P| = K` points of a
//! candidate pool:
//!
//! 1. **greedy**: add, K times, the candidate that lowers the criterion
//!    most (with a tiny ridge `εI` while `S` is still singular). The
//!    criterion is not supermodular, so greedy carries no approximation
//!    guarantee here; it is a start.
//! 2. **exchange** (Fedorov): for each chosen point in turn, the best swap
//!    with an unchosen candidate, while a swap lowers the exact criterion
//!    (no ridge). Each accepted swap lowers it, so the result is never worse
//!    than its start and ends where no single swap helps: a local optimum.
//!    Optional further starts (e.g. a calibration's existing poses, appended
//!    to the pool) are exchanged too and the lowest local optimum is kept,
//!    so the plan is never worse than any start given.
//! 3. [`exchange_from`] alone repeats the exchange from a found set over
//!    new candidates (e.g. poses near the chosen ones): again never worse
//!    than its start, again a local optimum over its pool.
//!
//! Each trial uses the Woodbury identity: with `C = I + L S⁻¹ Lᵀ`,
//! `tr(M (S + LᵀL)⁻¹) = tr(M S⁻¹) − tr(C⁻¹ · L S⁻¹ M S⁻¹ Lᵀ)`, so a
//! candidate costs two `r × n` by `n × n` products rather than an inverse.

use super::DesignError;
use nalgebra::DMatrix;

/// What [`choose_points`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct PointSelection {
    /// Indices into the candidates.
    pub chosen: Vec<usize>,
    /// `tr(M S⁻¹)` of the greedy set.
    pub greedy_value: f64,
    /// `tr(M S⁻¹)` of each extra start before its exchange.
    pub start_values: Vec<f64>,
    /// `tr(M S⁻¹)` of the chosen set.
    pub value: f64,
    /// Which start the chosen set was exchanged from: 0 greedy, `i + 1` the
    /// extra start `i`.
    pub from_start: usize,
    /// Swaps the exchange of the chosen set accepted.
    pub swaps: usize,
}

/// Settings of [`choose_points`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExchangeOptions {
    /// Passes over the chosen points at most; each pass tries every swap of
    /// every chosen point.
    pub max_passes: usize,
}

impl Default for ExchangeOptions {
    fn default() -> Self {
        Self { max_passes: 20 }
    }
}

fn inverse_spd(s: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let inv = s.clone().cholesky()?.inverse();
    inv.iter().all(|x| x.is_finite()).then_some(inv)
}

/// `tr(M S⁻¹)` for symmetric `M` and `S⁻¹`.
fn trace_product(m: &DMatrix<f64>, s_inv: &DMatrix<f64>) -> f64 {
    m.component_mul(s_inv).sum()
}

/// The information of a set of points: `base + Σ LᵀL`.
pub fn information(factors: &[DMatrix<f64>], base: &DMatrix<f64>, set: &[usize]) -> DMatrix<f64> {
    let mut s = base.clone();
    for &k in set {
        s += factors[k].tr_mul(&factors[k]);
    }
    s
}

/// `tr(M·S(set)⁻¹)`; infinite where `S` is singular.
pub fn criterion(
    factors: &[DMatrix<f64>],
    base: &DMatrix<f64>,
    weight: &DMatrix<f64>,
    set: &[usize],
) -> f64 {
    inverse_spd(&information(factors, base, set))
        .map_or(f64::INFINITY, |inv| trace_product(weight, &inv))
}

/// `S⁻¹` and `T = S⁻¹ M S⁻¹` at the current set, for Woodbury trials.
struct Current {
    s: DMatrix<f64>,
    s_inv: DMatrix<f64>,
    t: DMatrix<f64>,
    value: f64,
}

impl Current {
    fn new(s: DMatrix<f64>, weight: &DMatrix<f64>) -> Option<Self> {
        let s_inv = inverse_spd(&s)?;
        let t = &s_inv * weight * &s_inv;
        let value = trace_product(weight, &s_inv);
        Some(Self { s, s_inv, t, value })
    }

    /// How much adding `l`'s information lowers the criterion.
    fn gain(&self, l: &DMatrix<f64>) -> Option<f64> {
        let b = l * &self.s_inv;
        let mut c = &b * l.transpose();
        for i in 0..c.nrows() {
            c[(i, i)] += 1.0;
        }
        let d = (l * &self.t) * l.transpose();
        let x = c.cholesky()?.solve(&d);
        let g = x.trace();
        g.is_finite().then_some(g)
    }
}

/// Choose `count` of the candidates' `factors` (each `r_k × n`, its
/// information `LᵀL`) minimising `tr(M·S⁻¹)` with `S = base + Σ LᵀL`
/// (module doc): greedy, then exchange from the greedy set and from each of
/// `starts`; the lowest local optimum is kept.
pub fn choose_points(
    factors: &[DMatrix<f64>],
    base: &DMatrix<f64>,
    weight: &DMatrix<f64>,
    count: usize,
    starts: &[Vec<usize>],
    options: &ExchangeOptions,
) -> Result<PointSelection, DesignError> {
    let n = base.nrows();
    if factors.len() < count {
        return Err(DesignError::TooFewCandidates {
            count,
            candidates: factors.len(),
        });
    }
    if count == 0 {
        return Err(DesignError::NoPoints);
    }
    // The ridge: far below any one point's information, so that it only
    // stands in for the directions no chosen point has seen yet.
    let mean_diag = factors
        .iter()
        .map(|l| l.iter().map(|x| x * x).sum::<f64>())
        .sum::<f64>()
        / (factors.len() * n).max(1) as f64;
    let ridge = DMatrix::<f64>::identity(n, n) * (mean_diag * 1e-9).max(f64::MIN_POSITIVE);

    let mut chosen: Vec<usize> = Vec::with_capacity(count);
    let mut cur = Current::new(base + &ridge, weight).ok_or(DesignError::GUndetermined)?;
    for _ in 0..count {
        let best = (0..factors.len())
            .filter(|c| !chosen.contains(c))
            .filter_map(|c| cur.gain(&factors[c]).map(|g| (c, g)))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let Some((c, _)) = best else {
            return Err(DesignError::GUndetermined);
        };
        chosen.push(c);
        let s = &cur.s + factors[c].tr_mul(&factors[c]);
        cur = Current::new(s, weight).ok_or(DesignError::GUndetermined)?;
    }
    let greedy_value = criterion(factors, base, weight, &chosen);
    if !greedy_value.is_finite() {
        return Err(DesignError::GUndetermined);
    }
    let (mut best_set, mut best_value, mut swaps) =
        exchange(factors, base, weight, chosen, options);
    let mut from_start = 0;
    let mut start_values = Vec::with_capacity(starts.len());
    for (i, start) in starts.iter().enumerate() {
        if start.len() != count || start.iter().any(|&k| k >= factors.len()) {
            return Err(DesignError::BadStart {
                start: i,
                count,
                candidates: factors.len(),
            });
        }
        start_values.push(criterion(factors, base, weight, start));
        let (set, value, s) = exchange(factors, base, weight, start.clone(), options);
        if value < best_value {
            (best_set, best_value, swaps, from_start) = (set, value, s, i + 1);
        }
    }
    Ok(PointSelection {
        chosen: best_set,
        greedy_value,
        start_values,
        value: best_value,
        from_start,
        swaps,
    })
}

/// Fedorov's exchange alone, from `start` (e.g. a set found before, with
/// new candidates near it): never worse than `start`. Returns the set, its
/// criterion and the swaps made.
pub fn exchange_from(
    factors: &[DMatrix<f64>],
    base: &DMatrix<f64>,
    weight: &DMatrix<f64>,
    start: Vec<usize>,
    options: &ExchangeOptions,
) -> Result<(Vec<usize>, f64, usize), DesignError> {
    if start.iter().any(|&k| k >= factors.len()) {
        return Err(DesignError::BadStart {
            start: 0,
            count: start.len(),
            candidates: factors.len(),
        });
    }
    let (set, value, swaps) = exchange(factors, base, weight, start, options);
    if value.is_finite() {
        Ok((set, value, swaps))
    } else {
        Err(DesignError::GUndetermined)
    }
}

/// Fedorov's exchange from `chosen` on the exact criterion. Returns the
/// set, its criterion and the swaps made.
fn exchange(
    factors: &[DMatrix<f64>],
    base: &DMatrix<f64>,
    weight: &DMatrix<f64>,
    mut chosen: Vec<usize>,
    options: &ExchangeOptions,
) -> (Vec<usize>, f64, usize) {
    let mut s = information(factors, base, &chosen);
    let mut value = inverse_spd(&s).map_or(f64::INFINITY, |inv| trace_product(weight, &inv));
    let mut swaps = 0;
    for _ in 0..options.max_passes {
        let mut improved = false;
        for slot in 0..chosen.len() {
            let out = chosen[slot];
            let without = &s - factors[out].tr_mul(&factors[out]);
            // One point fewer can leave S singular only with a handful of
            // points; such a slot is kept.
            let Some(cur) = Current::new(without.clone(), weight) else {
                continue;
            };
            let best = (0..factors.len())
                .filter(|c| !chosen.contains(c))
                .filter_map(|c| cur.gain(&factors[c]).map(|g| (c, cur.value - g)))
                .filter(|&(_, v)| v < value * (1.0 - 1e-9))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((c, _)) = best {
                chosen[slot] = c;
                s = without + factors[c].tr_mul(&factors[c]);
                // The exact value, not the Woodbury estimate, so that
                // rounding cannot accumulate over many swaps.
                value = inverse_spd(&s).map_or(f64::INFINITY, |inv| trace_product(weight, &inv));
                swaps += 1;
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    (chosen, value, swaps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random problem: `n` parameters, `pool` candidates of rank `r`.
    fn problem(seed: u64, n: usize, pool: usize, r: usize) -> (Vec<DMatrix<f64>>, DMatrix<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let factors = (0..pool)
            .map(|_| DMatrix::from_fn(r, n, |_, _| rng.random::<f64>() - 0.5))
            .collect();
        let a = DMatrix::from_fn(3, n, |_, _| rng.random::<f64>() - 0.5);
        (factors, a.tr_mul(&a))
    }

    #[test]
    fn woodbury_trials_equal_the_direct_criterion() {
        let (f, m) = problem(1, 8, 10, 2);
        let base = DMatrix::identity(8, 8) * 0.1;
        let set = [0, 3, 5];
        let cur = Current::new(information(&f, &base, &set), &m).unwrap();
        for c in [1, 2, 7] {
            let direct = criterion(&f, &base, &m, &[0, 3, 5, c]);
            let trial = cur.value - cur.gain(&f[c]).unwrap();
            assert!((trial / direct - 1.0).abs() < 1e-9, "{trial} {direct}");
        }
    }

    #[test]
    fn exchange_never_loses_and_ends_at_a_one_swap_optimum() {
        let (f, m) = problem(2, 10, 30, 2);
        let base = DMatrix::zeros(10, 10);
        let start: Vec<usize> = (0..8).collect();
        let sel = choose_points(
            &f,
            &base,
            &m,
            8,
            std::slice::from_ref(&start),
            &ExchangeOptions::default(),
        )
        .unwrap();
        assert!(sel.value <= sel.greedy_value * (1.0 + 1e-12));
        assert!(sel.value <= sel.start_values[0] * (1.0 + 1e-12));
        assert!((criterion(&f, &base, &m, &sel.chosen) / sel.value - 1.0).abs() < 1e-9);
        for slot in 0..8 {
            for c in (0..30).filter(|c| !sel.chosen.contains(c)) {
                let mut s = sel.chosen.clone();
                s[slot] = c;
                assert!(criterion(&f, &base, &m, &s) >= sel.value * (1.0 - 1e-6));
            }
        }
    }

    #[test]
    fn the_weight_steers_the_choice() {
        // Two kinds of candidate: ones that see parameter 0, ones that see 1.
        let f: Vec<DMatrix<f64>> = (0..6)
            .map(|i| {
                let mut l = DMatrix::zeros(1, 2);
                l[(0, i % 2)] = 1.0 + 0.01 * i as f64;
                l
            })
            .collect();
        let base = DMatrix::identity(2, 2) * 1e-3;
        let mut m = DMatrix::zeros(2, 2);
        m[(0, 0)] = 1.0;
        m[(1, 1)] = 1e-4;
        let sel = choose_points(&f, &base, &m, 2, &[], &ExchangeOptions::default()).unwrap();
        // Nearly all the weight is on parameter 0: both points measure it.
        assert!(sel.chosen.iter().all(|c| c % 2 == 0), "{:?}", sel.chosen);
    }

    #[test]
    fn a_bad_start_is_an_error() {
        let (f, m) = problem(3, 4, 5, 2);
        let base = DMatrix::identity(4, 4);
        let e = choose_points(&f, &base, &m, 3, &[vec![0, 1]], &ExchangeOptions::default());
        assert!(matches!(e, Err(DesignError::BadStart { .. })), "{e:?}");
    }
}
