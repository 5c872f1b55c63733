//! The tracking filter: an iterated extended Kalman filter over the 5-DoF
//! pose and its rates, updated from each sensor's field estimate itself.
//!
//! The state is the position `p`, its velocity `v`, its acceleration `a`,
//! the unit normal `n` and its rate `ṅ` (a vector in the tangent plane of
//! `n`). Its error coordinates are `(δp, δa, δb, δv, δȧ, δḃ, δacc)`, the
//! normal moved in its tangent plane as the pose fit moves it
//! (`n' = normalize(n + δa·u + δb·v)`).
//!
//! Each prediction takes one of two motion models ([`ProcessNoise`]): the
//! constant-velocity one driven by white acceleration, which holds `a` at
//! zero, or the turn model, in which the path bends as the acceleration
//! says: `v̈ = −ω²·v` with `ω = |a⊥|/|v|` (`a⊥` the part of `a` across `v`),
//! which follows a circular arc at constant speed exactly and reduces to
//! constant acceleration as `ω → 0`, driven by white jerk. The tracker
//! picks, epoch by epoch, the model and noise under which the innovations
//! are most likely. The acceleration never enters a sensor's residual
//! directly (over a node's few milliseconds it moves the TX by
//! nanometres): it is updated through its covariance with the rest.
//!
//! A sensor's measurement enters through the same phase-projected residual
//! as the fit of eq. (38): its unknown phase α is removed analytically by
//! eq. (42) at every linearisation, so the filter never needs a phase model.
//! Each sensor carries its own time `t_η`, and its residual is taken at the
//! pose the state predicts for that time, `p + v·(t_η − t)`,
//! `normalize(n + ṅ·(t_η − t))`: sensors of one epoch acquired at different
//! moments each inform the pose where it was, and a sensor that is missing
//! just makes the update smaller.
//!
//! Whitened residuals have variance ½ per real component, so the update
//! minimises `½·δᵀP⁻¹δ + Σ‖r(δ)‖²` by Gauss-Newton (the iterated EKF), and
//! twice its minimum is the innovations' χ² with `5·N` degrees of freedom
//! (six real residuals less one phase per sensor).

use crate::dipole::field_with_pose_columns;
use crate::pose::tangent_basis;
use crate::solver::{ModelField, Observation};
use crate::{Pose, chi2};
use nalgebra::{Matrix2, SMatrix, SVector, Unit, Vector3};

/// Error-state dimension: position 3, normal 2, velocity 3, normal rate 2,
/// acceleration 3.
pub const DIM: usize = 13;
/// The part of the error state the sensors see: pose and rates.
const SEEN: usize = 10;
/// Error-state vector.
pub type StateVector = SVector<f64, DIM>;
/// Error-state covariance.
pub type StateMatrix = SMatrix<f64, DIM, DIM>;

/// How fast the TX may change its motion: the motion model of one
/// prediction and the spectral densities of the white noise that drives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcessNoise {
    /// Of the position's acceleration, m²/s³.
    pub position_m2_per_s3: f64,
    /// Of the normal's angular acceleration, rad²/s³.
    pub normal_rad2_per_s3: f64,
    /// `None`: the constant-velocity model, the acceleration held at zero.
    /// `Some(q)`: the turn model, its acceleration driven by white jerk of
    /// spectral density `q`, m²/s⁵.
    pub turn_jerk_m2_per_s5: Option<f64>,
}

impl ProcessNoise {
    /// A TX carried by hand: a walker's velocity wanders by about 0.7 m/s
    /// and a hand turns the TX at about 1.4 rad/s within a second
    /// (`sqrt(q·1 s)`), so `q = 0.5 m²/s³` and `q = 2 rad²/s³`.
    pub const HAND_CARRIED: Self = Self {
        position_m2_per_s3: 0.5,
        normal_rad2_per_s3: 2.0,
        turn_jerk_m2_per_s5: None,
    };

