//! The field the sensors see in a real room (room.md, beyond model.md's
//! eq. 1): a TX loop of finite size, sensor coils of finite size whose
//! centres are not the sensor's position, and conducting half-spaces (floor,
//! ceiling) as quasi-static complex images (Bannister, Radio Science 21,
//! 1986). With every effect off it is the point dipole of eq. (1) exactly,
//! computed by the same function as before ([`crate::dipole::field`]).
//!
//! # How the finite sizes are computed
//! The mean of a harmonic function over a disc of radius `b` is
//! `Σ_j (b²/4)^j / (j!(j+1)!) · Δ₂^j f(centre)`, Δ₂ the Laplacian in the
//! disc's plane, which for a field harmonic in 3-D is `−∂²` along the disc's
//! normal. Those are the even moments of the semicircle distribution of
//! radius `b` placed on the *imaginary* axis along the normal, so the disc
//! mean equals a Gauss-Chebyshev (second kind) sum of the field at a few
//! complex points `centre + j·s_k·normal`. A receiving coil's flux mean is
//! such a disc mean (room.md effect 2), and a loop TX's field is, outside its
//! disc, the field of a uniform dipole sheet: a disc mean over the source
//! position (effect 1). Both become weighted sums of eq. (1) at complex
//! distances (`r² = r·r`, no conjugate), the same arithmetic the images
//! need, with the analytic Jacobian of eq. (1) carried through. A rule of
//! `n` nodes is exact to degree `2n − 1`; the tests hold it against the
//! complete-elliptic-integral field of a loop, a dipole-sheet quadrature and
//! a Gauss-Legendre × midpoint disc quadrature.

use crate::{CVector3, Complex64, MU0, Pose};
use nalgebra::{Rotation3, Vector3};
use std::f64::consts::PI;
use std::sync::OnceLock;
pub use vocab::Side;
use vocab::{CoilModelKey, TxModelKey};

/// The TX as the field model sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TxModel {
    /// model.md's point dipole, eq. (1).
    Dipole,
    /// A circular loop of this radius (all turns at it), centred at the pose.
    Loop { radius_m: f64 },
}

impl TxModel {
    /// The TX a file's `[tx] model` names, its coil of `radius_m`: the one
    /// reading of the key, for rig.toml and the scenario alike.
    pub fn from_key(model: TxModelKey, radius_m: f64) -> Self {
        match model {
            TxModelKey::Dipole => Self::Dipole,
            TxModelKey::Loop => Self::Loop { radius_m },
        }
    }

    /// The loop's radius; `None` for the point dipole.
    fn radius_m(self) -> Option<f64> {
        match self {
            Self::Dipole => None,
            Self::Loop { radius_m } => Some(radius_m),
        }
    }
}

/// The sensor coils as the field model sees them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CoilModel {
    /// The field at the coil's centre.
    Point,
    /// The mean of `H·axis` over a disc of this radius (the flux).
    Loop { radius_m: f64 },
}

impl CoilModel {
    /// The coils a file's `[node] coil_model` names, of `radius_m`.
    pub fn from_key(model: CoilModelKey, radius_m: f64) -> Self {
        match model {
            CoilModelKey::Point => Self::Point,
            CoilModelKey::Loop => Self::Loop { radius_m },
        }
    }

    /// The disc's radius; `None` for the point.
    fn radius_m(self) -> Option<f64> {
        match self {
            Self::Point => None,
            Self::Loop { radius_m } => Some(radius_m),
        }
    }
}

/// A conducting half-space: the plane `z = plane_z_m`, the side it fills,
/// and its complex depth `p = 1/sqrt(jωμ0σ)` (Re p > 0); `p = 0` is a
/// perfect mirror.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conductor {
    pub plane_z_m: f64,
    pub side: Side,
    pub p_m: Complex64,
}

