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

/// The TX as the field model sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TxModel {
    /// model.md's point dipole, eq. (1).
    Dipole,
    /// A circular loop of this radius (all turns at it), centred at the pose.
    Loop { radius_m: f64 },
}

/// The sensor coils as the field model sees them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CoilModel {
    /// The field at the coil's centre.
    Point,
    /// The mean of `H·axis` over a disc of this radius (the flux).
    Loop { radius_m: f64 },
}

/// Which side of its plane a conducting half-space fills.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Below,
    Above,
}

impl Side {
    /// `"below"` or `"above"`, as the files write it.
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Below => "below",
            Side::Above => "above",
        }
    }

    /// The inverse of [`Side::as_str`].
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "below" => Some(Side::Below),
            "above" => Some(Side::Above),
            _ => None,
        }
    }

    /// `+1` for a half-space above the plane, `−1` below: the direction in
    /// which the image moves a further `2p`.
    fn sign(self) -> f64 {
        match self {
            Side::Below => -1.0,
            Side::Above => 1.0,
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

    /// The mirror `(x, y, z) → (x, y, 2z₀ − z)` moved `2p` further away.
    fn image_of(&self, s: &CVector3) -> CVector3 {
        let z =
            Complex64::new(2.0 * self.plane_z_m, 0.0) - s.z + self.p_m * (2.0 * self.side.sign());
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

/// Sources and the coil nodes each of them is summed over.
type SourceGroup = (Vec<Source>, Vec<(f64, f64)>);

/// One source of the sum: a dipole at a complex position with a real moment
/// vector, and how the position and moment move with the pose.
#[derive(Debug, Clone, Copy)]
struct Source {
    position: CVector3,
    moment: Vector3<f64>,
    moment_am2: f64,
    weight: f64,
    /// The node's offset along the TX axis (j·t·n), before the mirror.
    t: f64,
    /// `−1` on z for an image (the mirror), else `+1`.
    mirror_z: f64,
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

    /// The TX's sources with `tx_nodes` nodes over its disc: the TX itself,
    /// or (`images`) its image in every conductor.
    fn sources(&self, pose: &Pose, moment_am2: f64, tx_nodes: usize, images: bool) -> Vec<Source> {
        let n = pose.normal.into_inner();
        let tx_nodes = match self.tx {
            TxModel::Dipole => vec![(0.0, 1.0)],
            TxModel::Loop { radius_m } => semicircle_rule(tx_nodes, radius_m),
        };
        let mut out = Vec::with_capacity(tx_nodes.len() * self.conductors.len().max(1));
        for &(t, w) in &tx_nodes {
            let position = pose.position_m.map(|x| Complex64::new(x, 0.0))
                + n.map(|x| Complex64::new(0.0, t * x));
            if !images {
                out.push(Source {
                    position,
                    moment: n * moment_am2,
                    moment_am2,
                    weight: w,
                    t,
                    mirror_z: 1.0,
                });
                continue;
            }
            for c in &self.conductors {
                out.push(Source {
                    position: c.image_of(&position),
                    moment: Vector3::new(n.x, n.y, -n.z) * moment_am2,
                    moment_am2,
                    weight: w,
                    t,
                    mirror_z: -1.0,
                });
            }
        }
        out
    }

    fn coil_nodes(&self, nodes: usize) -> Vec<(f64, f64)> {
        match self.coil {
            CoilModel::Point => vec![(0.0, 1.0)],
            CoilModel::Loop { radius_m } => semicircle_rule(nodes, radius_m),
        }
    }

    /// The sources with the coil nodes each is summed over: the TX by
    /// `rule`'s first pair of counts, the images by its second.
    fn groups(&self, pose: &Pose, moment_am2: f64, rule: Quadrature) -> [SourceGroup; 2] {
        [
            (
                self.sources(pose, moment_am2, rule.tx_nodes, false),
                self.coil_nodes(rule.coil_nodes),
            ),
            (
                self.sources(pose, moment_am2, rule.image_tx_nodes, true),
                self.coil_nodes(rule.image_coil_nodes),
            ),
        ]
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
        let tx_radius = match self.tx {
            TxModel::Dipole => 0.0,
            TxModel::Loop { radius_m } => radius_m,
        };
        let coil_radius = match self.coil {
            CoilModel::Point => 0.0,
            CoilModel::Loop { radius_m } => radius_m,
        };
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
        let groups = self.groups(pose, moment_am2, rule);
        let r_nb = geometry.rotation.matrix();
        let c = 1.0 / (4.0 * PI);
        let mut u = CVector3::zeros();
        for (i, ui) in u.iter_mut().enumerate() {
            let axis: Vector3<f64> = r_nb.column(i).into_owned();
            let a = [axis.x, axis.y, axis.z];
            let centre = geometry.position_m + r_nb * geometry.coil_offsets_m[i];
            for (s, ws, sources) in groups
                .iter()
                .flat_map(|(src, nodes)| nodes.iter().map(move |&(s, ws)| (s, ws, src)))
            {
                let point: [Complex64; 3] =
                    std::array::from_fn(|k| Complex64::new(centre[k], s * a[k]));
                for src in sources {
                    // H·a of eq. (1) at the complex distance, in scalars.
                    let m = [src.moment.x, src.moment.y, src.moment.z];
                    let r: [Complex64; 3] = std::array::from_fn(|k| point[k] - src.position[k]);
                    let r_inv = principal_sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).inv();
                    let r3 = r_inv * r_inv * r_inv;
                    let ra = r[0] * a[0] + r[1] * a[1] + r[2] * a[2];
                    let rm = r[0] * m[0] + r[1] * m[1] + r[2] * m[2];
                    let am = a[0] * m[0] + a[1] * m[1] + a[2] * m[2];
                    *ui += (ra * rm * r3 * r_inv * r_inv * 3.0 - r3 * am) * (c * ws * src.weight);
                }
            }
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
        let groups = self.groups(pose, moment_am2, rule);
        let r_nb = geometry.rotation.matrix();
        let c = 1.0 / (4.0 * PI);
        let mut u = CVector3::zeros();
        // Per coil: ∂u_i/∂r_D and ∂u_i/∂n (the normal as a free vector).
        let mut d_pos = [CVector3::zeros(); 3];
        let mut d_nrm = [CVector3::zeros(); 3];
        // In scalars (complex by real where the factor is real): the same
        // sums in nalgebra's complex vectors took three times as long.
        for i in 0..3 {
            let axis: Vector3<f64> = r_nb.column(i).into_owned();
            let a = [axis.x, axis.y, axis.z];
            let centre = geometry.position_m + r_nb * geometry.coil_offsets_m[i];
            for (s, ws, sources) in groups
                .iter()
                .flat_map(|(src, nodes)| nodes.iter().map(move |&(s, ws)| (s, ws, src)))
            {
                let point: [Complex64; 3] =
                    std::array::from_fn(|k| Complex64::new(centre[k], s * a[k]));
                for src in sources {
                    let m = [src.moment.x, src.moment.y, src.moment.z];
                    let r: [Complex64; 3] = std::array::from_fn(|k| point[k] - src.position[k]);
                    let r_inv = principal_sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).inv();
                    let r_inv2 = r_inv * r_inv;
                    let r3 = r_inv2 * r_inv;
                    let r5 = r3 * r_inv2;
                    let ra = r[0] * a[0] + r[1] * a[1] + r[2] * a[2];
                    let rm = r[0] * m[0] + r[1] * m[1] + r[2] * m[2];
                    let am = a[0] * m[0] + a[1] * m[1] + a[2] * m[2];
                    let w = ws * src.weight;
                    // K·a with K = c(3 r̂r̂ᵀ/r³ − I/r³) symmetric: H·a = (K a)·m.
                    let ra5 = ra * r5 * 3.0;
                    let ka: [Complex64; 3] = std::array::from_fn(|k| (r[k] * ra5 - r3 * a[k]) * c);
                    u[i] += (ra5 * rm - r3 * am) * (c * w);
                    // g = (∂H/∂r)ᵀ a, from ∂H/∂r_j = c[3 rm r⁻⁵ e_j
                    // + 3 r⁻⁵ (r m_j + m r_j) − 15 rm r⁻⁷ r r_j].
                    let rm5 = rm * r5 * 3.0;
                    let r5_3 = r5 * 3.0;
                    let q = rm * ra * r5 * r_inv2 * 15.0;
                    let jt = Complex64::new(0.0, src.t);
                    for k in 0..3 {
                        let g = (rm5 * a[k] + r5_3 * (ra * m[k] + r[k] * am) - r[k] * q) * c;
                        // The source sits at M·r_D + …, so ∂r/∂r_D = −M; the
                        // moment is m·M·n and the node sits at … + j t M n.
                        let wm = if k == 2 { w * src.mirror_z } else { w };
                        d_pos[i][k] -= g * wm;
                        d_nrm[i][k] += (ka[k] * src.moment_am2 - g * jt) * wm;
                    }
                }
            }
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

/// Eq. (1) at a complex distance `r` (`r² = r·r`, the principal root) for a
/// real moment vector.
pub fn complex_dipole(r: &CVector3, moment: &Vector3<f64>) -> CVector3 {
    let m = moment.map(|x| Complex64::new(x, 0.0));
    let r2 = r.dot(r);
    let r_inv = principal_sqrt(r2).inv();
    let r3 = r_inv * r_inv * r_inv;
    (r * (r.dot(&m) * 3.0 * r3 / r2) - m * r3) * Complex64::new(1.0 / (4.0 * PI), 0.0)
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