    /// A TX that keeps its motion (standing, or carried steadily): the
    /// velocity wanders by 3 µm/s and the normal's rate by 3 µrad/s
    /// within a second. The tracker climbs a ladder from here to
    /// [`Self::HAND_CARRIED`] in an epoch whose innovations a higher level
    /// explains better.
    pub const QUIET: Self = Self {
        position_m2_per_s3: 1e-11,
        normal_rad2_per_s3: 1e-11,
        turn_jerk_m2_per_s5: None,
    };
}

impl Default for ProcessNoise {
    fn default() -> Self {
        Self::HAND_CARRIED
    }
}

/// One sensor's field estimate with the time its acquisition window was
/// centred on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedObservation {
    pub t_s: f64,
    pub observation: Observation,
}

/// The filter's estimate at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackState {
    pub t_s: f64,
    pub pose: Pose,
    pub velocity_m_s: Vector3<f64>,
    /// Zero under the constant-velocity model.
    pub acceleration_m_s2: Vector3<f64>,
    /// `ṅ`, rad/s, orthogonal to the normal.
    pub normal_rate: Vector3<f64>,
    /// Covariance of the error coordinates in `tangent_basis(pose.normal)`.
    pub covariance: StateMatrix,
}

/// What one update found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateOutcome {
    /// Twice the minimum of the update's objective: χ² of the innovations.
    pub chi2: f64,
    /// Its degrees of freedom, `5·N`.
    pub dof: f64,
    /// `P(χ² ≥ chi2)`.
    pub p_value: f64,
    pub sensors: usize,
    pub iterations: u32,
    /// `ln det(P·P⁺⁻¹)`, prior over posterior covariance: with `chi2` the
    /// innovations' likelihood, `−2 ln L = chi2 + this` up to a constant
    /// that does not depend on the prior (the log-determinant of the
    /// innovations' covariance relative to the noise's).
    pub log_det_ratio: f64,
}

/// The 2×2 map from tangent coordinates at `from` to those at `to`.
pub fn basis_change(from: &Vector3<f64>, to: &Vector3<f64>) -> Matrix2<f64> {
    let (u, v) = tangent_basis(from);
    let (u2, v2) = tangent_basis(to);
    Matrix2::new(u2.dot(&u), u2.dot(&v), v2.dot(&u), v2.dot(&v))
}

/// The variance of the acceleration the constant-velocity model holds at
/// zero, (m/s²)²: small enough to change nothing, large enough to keep the
/// covariance positive definite.
const HELD_ACCELERATION_VAR: f64 = 1e-12;

/// Speeds below this bend no path: the turn model is constant acceleration.
const TURN_MIN_SPEED_M_S: f64 = 0.05;

/// `blockdiag(I₃, T, I₃, T, I₃)`.
pub(crate) fn rotate_blocks(t: &Matrix2<f64>) -> StateMatrix {
    let mut m = StateMatrix::identity();
    m.fixed_view_mut::<2, 2>(3, 3).copy_from(t);
    m.fixed_view_mut::<2, 2>(8, 8).copy_from(t);
    m
}

/// `B·C·Bᵀ` for `B = rotate_blocks(t)`, touching only the normal's rows
/// and columns.
pub(crate) fn rotate_covariance(c: &StateMatrix, t: &Matrix2<f64>) -> StateMatrix {
    let mut out = *c;
    for base in [3, 8] {
        for col in 0..DIM {
            let (x, y) = (out[(base, col)], out[(base + 1, col)]);
            out[(base, col)] = t[(0, 0)] * x + t[(0, 1)] * y;
            out[(base + 1, col)] = t[(1, 0)] * x + t[(1, 1)] * y;
        }
    }
    for base in [3, 8] {
        for row in 0..DIM {
            let (x, y) = (out[(row, base)], out[(row, base + 1)]);
            out[(row, base)] = t[(0, 0)] * x + t[(0, 1)] * y;
            out[(row, base + 1)] = t[(1, 0)] * x + t[(1, 1)] * y;
        }
    }
    out
}

fn project(w: &Vector3<f64>, n: &Vector3<f64>) -> Vector3<f64> {
    w - n * n.dot(w)
}