impl Conductor {
    /// A half-space of conductivity `sigma_s_per_m` at `frequency_hz`.
    pub fn from_conductivity(
        plane_z_m: f64,
        side: Side,
        sigma_s_per_m: f64,
        frequency_hz: f64,
    ) -> Self {
        Self {
            plane_z_m,
            side,
            p_m: complex_depth(sigma_s_per_m, frequency_hz),
        }
    }

    /// `+1` for a half-space above the plane, `−1` below: the direction in
    /// which the image moves a further `2p`.
    fn sign(&self) -> f64 {
        match self.side {
            Side::Below => -1.0,
            Side::Above => 1.0,
        }
    }

    /// The mirror `(x, y, z) → (x, y, 2z₀ − z)` moved `2p` further away.
    fn image_of(&self, s: &CVector3) -> CVector3 {
        let z = Complex64::new(2.0 * self.plane_z_m, 0.0) - s.z + self.p_m * (2.0 * self.sign());
        CVector3::new(s.x, s.y, z)
    }
}

/// `p = 1/sqrt(jωμ0σ)`, the principal root (Re p > 0): `2p = δ(1 − j)`.
pub fn complex_depth(sigma_s_per_m: f64, frequency_hz: f64) -> Complex64 {
    let omega = 2.0 * PI * frequency_hz;
    (Complex64::new(0.0, omega * MU0 * sigma_s_per_m))
        .sqrt()
        .inv()
}

/// The room's part of the forward model: what it is made of, not where the
/// sensors are.
#[derive(Debug, Clone, PartialEq)]
pub struct RoomModel {
    pub tx: TxModel,
    pub coil: CoilModel,
    pub conductors: Vec<Conductor>,
    /// Nodes of the semicircle rule over the TX's disc and each coil's disc.
    pub quadrature: Quadrature,
}

/// Node counts of the disc rules (see the module doc); the defaults are
/// exact to about 1e-9 relative at a metre in the office, well inside
/// room.md's 1e-7.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Quadrature {
    pub tx_nodes: usize,
    pub coil_nodes: usize,
    /// The same for the conductors' images, which lie farther away.
    pub image_tx_nodes: usize,
    pub image_coil_nodes: usize,
}

impl Default for Quadrature {
    fn default() -> Self {
        Self {
            tx_nodes: 4,
            coil_nodes: 5,
            image_tx_nodes: 4,
            image_coil_nodes: 5,
        }
    }
}

impl Default for RoomModel {
    fn default() -> Self {
        Self::point_dipole()
    }
}

/// Where one sensor's coils are: the sensor's position and rotation `R_nb`
/// and each coil's centre in the body frame relative to the position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorGeometry {
    pub position_m: Vector3<f64>,
    pub rotation: Rotation3<f64>,
    pub coil_offsets_m: [Vector3<f64>; 3],
}

impl SensorGeometry {
    /// A sensor whose three coils are centred at its position.
    pub fn concentric(position_m: Vector3<f64>, rotation: Rotation3<f64>) -> Self {
        Self {
            position_m,
            rotation,
            coil_offsets_m: [Vector3::zeros(); 3],
        }
    }

    fn concentric_coils(&self) -> bool {
        self.coil_offsets_m.iter().all(|o| *o == Vector3::zeros())
    }
}

/// The field a sensor sees and its derivatives in the pose's local
/// coordinates `(x, y, z, a, b)` (the normal moved along `u` and `v`).
pub type FieldColumns = (CVector3, [CVector3; 5]);

/// Semicircle (Gauss-Chebyshev, second kind) nodes and weights of radius
/// `radius`: `s_k = radius·cos(kπ/(n+1))`, `w_k = 2/(n+1)·sin²(kπ/(n+1))`.
pub fn semicircle_rule(n: usize, radius: f64) -> Vec<(f64, f64)> {
    let n = n.max(1);
    let d = (n + 1) as f64;
    (1..=n)
        .map(|k| {
            let t = k as f64 * PI / d;
            // cos(π/2) is not exactly 0 in floating point; keep the centre node exact.
            let s = if 2 * k == n + 1 {
                0.0
            } else {
                radius * t.cos()
            };
            (s, 2.0 / d * t.sin().powi(2))
        })
        .collect()
}

