//! The building blocks of the generators: via points joined by minimum-jerk legs
//! (with bulges, loops and tremor), a seeded random stream, and pose helpers.

use nalgebra::{Quaternion, UnitQuaternion, Vector3, Vector4};

use crate::format::demo_csv::{Demo, DemoRow, QuaternionOrder};
use crate::format::scene::{ObjectF64, PoseF64};

/// One via point: position, orientation and gripper opening.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Via {
    pub(crate) p: Vector3<f64>,
    pub(crate) q: [f64; 4],
    pub(crate) g: f64,
}

/// Minimum-jerk leg from `a` to `b` (holds and gripper dwells are legs with
/// equal poses), with an optional `sin(pi*sigma)` shaped path bulge and an
/// optional loop ([`Circle`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Leg {
    pub(crate) a: Via,
    pub(crate) b: Via,
    pub(crate) dur: f64,
    pub(crate) bulge: Vector3<f64>,
    pub(crate) circle: Option<Circle>,
}

/// Loops added to a leg's path: `radius * ((cos(phi) - cos(phi0)) u + (sin(phi) -
/// sin(phi0)) v)` with `phi = phi0 + 2 pi turns sigma`, so zero at both ends for
/// whole turns. On a hold (`a.p == b.p`) it is a circle through `a.p` (stirring);
/// on a move it curls the path (a prolate cycloid when `2 pi radius` exceeds the
/// leg's length).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Circle {
    pub(crate) radius: f64,
    pub(crate) turns: f64,
    pub(crate) phase0: f64,
    /// Unit vectors spanning the plane of the circle.
    pub(crate) u: Vector3<f64>,
    pub(crate) v: Vector3<f64>,
}

impl Circle {
    fn offset(&self, sig: f64) -> Vector3<f64> {
        let phi = self.phase0 + 2.0 * std::f64::consts::PI * self.turns * sig;
        let (c, s) = (phi.cos() - self.phase0.cos(), phi.sin() - self.phase0.sin());
        self.u * (self.radius * c) + self.v * (self.radius * s)
    }
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct Sine {
    amp: f64,
    omega: f64,
    phase: f64,
}

impl Sine {
    fn at(&self, t: f64) -> f64 {
        self.amp * (self.omega * t + self.phase).sin()
    }
}

/// Legs plus a smooth tremor, evaluated at any time.
pub(crate) struct Plan {
    legs: Vec<Leg>,
    tremor_p: Vec<[Sine; 2]>,
    tremor_r: Vec<[Sine; 2]>,
}

impl Plan {
    /// The legs with a tremor drawn from `rng` (scaled by `variation`): per axis a
    /// slow sway (0.4 mm, ~0.6 Hz) and a physiological tremor component
    /// (0.12 mm, ~8.5 Hz) in position, and 1.5 / 0.4 mrad in orientation.
    pub(crate) fn with_tremor(legs: Vec<Leg>, rng: &mut SplitMix64, variation: f64) -> Self {
        let mut comp = |amp: f64, f0: f64, df: f64| Sine {
            amp: amp * variation,
            omega: 2.0 * std::f64::consts::PI * (f0 + df * rng.sym()),
            phase: std::f64::consts::PI * rng.sym(),
        };
        let mut tremor_p = Vec::new();
        let mut tremor_r = Vec::new();
        for _ in 0..3 {
            tremor_p.push([comp(0.0004, 0.6, 0.15), comp(0.00012, 8.5, 1.0)]);
        }
        for _ in 0..3 {
            tremor_r.push([comp(0.0015, 0.5, 0.1), comp(0.0004, 8.0, 1.0)]);
        }
        Plan {
            legs,
            tremor_p,
            tremor_r,
        }
    }

    /// Total duration of the legs, seconds.
    pub(crate) fn duration(&self) -> f64 {
        self.legs.iter().map(|l| l.dur).sum()
    }

    /// Samples the plan at `rate_hz` (finite, > 0) from t = 0 to its end, with
    /// sign-continuous quaternions and a gripper column.
    pub(crate) fn sample(&self, rate_hz: f64) -> Demo {
        let n = (self.duration() * rate_hz).floor() as usize + 1;
        let mut rows = Vec::with_capacity(n);
        let mut prev_q: Option<[f64; 4]> = None;
        for k in 0..n {
            let t = k as f64 / rate_hz;
            let (p, mut q, g) = self.eval(t);
            if let Some(pq) = prev_q {
                if dot4(pq, q) < 0.0 {
                    q = q.map(|c| -c);
                }
            }
            prev_q = Some(q);
            rows.push(DemoRow {
                line: k + 2,
                t,
                position: p.into(),
                orientation_wxyz: q,
                gripper: Some(g),
            });
        }
        Demo {
            rows,
            has_gripper: true,
            quaternion_columns: QuaternionOrder::Wxyz,
        }
    }