impl TrackState {
    /// A state at a pose with the given pose covariance (in the pose's
    /// tangent basis, as the bound gives it) and rates unknown to within
    /// `velocity_sigma_m_s` and `normal_rate_sigma_rad_s`.
    pub fn new(
        t_s: f64,
        pose: Pose,
        pose_covariance: &SMatrix<f64, 5, 5>,
        velocity_sigma_m_s: f64,
        normal_rate_sigma_rad_s: f64,
    ) -> Self {
        let mut covariance = StateMatrix::zeros();
        covariance
            .fixed_view_mut::<5, 5>(0, 0)
            .copy_from(pose_covariance);
        for i in 5..8 {
            covariance[(i, i)] = velocity_sigma_m_s * velocity_sigma_m_s;
        }
        for i in 8..10 {
            covariance[(i, i)] = normal_rate_sigma_rad_s * normal_rate_sigma_rad_s;
        }
        for i in SEEN..DIM {
            covariance[(i, i)] = HELD_ACCELERATION_VAR;
        }
        Self {
            t_s,
            pose,
            velocity_m_s: Vector3::zeros(),
            acceleration_m_s2: Vector3::zeros(),
            normal_rate: Vector3::zeros(),
            covariance,
        }
    }

    /// The state moved by error coordinates `d` (in this state's basis).
    pub fn retract(&self, d: &StateVector) -> Self {
        let (u, v) = tangent_basis(&self.pose.normal);
        let n = Unit::new_normalize(self.pose.normal.into_inner() + u * d[3] + v * d[4]);
        let rate = self.normal_rate + u * d[8] + v * d[9];
        Self {
            t_s: self.t_s,
            pose: Pose {
                position_m: self.pose.position_m + Vector3::new(d[0], d[1], d[2]),
                normal: n,
            },
            velocity_m_s: self.velocity_m_s + Vector3::new(d[5], d[6], d[7]),
            acceleration_m_s2: self.acceleration_m_s2 + Vector3::new(d[10], d[11], d[12]),
            normal_rate: project(&rate, &n),
            covariance: self.covariance,
        }
    }

    /// Error coordinates of `other` relative to this state, in this state's
    /// basis (the inverse of [`Self::retract`]).
    pub fn difference(&self, other: &Self) -> StateVector {
        let n = self.pose.normal.into_inner();
        let (u, v) = tangent_basis(&n);
        let nb = other.pose.normal.into_inner();
        let w = nb / n.dot(&nb) - n;
        let dp = other.pose.position_m - self.pose.position_m;
        let dv = other.velocity_m_s - self.velocity_m_s;
        let dr = other.normal_rate - self.normal_rate;
        let da = other.acceleration_m_s2 - self.acceleration_m_s2;
        StateVector::from_column_slice(&[
            dp.x,
            dp.y,
            dp.z,
            w.dot(&u),
            w.dot(&v),
            dv.x,
            dv.y,
            dv.z,
            dr.dot(&u),
            dr.dot(&v),
            da.x,
            da.y,
            da.z,
        ])
    }

    /// The pose block of the covariance, `(x, y, z, a, b)`.
    pub fn pose_covariance(&self) -> SMatrix<f64, 5, 5> {
        self.covariance.fixed_view::<5, 5>(0, 0).into_owned()
    }

    /// `sqrt(tr)` of the position covariance, m.
    pub fn position_sigma_m(&self) -> f64 {
        (self.covariance[(0, 0)] + self.covariance[(1, 1)] + self.covariance[(2, 2)]).sqrt()
    }

    /// `sqrt(tr)` of the normal covariance, rad.
    pub fn angle_sigma_rad(&self) -> f64 {
        (self.covariance[(3, 3)] + self.covariance[(4, 4)]).sqrt()
    }