/// The most nodes a disc rule takes (more are not used): ten already
/// reproduce a loop's field to rounding at a metre.
pub const MAX_NODES: usize = 32;

/// The semicircle rule of radius 1 with `n` nodes (1 to [`MAX_NODES`]),
/// computed once: the rules are used on every evaluation.
fn unit_rule(n: usize) -> &'static [(f64, f64)] {
    static RULES: OnceLock<Vec<Vec<(f64, f64)>>> = OnceLock::new();
    let rules = RULES.get_or_init(|| (1..=MAX_NODES).map(|n| semicircle_rule(n, 1.0)).collect());
    &rules[n.clamp(1, MAX_NODES) - 1]
}

/// A disc rule: its radius (zero for a point) and its node count.
#[derive(Debug, Clone, Copy)]
struct DiscRule {
    radius: f64,
    nodes: usize,
}

impl DiscRule {
    /// `nodes` over a disc of `radius_m`; a point (`None`) is its one node,
    /// whatever `nodes` says.
    fn of(radius_m: Option<f64>, nodes: usize) -> Self {
        match radius_m {
            None => Self {
                radius: 0.0,
                nodes: 1,
            },
            Some(radius) => Self { radius, nodes },
        }
    }
}

/// Rules up to this many nodes have their pair tables made once.
const TABLED_NODES: usize = 8;

/// The node pairs of a TX rule of `nt` and a coil rule of `ns` nodes at
/// radius 1, `[t, s, w]`, in one flat list (one loop without inner exits,
/// whose iterations the processor overlaps); `halved`: only the first half,
/// each doubled but the middle one (see [`node_sums`]).
fn make_pairs(nt: usize, ns: usize, halved: bool) -> Vec<[f64; 3]> {
    let all: Vec<[f64; 3]> = unit_rule(nt)
        .iter()
        .flat_map(|&(t, wt)| unit_rule(ns).iter().map(move |&(s, ws)| [t, s, wt * ws]))
        .collect();
    if !halved {
        return all;
    }
    let n = all.len();
    all[..n.div_ceil(2)]
        .iter()
        .enumerate()
        .map(|(l, &[t, s, w])| [t, s, if 2 * l + 1 == n { w } else { 2.0 * w }])
        .collect()
}

/// `f` of the pair table of [`make_pairs`].
#[inline(always)]
fn with_pairs<R>(nt: usize, ns: usize, halved: bool, f: impl FnOnce(&[[f64; 3]]) -> R) -> R {
    static TABLES: OnceLock<Vec<Vec<[f64; 3]>>> = OnceLock::new();
    let (nt, ns) = (nt.clamp(1, MAX_NODES), ns.clamp(1, MAX_NODES));
    if nt > TABLED_NODES || ns > TABLED_NODES {
        return f(&make_pairs(nt, ns, halved));
    }
    let tables = TABLES.get_or_init(|| {
        (1..=TABLED_NODES)
            .flat_map(|nt| {
                (1..=TABLED_NODES).flat_map(move |ns| [false, true].map(|h| make_pairs(nt, ns, h)))
            })
            .collect()
    });
    f(&tables[((nt - 1) * TABLED_NODES + ns - 1) * 2 + usize::from(halved)])
}

/// `j·z`.
#[inline(always)]
fn jmul(z: Complex64) -> Complex64 {
    Complex64::new(-z.im, z.re)
}

#[inline(always)]
fn dot_cr(a: &[Complex64; 3], b: &[f64; 3]) -> Complex64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// One coil's sums over one source's nodes and its own (see
/// [`node_sums`]): the field along the coil's axis, and the coefficients
/// of its gradients on the coil's axis `â`, the source's axis `n_s` and the
/// offset `d`.
#[derive(Debug, Clone, Copy, Default)]
struct NodeSums {
    field: Complex64,
    /// `Σ w·∂f/∂r` as `pos[0]·â + pos[1]·n_s + pos[2]·d`.
    pos: [Complex64; 3],
    /// `Σ w·(μ·∂f/∂m − j t·∂f/∂r)`, the same way.
    nrm: [Complex64; 3],
}