    fn eval(&self, t: f64) -> (Vector3<f64>, [f64; 4], f64) {
        let Some(&last) = self.legs.last() else {
            return (Vector3::zeros(), [1.0, 0.0, 0.0, 0.0], 0.0);
        };
        let mut t0 = 0.0;
        let mut leg = last;
        let mut s = 1.0;
        for l in &self.legs {
            if t < t0 + l.dur {
                leg = *l;
                s = ((t - t0) / l.dur).clamp(0.0, 1.0);
                break;
            }
            t0 += l.dur;
        }
        let sig = min_jerk(s);
        // `a + (b - a) sig` rather than nalgebra's `lerp` (`a (1 - sig) + b sig`),
        // which rounds differently: the same seed keeps giving the same files.
        let mut p =
            leg.a.p + (leg.b.p - leg.a.p) * sig + leg.bulge * (std::f64::consts::PI * sig).sin();
        if let Some(c) = &leg.circle {
            p += c.offset(sig);
        }
        let q_nom = slerp(leg.a.q, leg.b.q, sig);
        let g = leg.a.g + (leg.b.g - leg.a.g) * sig;
        for (i, c) in self.tremor_p.iter().enumerate() {
            p[i] += c[0].at(t) + c[1].at(t);
        }
        let mut w = Vector3::zeros();
        for (i, c) in self.tremor_r.iter().enumerate() {
            w[i] = c[0].at(t) + c[1].at(t);
        }
        let q = quat_mul(q_nom, quat_exp(w));
        (p, q, g)
    }
}

/// Minimum-jerk time profile `10s^3 - 15s^4 + 6s^5` on `[0, 1]`.
pub(crate) fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
}

/// Small deterministic PRNG (SplitMix64).
pub(crate) struct SplitMix64(pub(crate) u64);

impl SplitMix64 {
    pub(crate) fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)`.
    pub(crate) fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform in `[-1, 1)`.
    pub(crate) fn sym(&mut self) -> f64 {
        2.0 * self.unit() - 1.0
    }
}

pub(crate) fn object(name: &str, kind: &str, radius: f64, p: [f64; 3], yaw: f64) -> ObjectF64 {
    object_at(
        name,
        kind,
        radius,
        PoseF64 {
            position: p,
            orientation_wxyz: yaw_quat(yaw),
        },
    )
}

/// A scene object at `pose`, with the default thresholds.
pub(crate) fn object_at(name: &str, kind: &str, radius: f64, pose: PoseF64) -> ObjectF64 {
    ObjectF64 {
        name: name.to_string(),
        kind: kind.to_string(),
        pose,
        radius,
        d_max: None,
        d_blend: None,
    }
}

/// Tool pose pointing straight down with the given yaw about world z.
pub(crate) fn tool_pose(p: [f64; 3], yaw: f64) -> PoseF64 {
    PoseF64 {
        position: p,
        orientation_wxyz: tilted_tool_quat(yaw, 0.0, 0.0),
    }
}

/// Rotation about world z by `yaw`.
pub(crate) fn yaw_quat(yaw: f64) -> [f64; 4] {
    wxyz(&UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw))
}

/// Tool pointing down (180 deg about x), tilted slightly about world x and
/// y by `tx`, `ty`, then yawed about world z.
pub(crate) fn tilted_tool_quat(yaw: f64, tx: f64, ty: f64) -> [f64; 4] {
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let tilt = UnitQuaternion::from_scaled_axis(Vector3::new(tx, ty, 0.0));
    wxyz(&(unit(yaw_quat(yaw)) * tilt * down))
}

/// `[w, x, y, z]` (the files' order) as a nalgebra unit quaternion.
pub(crate) fn unit(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// A nalgebra unit quaternion as `[w, x, y, z]`.
pub(crate) fn wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// The product `a * b` of two `[w, x, y, z]` rotations (`b` first, then `a`).
pub(crate) fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    wxyz(&(unit(a) * unit(b)))
}

/// Quaternion of the rotation vector `w` (axis * angle).
pub(crate) fn quat_exp(w: Vector3<f64>) -> [f64; 4] {
    wxyz(&UnitQuaternion::from_scaled_axis(w))
}

/// `v` rotated by `q`.
pub(crate) fn rotate(q: [f64; 4], v: Vector3<f64>) -> Vector3<f64> {
    unit(q) * v
}

/// The cosine-like agreement of two `[w, x, y, z]` quaternions (their 4-D dot product).
pub(crate) fn dot4(a: [f64; 4], b: [f64; 4]) -> f64 {
    Vector4::from(a).dot(&Vector4::from(b))
}

/// Spherical interpolation along the shorter arc from `a` (t = 0) to `b` (t = 1).
pub(crate) fn slerp(a: [f64; 4], b: [f64; 4], t: f64) -> [f64; 4] {
    let (a, b) = (unit(a), unit(b));
    // `None` only for (nearly) equal rotations, where `a` is the answer.
    wxyz(&a.try_slerp(&b, t, f64::EPSILON).unwrap_or(a))
}