    /// The state at `t_s` by the motion model, with the transition matrix
    /// from this state's error coordinates to the prediction's.
    pub fn predict(&self, t_s: f64, noise: &ProcessNoise) -> (Self, StateMatrix) {
        let dt = t_s - self.t_s;
        let n0 = self.pose.normal.into_inner();
        // The normal turns along a great circle at a constant rate (as a
        // slerp does), its rate carried along: `normalize(n + ṅ·dt)` would
        // turn it by atan(ω·dt) and shrink the rate by 1/sqrt(1 + ω²dt²)
        // every step, a bias a quiet filter would average into its state.
        let w = self.normal_rate.norm();
        let (n1, rate1) = if w * dt.abs() > 1e-9 {
            let (sin, cos) = (w * dt).sin_cos();
            let m = self.normal_rate / w;
            (
                Unit::new_normalize(n0 * cos + m * sin),
                (m * cos - n0 * sin) * w,
            )
        } else {
            (
                Unit::new_normalize(n0 + self.normal_rate * dt),
                self.normal_rate,
            )
        };
        let mut f = StateMatrix::identity();
        for i in 3..5 {
            f[(i, i + 5)] = dt;
        }
        let mut q = StateMatrix::zeros();
        let (dt2, dt3) = (dt * dt / 2.0, dt * dt * dt / 3.0);
        for (i, qi) in [
            (0, noise.position_m2_per_s3),
            (1, noise.position_m2_per_s3),
            (2, noise.position_m2_per_s3),
            (3, noise.normal_rad2_per_s3),
            (4, noise.normal_rad2_per_s3),
        ] {
            let qi = qi * dt.signum();
            q[(i, i)] = qi * dt3;
            q[(i, i + 5)] = qi * dt2;
            q[(i + 5, i)] = qi * dt2;
            q[(i + 5, i + 5)] = qi * dt;
        }
        let (p, v, a) = (
            self.pose.position_m,
            self.velocity_m_s,
            self.acceleration_m_s2,
        );
        let (p1, v1, a1) = match noise.turn_jerk_m2_per_s5 {
            None => {
                // The acceleration is held at zero: its rows of F vanish
                // and its variance starts afresh.
                for i in 0..3 {
                    f[(i, i + 5)] = dt;
                    f[(i + SEEN, i + SEEN)] = 0.0;
                    q[(i + SEEN, i + SEEN)] = HELD_ACCELERATION_VAR;
                }
                (p + v * dt, v, Vector3::zeros())
            }
            Some(jerk) => {
                // `v̈ = −ω²v` on every axis, with ω from the acceleration
                // across the velocity: on a circle `ȧ = −ω²v` exactly, and
                // the model is linear in (p, v, a) for a given ω. Its
                // dependence on the state through ω moves a prediction by
                // `v·ω·dt³/6` per rad/s, micrometres here, and is left out
                // of F.
                let speed2 = v.norm_squared();
                let w2 = if speed2 > TURN_MIN_SPEED_M_S.powi(2) {
                    (a - v * (v.dot(&a) / speed2)).norm_squared() / speed2
                } else {
                    0.0
                };
                // One step turns by at most a radian: beyond that the
                // acceleration is a manoeuvre's, not a turn's.
                let w = w2.sqrt().min(1.0 / dt.abs().max(1e-9));
                let wt = w * dt;
                let (sin, cos) = wt.sin_cos();
                let (f1, f2, f3) = if wt.abs() > 1e-4 {
                    (sin / w, (1.0 - cos) / (w * w), -w * sin)
                } else {
                    (
                        dt - w * w * dt * dt * dt / 6.0,
                        dt2 - w * w * dt * dt * dt * dt / 24.0,
                        -w * w * dt,
                    )
                };
                for i in 0..3 {
                    f[(i, i + 5)] = f1;
                    f[(i, i + SEEN)] = f2;
                    f[(i + 5, i + 5)] = cos;
                    f[(i + 5, i + SEEN)] = f1;
                    f[(i + SEEN, i + 5)] = f3;
                    f[(i + SEEN, i + SEEN)] = cos;
                    // White jerk through a double integrator and one more.
                    let qj = jerk * dt.signum();
                    let t = dt;
                    let entries = [
                        (i, i, t.powi(5) / 20.0),
                        (i, i + 5, t.powi(4) / 8.0),
                        (i, i + SEEN, t.powi(3) / 6.0),
                        (i + 5, i + 5, t.powi(3) / 3.0),
                        (i + 5, i + SEEN, t * t / 2.0),
                        (i + SEEN, i + SEEN, t),
                    ];
                    for (r, c, x) in entries {
                        q[(r, c)] += qj * x;
                        if r != c {
                            q[(c, r)] += qj * x;
                        }
                    }
                }
                (p + v * f1 + a * f2, v * cos + a * f1, v * f3 + a * cos)
            }
        };
        let f = rotate_blocks(&basis_change(&n0, &n1)) * f;
        let state = Self {
            t_s,
            pose: Pose {
                position_m: p1,
                normal: n1,
            },
            velocity_m_s: v1,
            acceleration_m_s2: a1,
            normal_rate: project(&rate1, &n1),
            covariance: f * self.covariance * f.transpose() + q,
        };
        (state, f)
    }