/// The disc means of `f = H·â` (eq. 1 at complex distances) over a source's
/// nodes `P = P₀ + j t n_s` and a coil's nodes `Q = C + j s â`, with the
/// moment `μ·n_s`, for `d = C − P₀` (complex for an image).
///
/// Every node pair's distance is `r = d + j(s â − t n_s)`, so `r·r`, `r·â`
/// and `r·m` follow from the four dot products of `d`, `â` and `n_s`, and
/// every gradient is a combination of those three vectors: the sums are
/// scalar, a third of the work of forming each `r` and each gradient as
/// vectors. With `α = 3c(r·m)/r⁵`, `β = 3c(r·â)/r⁵`,
/// `γ = c(3 â·m/r⁵ − 15(r·â)(r·m)/r⁷)`: `∂f/∂r = α â + β m + γ r` and
/// `∂f/∂m = β r − c â/r³`.
#[inline(always)]
fn node_sums<const COLUMNS: bool>(
    d: &[Complex64; 3],
    axis: &[f64; 3],
    n_s: &[f64; 3],
    moment: f64,
    tx: DiscRule,
    coil: DiscRule,
    real_d: bool,
) -> NodeSums {
    let c = 1.0 / (4.0 * PI);
    let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    let da = dot_cr(d, axis);
    let dn = dot_cr(d, n_s);
    let an = axis[0] * n_s[0] + axis[1] * n_s[1] + axis[2] * n_s[2];
    let mu = moment;
    let mut out = NodeSums::default();
    // Both rules are symmetric (`s_k = −s_{n+1−k}`, equal weights), so with
    // a real `d` the pair `(−s, −t)` sees the conjugate distance of
    // `(s, t)` and, `f` being real on real arguments, every conjugate term:
    // half the pairs, doubled, and the real part.
    let r2_of =
        |t: f64, s: f64| dd - (s * s + t * t - 2.0 * s * t * an) + jmul((da * s - dn * t) * 2.0);
    with_pairs(tx.nodes, coil.nodes, real_d, |pairs| {
        // The roots first, in a loop of their own: short and independent,
        // its iterations overlap, where in the long loop below each
        // waited for its two roots and its division.
        const CHUNK: usize = 32;
        let mut inv = [Complex64::new(0.0, 0.0); CHUNK];
        for chunk in pairs.chunks(CHUNK) {
            for (x, &[tu, su, _]) in inv.iter_mut().zip(chunk) {
                *x = inv_principal_sqrt(r2_of(tx.radius * tu, coil.radius * su));
            }
            for (&r_inv, &[tu, su, w]) in inv.iter().zip(chunk) {
                let t = tx.radius * tu;
                let s = coil.radius * su;
                let r_inv2 = r_inv * r_inv;
                let r3 = r_inv2 * r_inv;
                let r5 = r3 * r_inv2;
                let ra = Complex64::new(da.re, da.im + (s - t * an));
                let rm = Complex64::new(mu * dn.re, mu * (dn.im + s * an - t));
                let beta = ra * r5 * (3.0 * c);
                let cr3 = r3 * c;
                out.field += (beta * rm - cr3 * (mu * an)) * w;
                if COLUMNS {
                    let alpha = rm * r5 * (3.0 * c);
                    let gamma = (r5 * (3.0 * mu * an) - ra * rm * r5 * r_inv2 * 15.0) * c;
                    let mu_beta = beta * mu;
                    out.pos[0] += (alpha + jmul(gamma * s)) * w;
                    out.pos[1] += (mu_beta - jmul(gamma * t)) * w;
                    out.pos[2] += gamma * w;
                    out.nrm[0] +=
                        (jmul(mu_beta * s) - cr3 * mu - jmul(alpha * t) + gamma * (s * t)) * w;
                    out.nrm[1] += (jmul(mu_beta * (-2.0 * t)) - gamma * (t * t)) * w;
                    out.nrm[2] += (mu_beta - jmul(gamma * t)) * w;
                }
            }
        }
    });
    if real_d {
        fn re(z: Complex64) -> Complex64 {
            Complex64::new(z.re, 0.0)
        }
        out.field = re(out.field);
        out.pos = out.pos.map(re);
        out.nrm = out.nrm.map(re);
    }
    out
}

