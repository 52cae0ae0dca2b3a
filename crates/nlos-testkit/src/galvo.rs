//! A two-mirror galvo traced mirror by mirror, to make test data for nlos-calib's galvo
//! fit without its formulas: the mirrors are planes with normals, each turned by half
//! the optical angle about its axis (Rodrigues), the laser is reflected off the first
//! (d' = d − 2(d·m)m), crosses the gap to the second mirror's plane and is reflected
//! again. nlos-calib's `GalvoGeometry::beam` writes the result as rotations; the tests
//! check that the two agree and then fit data made by this one.

use nlos_core::DVec3;

/// Which mirror the laser meets first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum First {
    X,
    Y,
}

/// The galvo: θ = ε + β·V (optical angles, rad), the mirrors' zero errors added to θ,
/// the pivots `separation_m` apart, the second mirror's pivot at the origin o.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MirrorGalvo {
    pub first: First,
    pub separation_m: f64,
    pub offset_rad: [f64; 2],
    pub beta: [[f64; 2]; 2],
    pub epsilon: [f64; 2],
}

/// A traced beam: where it leaves the second mirror, its direction, and the path
/// between the mirrors beyond the separation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Traced {
    pub origin: DVec3,
    pub dir: DVec3,
    pub internal_path_m: f64,
}

fn rotate(v: DVec3, axis: DVec3, angle: f64) -> DVec3 {
    let k = axis.normalize();
    let (s, c) = angle.sin_cos();
    v * c + k.cross(v) * s + k * k.dot(v) * (1.0 - c)
}

fn reflect(d: DVec3, m: DVec3) -> DVec3 {
    d - m * (2.0 * d.dot(m))
}

impl MirrorGalvo {
    /// The Onsite β, ε (`galvo_parameters.mat`, cross-talk included).
    pub fn onsite(first: First, separation_m: f64, offset_rad: [f64; 2]) -> Self {
        Self {
            first,
            separation_m,
            offset_rad,
            beta: [
                [-0.0697190621, -5.80614414e-6],
                [3.78660531e-6, 0.0697576194],
            ],
            epsilon: [-2.41074824e-5, -6.02407761e-6],
        }
    }

    /// Optical angles (θx, θy) for voltages, offsets included.
    pub fn angles(&self, v: [f64; 2]) -> [f64; 2] {
        let b = self.beta;
        [
            self.epsilon[0] + b[0][0] * v[0] + b[0][1] * v[1] + self.offset_rad[0],
            self.epsilon[1] + b[1][0] * v[0] + b[1][1] * v[1] + self.offset_rad[1],
        ]
    }

    /// Traces the laser for voltages `v`, the second mirror's pivot at `o`. Layout
    /// (scanner frame, z the undeflected output): y first — laser along +y onto the y
    /// mirror at o − e·x̂ (axis z), across the gap along +x onto the x mirror at o (axis
    /// y); x first — laser along +x onto the x mirror at o − e·ŷ (axis −z), across along
    /// +y onto the y mirror at o (axis −x). Both mirrors rest at 45°.
    pub fn trace(&self, v: [f64; 2], o: DVec3) -> Traced {
        let [tx, ty] = self.angles(v);
        let e = self.separation_m;
        let s = std::f64::consts::FRAC_1_SQRT_2;
        // (laser, gap direction, first axis, first rest normal, first angle,
        //  second axis, second rest normal, second angle)
        let (laser, gap, a1, m1, t1, a2, m2, t2) = match self.first {
            First::Y => (
                DVec3::Y,
                DVec3::X,
                DVec3::Z,
                DVec3::new(s, -s, 0.0),
                ty,
                DVec3::Y,
                DVec3::new(-s, 0.0, s),
                tx,
            ),
            First::X => (
                DVec3::X,
                DVec3::Y,
                DVec3::NEG_Z,
                DVec3::new(-s, s, 0.0),
                tx,
                DVec3::NEG_X,
                DVec3::new(0.0, -s, s),
                ty,
            ),
        };
        let p1 = o - gap * e;
        let n1 = rotate(m1, a1, 0.5 * t1);
        let n2 = rotate(m2, a2, 0.5 * t2);
        let b = reflect(laser, n1);
        // p1 + t b on the second mirror's plane n2·(x − o) = 0.
        let t = n2.dot(o - p1) / n2.dot(b);
        let hit = p1 + b * t;
        Traced {
            origin: hit,
            dir: reflect(b, n2).normalize(),
            internal_path_m: t - e,
        }
    }

    /// The direct path o → wall → d of the traced beam on the plane n·x + w = 0:
    /// internal path + |l − q| + |d − l|; `None` when it misses.
    pub fn direct_path(&self, v: [f64; 2], o: DVec3, d: DVec3, n: DVec3, w: f64) -> Option<f64> {
        let b = self.trace(v, o);
        let r = -(w + n.dot(b.origin)) / n.dot(b.dir);
        (r.is_finite() && r > 0.0).then(|| {
            let l = b.origin + b.dir * r;
            b.internal_path_m + r + (d - l).length()
        })
    }
}

/// An `n × n` grid of voltages over ±`half_v` volts on both axes, x major.
pub fn voltage_grid(n: usize, half_v: f64) -> Vec<[f64; 2]> {
    let f = |k: usize| {
        if n > 1 {
            (k as f64 / (n - 1) as f64 * 2.0 - 1.0) * half_v
        } else {
            0.0
        }
    };
    (0..n)
        .flat_map(|i| (0..n).map(move |j| [f(i), f(j)]))
        .collect()
}