    /// The state with `measurements` taken into account, each at its own
    /// time; `None` where the covariance broke down (never for a positive
    /// definite prior).
    pub fn update(
        &self,
        measurements: &[TimedObservation],
        moment_am2: f64,
        sigma_a_per_m: f64,
    ) -> Option<(Self, UpdateOutcome)> {
        const MAX_ITERATIONS: u32 = 4;
        // The sensors see the pose and its rates only: the update runs on
        // their marginal, and the acceleration follows through its
        // regression on them (unchanged where it is uncorrelated, as the
        // constant-velocity model holds it). The χ² and the determinant
        // ratio are the full state's, the acceleration's conditional
        // variance being untouched by the measurements.
        let seen_cov: SMatrix<f64, SEEN, SEEN> =
            self.covariance.fixed_view::<SEEN, SEEN>(0, 0).into_owned();
        let prior_chol = seen_cov.cholesky()?;
        let prior_log_det: f64 = prior_chol.l().diagonal().iter().map(|x| 2.0 * x.ln()).sum();
        let prior_info = prior_chol.inverse();
        let inv_sigma = sigma_a_per_m.recip();
        let n0 = self.pose.normal.into_inner();
        let (u0, v0) = tangent_basis(&n0);
        let mut d = SVector::<f64, SEEN>::zeros();
        let widen = |d: &SVector<f64, SEEN>| {
            let mut full = StateVector::zeros();
            full.fixed_rows_mut::<SEEN>(0).copy_from(d);
            full
        };
        let mut iterations = 0;
        loop {
            iterations += 1;
            let x = self.retract(&widen(&d));
            let n = x.pose.normal.into_inner();
            // Sums of JᵀJ·dtᵏ and Jᵀr·dtᵏ over the sensors: the rates enter
            // each sensor's predicted pose multiplied by its time offset.
            let mut s0 = SMatrix::<f64, 5, 5>::zeros();
            let mut s1 = SMatrix::<f64, 5, 5>::zeros();
            let mut s2 = SMatrix::<f64, 5, 5>::zeros();
            let mut g0 = SVector::<f64, 5>::zeros();
            let mut g1 = SVector::<f64, 5>::zeros();
            let mut cost = 0.0;
            for m in measurements {
                let dt = m.t_s - self.t_s;
                let nt = Unit::new_normalize(n + x.normal_rate * dt);
                let pose = Pose {
                    position_m: x.pose.position_m + x.velocity_m_s * dt,
                    normal: nt,
                };
                // The prior's tangent directions as they move the normal at
                // this sensor's time.
                let basis = (project(&u0, &nt), project(&v0, &nt));
                let (o, (u, v)) = (&m.observation, &basis);
                let (h, cols) = field_with_pose_columns(&o.position_m, &pose, moment_am2, u, v);
                let (r, j) = ModelField::terms(o, &h, &cols, inv_sigma);
                cost += r.norm_squared();
                let jtj = j.tr_mul(&j);
                let jtr = j.tr_mul(&r);
                s0 += jtj;
                s1 += jtj * dt;
                s2 += jtj * (dt * dt);
                g0 += jtr;
                g1 += jtr * dt;
            }
            let mut info = prior_info * 0.5;
            {
                let mut a = info.fixed_view_mut::<5, 5>(0, 0);
                a += s0;
            }
            {
                let mut a = info.fixed_view_mut::<5, 5>(0, 5);
                a += s1;
            }
            {
                let mut a = info.fixed_view_mut::<5, 5>(5, 0);
                a += s1;
            }
            {
                let mut a = info.fixed_view_mut::<5, 5>(5, 5);
                a += s2;
            }
            let mut grad = prior_info * d * 0.5;
            {
                let mut a = grad.fixed_rows_mut::<5>(0);
                a += g0;
            }
            {
                let mut a = grad.fixed_rows_mut::<5>(5);
                a += g1;
            }
            // `info` is half the Gauss-Newton Hessian of the objective.
            let chol = info.cholesky()?;
            let objective = 0.5 * d.dot(&(prior_info * d)) + cost;
            let step = -chol.solve(&grad);
            // The field is smooth on the scale of metres, so a step of a few
            // millimetres from the linearisation point lands where a second
            // linearisation would (the plain EKF); larger steps, as after a
            // search or a change of motion, are iterated.
            let small =
                step.fixed_rows::<3>(0).norm() < 5e-3 && step.fixed_rows::<2>(3).norm() < 5e-3;
            if small || iterations >= MAX_ITERATIONS {
                let dof = 5.0 * measurements.len() as f64;
                // The objective is quadratic to this step: its minimum is
                // `objective + gradᵀ·step`.
                let chi2 = 2.0 * (objective + grad.dot(&step)).max(0.0);
                d += step;
                // Half the Hessian is the information in the prior's basis.
                let seen_post = chol.inverse() * 0.5;
                let mut full_d = widen(&d);
                let mut cov = StateMatrix::zeros();
                cov.fixed_view_mut::<SEEN, SEEN>(0, 0).copy_from(&seen_post);
                let cross = self.covariance.fixed_view::<SEEN, 3>(0, SEEN).into_owned();
                let acc_cov = self.covariance.fixed_view::<3, 3>(SEEN, SEEN).into_owned();
                if cross.iter().all(|c| *c == 0.0) {
                    cov.fixed_view_mut::<3, 3>(SEEN, SEEN).copy_from(&acc_cov);
                } else {
                    // `a = K·x + e`, e independent of x and of the sensors.
                    let k = prior_chol.solve(&cross).transpose();
                    let da = k * d;
                    full_d.fixed_rows_mut::<3>(SEEN).copy_from(&da);
                    let kp = k * seen_post;
                    let acc = acc_cov - k * cross + kp * k.transpose();
                    cov.fixed_view_mut::<3, 3>(SEEN, SEEN).copy_from(&acc);
                    cov.fixed_view_mut::<3, SEEN>(SEEN, 0).copy_from(&kp);
                    cov.fixed_view_mut::<SEEN, 3>(0, SEEN)
                        .copy_from(&kp.transpose());
                }
                let mut post = self.retract(&full_d);
                post.covariance = rotate_covariance(&cov, &basis_change(&n0, &post.pose.normal));
                post.covariance = (post.covariance + post.covariance.transpose()) * 0.5;
                // The posterior information is twice `info`.
                let info_log_det: f64 = chol
                    .l()
                    .diagonal()
                    .iter()
                    .map(|x| 2.0 * x.ln())
                    .sum::<f64>()
                    + SEEN as f64 * std::f64::consts::LN_2;
                return Some((
                    post,
                    UpdateOutcome {
                        chi2,
                        dof,
                        p_value: if dof > 0.0 {
                            chi2::survival(chi2, dof)
                        } else {
                            f64::NAN
                        },
                        sensors: measurements.len(),
                        iterations,
                        log_det_ratio: prior_log_det + info_log_det,
                    },
                ));
            }
            d += step;
        }
    }
}