/// One source of a coil's sum: the offset `d` from its centre to the coil's
/// (complex for an image), its axis, the mirror it went through (`−1` on z
/// for an image) and its rules.
#[derive(Debug, Clone, Copy)]
struct SourceTerm {
    d: [Complex64; 3],
    n_s: [f64; 3],
    mirror_z: f64,
    tx: DiscRule,
    coil: DiscRule,
    /// `d` is real (the TX itself, not an image).
    real_d: bool,
}

impl RoomModel {
    /// model.md's room: a point-dipole TX, point coils, free space.
    pub fn point_dipole() -> Self {
        Self {
            tx: TxModel::Dipole,
            coil: CoilModel::Point,
            conductors: Vec::new(),
            quadrature: Quadrature::default(),
        }
    }

    /// Whether this is model.md's point dipole for a sensor of `geometry`
    /// (then every function here returns eq. (1) exactly).
    pub fn is_point_dipole_for(&self, geometry: &SensorGeometry) -> bool {
        self.tx == TxModel::Dipole
            && self.coil == CoilModel::Point
            && self.conductors.is_empty()
            && geometry.concentric_coils()
    }

    /// Whether this model is model.md's point dipole for every sensor
    /// whose coils are concentric.
    pub fn is_free_space_dipole(&self) -> bool {
        self.tx == TxModel::Dipole && self.coil == CoilModel::Point && self.conductors.is_empty()
    }

    fn tx_rule(&self, nodes: usize) -> DiscRule {
        DiscRule::of(self.tx.radius_m(), nodes)
    }

    fn coil_rule(&self, nodes: usize) -> DiscRule {
        DiscRule::of(self.coil.radius_m(), nodes)
    }

    /// Calls `each` with every source a coil centred at `centre` sums over:
    /// the TX by `rule`'s first pair of counts, its image in every
    /// conductor by the second.
    #[inline(always)]
    fn for_each_source(
        &self,
        rule: Quadrature,
        pose: &Pose,
        centre: &Vector3<f64>,
        mut each: impl FnMut(&SourceTerm),
    ) {
        let x = pose.position_m;
        let n = pose.normal.into_inner();
        let re = |v: f64| Complex64::new(v, 0.0);
        each(&SourceTerm {
            d: std::array::from_fn(|k| re(centre[k] - x[k])),
            n_s: [n.x, n.y, n.z],
            mirror_z: 1.0,
            tx: self.tx_rule(rule.tx_nodes),
            coil: self.coil_rule(rule.coil_nodes),
            real_d: true,
        });
        if self.conductors.is_empty() {
            return;
        }
        let (tx, coil) = (
            self.tx_rule(rule.image_tx_nodes),
            self.coil_rule(rule.image_coil_nodes),
        );
        for cond in &self.conductors {
            // The mirror `(x, y, z) → (x, y, 2z₀ − z)` moved `2p` further.
            let z =
                Complex64::new(2.0 * cond.plane_z_m - x.z, 0.0) + cond.p_m * (2.0 * cond.sign());
            each(&SourceTerm {
                d: [re(centre.x - x.x), re(centre.y - x.y), re(centre.z) - z],
                n_s: [n.x, n.y, -n.z],
                mirror_z: -1.0,
                tx,
                coil,
                real_d: false,
            });
        }
    }

    /// The smallest disc rules (at most [`Self::quadrature`]'s) whose error
    /// at this sensor stays below a hundredth of `noise_a_per_m`, the σ of
    /// its field estimate: what a fit needs, where the lab needs every
    /// digit.
    ///
    /// An `n`-node rule over a disc of radius `b` seen from `r` leaves the
    /// disc expansion's terms from `(b/r)^{2n}` on; relative to the field
    /// their sum measured against a 10-node rule from 0.7 m to 5 m stays
    /// below `1.5·(b/r)^{2n}`, and ten times that is taken. The field is
    /// at most `2m/(4πr³)` from the TX and as much from each image, with `r`
    /// the distance from the source (the TX, or the nearest image for the
    /// images' rule) to the nearest coil centre less the TX's radius; closer
    /// than four radii the full rule is kept.
    pub fn rule_for_noise(
        &self,
        geometry: &SensorGeometry,
        pose: &Pose,
        moment_am2: f64,
        noise_a_per_m: f64,
    ) -> Quadrature {
        let full = self.quadrature;
        let tx_radius = self.tx.radius_m().unwrap_or(0.0);
        let coil_radius = self.coil.radius_m().unwrap_or(0.0);
        let offset = geometry
            .coil_offsets_m
            .iter()
            .map(|o| o.norm())
            .fold(0.0, f64::max);
        // An image's complex distance is at least its real part's, so the
        // real image position bounds its field and its rule's error.
        let tx = pose.position_m.map(|x| Complex64::new(x, 0.0));
        let direct = (geometry.position_m - pose.position_m).norm();
        let image = self
            .conductors
            .iter()
            .map(|c| (geometry.position_m - c.image_of(&tx).map(|z| z.re)).norm())
            .fold(f64::INFINITY, f64::min);
        // Half the hundredth of σ to the TX, half to all images together.
        let rule = |distance: f64, sources: f64, most: (usize, usize)| {
            let r = distance - offset - tx_radius;
            // Also where either figure is NaN.
            let far = r > 4.0 * tx_radius.max(coil_radius) && noise_a_per_m > 0.0;
            if !far {
                return most;
            }
            let field = sources * 2.0 * moment_am2.abs() / (4.0 * PI * r.powi(3));
            let allowed = 0.005 * noise_a_per_m / field;
            let nodes = |radius: f64, most: usize| {
                let x = (radius / r).powi(2);
                (1..most)
                    .find(|&n| 15.0 * x.powi(n as i32) <= allowed)
                    .unwrap_or(most)
            };
            (nodes(tx_radius, most.0), nodes(coil_radius, most.1))
        };
        let (tx_nodes, coil_nodes) = rule(direct, 1.0, (full.tx_nodes, full.coil_nodes));
        let (image_tx_nodes, image_coil_nodes) = if self.conductors.is_empty() {
            (full.image_tx_nodes, full.image_coil_nodes)
        } else {
            rule(
                image,
                self.conductors.len() as f64,
                (full.image_tx_nodes, full.image_coil_nodes),
            )
        };
        Quadrature {
            tx_nodes,
            coil_nodes,
            image_tx_nodes,
            image_coil_nodes,
        }
    }

    /// The field estimate a sensor of `geometry` sees, in the navigation
    /// frame: `R_nb·u` with `u_i` the mean of `H·(R_nb e_i)` over coil i
    /// (room.md, effect 2), so that `G·V_RX = (that + w)·e^{jα}`.
    pub fn sensor_field(
        &self,
        geometry: &SensorGeometry,
        pose: &Pose,
        moment_am2: f64,
    ) -> CVector3 {
        self.sensor_field_by(self.quadrature, geometry, pose, moment_am2)
    }

    /// [`Self::sensor_field`] with the disc rules `rule`.
    pub fn sensor_field_by(
        &self,
        rule: Quadrature,
        geometry: &SensorGeometry,
        pose: &Pose,
        moment_am2: f64,
    ) -> CVector3 {
        if self.is_point_dipole_for(geometry) {
            return crate::dipole::field(&geometry.position_m, pose, moment_am2)
                .map(|x| Complex64::new(x, 0.0));
        }
        let r_nb = geometry.rotation.matrix();
        let mut u = CVector3::zeros();
        for (i, ui) in u.iter_mut().enumerate() {
            let axis = [r_nb[(0, i)], r_nb[(1, i)], r_nb[(2, i)]];
            let centre = geometry.position_m + r_nb * geometry.coil_offsets_m[i];
            self.for_each_source(rule, pose, &centre, |src| {
                *ui += node_sums::<false>(
                    &src.d, &axis, &src.n_s, moment_am2, src.tx, src.coil, src.real_d,
                )
                .field;
            });
        }
        r_nb.map(|x| Complex64::new(x, 0.0)) * u
    }

    /// [`Self::sensor_field`] and its derivatives with respect to the pose in
    /// the local coordinates `(x, y, z, a, b)` with the normal moved along
    /// `u` and `v` (the solver's and the bound's coordinates).
    pub fn sensor_field_with_pose_columns(
        &self,
        geometry: &SensorGeometry,
        pose: &Pose,
        moment_am2: f64,
        u_dir: &Vector3<f64>,
        v_dir: &Vector3<f64>,
    ) -> FieldColumns {
        self.sensor_field_with_pose_columns_by(
            self.quadrature,
            geometry,
            pose,
            moment_am2,
            u_dir,
            v_dir,
        )
    }

    /// [`Self::sensor_field_with_pose_columns`] with the disc rules `rule`.
    pub fn sensor_field_with_pose_columns_by(
        &self,
        rule: Quadrature,
        geometry: &SensorGeometry,
        pose: &Pose,
        moment_am2: f64,
        u_dir: &Vector3<f64>,
        v_dir: &Vector3<f64>,
    ) -> FieldColumns {
        let to_c = |x: Vector3<f64>| x.map(|r| Complex64::new(r, 0.0));
        if self.is_point_dipole_for(geometry) {
            let (h, cols) = crate::dipole::field_with_pose_columns(
                &geometry.position_m,
                pose,
                moment_am2,
                u_dir,
                v_dir,
            );
            return (to_c(h), cols.map(to_c));
        }
        let r_nb = geometry.rotation.matrix();
        let mut u = CVector3::zeros();
        // Per coil: ∂u_i/∂r_D and ∂u_i/∂n (the normal as a free vector).
        let mut d_pos = [CVector3::zeros(); 3];
        let mut d_nrm = [CVector3::zeros(); 3];
        for i in 0..3 {
            let axis = [r_nb[(0, i)], r_nb[(1, i)], r_nb[(2, i)]];
            let centre = geometry.position_m + r_nb * geometry.coil_offsets_m[i];
            self.for_each_source(rule, pose, &centre, |src| {
                let sums = node_sums::<true>(
                    &src.d, &axis, &src.n_s, moment_am2, src.tx, src.coil, src.real_d,
                );
                u[i] += sums.field;
                // The source sits at M·r_D + …, so ∂r/∂r_D = −M; its moment
                // is μ·M·n and its nodes sit at … + j t M n: both turn by M.
                let along = |k: [Complex64; 3], j: usize| {
                    let v = k[0] * axis[j] + k[1] * src.n_s[j] + k[2] * src.d[j];
                    if j == 2 { v * src.mirror_z } else { v }
                };
                for j in 0..3 {
                    d_pos[i][j] -= along(sums.pos, j);
                    d_nrm[i][j] += along(sums.nrm, j);
                }
            });
        }
        let r_nb_c = r_nb.map(|x| Complex64::new(x, 0.0));
        let col = |f: &dyn Fn(usize) -> Complex64| r_nb_c * CVector3::new(f(0), f(1), f(2));
        let (uc, vc) = (to_c(*u_dir), to_c(*v_dir));
        let cols = [
            col(&|i| d_pos[i].x),
            col(&|i| d_pos[i].y),
            col(&|i| d_pos[i].z),
            col(&|i| d_nrm[i].dot(&uc)),
            col(&|i| d_nrm[i].dot(&vc)),
        ];
        (r_nb_c * u, cols)
    }
}

/// The principal square root (`Re ≥ 0`, the cut along the negative real
/// axis), algebraically: two real roots where the polar form takes an
/// `atan2`, a `hypot` and a `sincos`, which were a fifth of a room fit.
#[inline]
pub fn principal_sqrt(z: Complex64) -> Complex64 {
    let (a, b) = (z.re, z.im);
    if b == 0.0 && a >= 0.0 {
        return Complex64::new(a.sqrt(), b);
    }
    let t = (0.5 * ((a * a + b * b).sqrt() + a.abs())).sqrt();
    if a >= 0.0 {
        Complex64::new(t, b / (2.0 * t))
    } else {
        Complex64::new(b.abs() / (2.0 * t), t.copysign(b))
    }
}

/// `1/√z` with [`principal_sqrt`]'s root, by two real roots and one
/// division: with `m = |z|` and `t` the root's larger part, `1/(t·m)` gives
/// both `1/t` (for the smaller part) and `1/m` (for the inverse).
#[inline]
pub fn inv_principal_sqrt(z: Complex64) -> Complex64 {
    let (a, b) = (z.re, z.im);
    let m = (a * a + b * b).sqrt();
    let t = (0.5 * (m + a.abs())).sqrt();
    let q = (t * m).recip();
    let small = 0.5 * b * m * q;
    let (re, im) = if a >= 0.0 {
        (t, small)
    } else {
        (small.abs(), t.copysign(b))
    };
    // conj(√z)/|z|
    Complex64::new(re, -im) * (t * q)
}

/// The complete elliptic integrals `K(m)` and `E(m)` of parameter `m = k²`
/// (0 ≤ m < 1), by the arithmetic-geometric mean.
pub fn elliptic_ke(m: f64) -> (f64, f64) {
    let mut a = 1.0;
    let mut b = (1.0 - m).sqrt();
    let mut c2_sum = 0.5 * m;
    let mut pow2 = 0.5;
    for _ in 0..40 {
        let c = 0.5 * (a - b);
        let next_b = (a * b).sqrt();
        a = 0.5 * (a + b);
        b = next_b;
        pow2 *= 2.0;
        c2_sum += pow2 * c * c;
        if c.abs() < 1e-17 * a {
            break;
        }
    }
    let k = PI / (2.0 * a);
    (k, k * (1.0 - c2_sum))
}

/// The exact field, A/m, of a circular loop of `radius_m` carrying `ampere_turns`
/// (I·N), centred at `centre_m` with unit normal `normal`, at a real point:
/// the complete-elliptic-integral form (room.md, effect 1).
pub fn loop_field(
    point_m: &Vector3<f64>,
    centre_m: &Vector3<f64>,
    normal: &Vector3<f64>,
    radius_m: f64,
    ampere_turns: f64,
) -> Vector3<f64> {
    let d = point_m - centre_m;
    let z = d.dot(normal);
    let radial = d - normal * z;
    let rho = radial.norm();
    let a = radius_m;
    let sum2 = (a + rho).powi(2) + z * z;
    let diff2 = (a - rho).powi(2) + z * z;
    let (k, e) = elliptic_ke((4.0 * a * rho / sum2).min(1.0 - 1e-16));
    let pre = ampere_turns / (2.0 * PI * sum2.sqrt());
    let hz = pre * (k + (a * a - rho * rho - z * z) / diff2 * e);
    let mut h = normal * hz;
    if rho > 1e-12 * a {
        let h_rho = pre * z / rho * (-k + (a * a + rho * rho + z * z) / diff2 * e);
        h += radial / rho * h_rho;
    }
    h
}

#[cfg(test)]
mod tests;
