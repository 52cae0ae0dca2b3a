//! Forward-mode dual numbers for the surface fit: a value and its derivatives with
//! respect to the three vertex depths of one triangle. The integrand of Eq. S13 is
//! written once, generic over [`Scalar`], and evaluated with `f64` (the forward model)
//! or with [`Dual3`] (the forward model and its exact gradient).

use std::ops::{Add, Div, Mul, Neg, Sub};

/// The arithmetic the integrand needs.
pub trait Scalar:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Mul<f64, Output = Self>
{
    fn cst(v: f64) -> Self;
    fn val(self) -> f64;
    fn sqrt(self) -> Self;
}

impl Scalar for f64 {
    #[inline]
    fn cst(v: f64) -> Self {
        v
    }
    #[inline]
    fn val(self) -> f64 {
        self
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// v + Σ d_i ε_i with ε_i ε_j = 0.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Dual3 {
    pub v: f64,
    pub d: [f64; 3],
}

impl Dual3 {
    /// The variable number `i` (of three) with value `v`.
    #[inline]
    pub fn var(v: f64, i: usize) -> Self {
        let mut d = [0.0; 3];
        d[i] = 1.0;
        Self { v, d }
    }
}

impl Add for Dual3 {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        Self {
            v: self.v + o.v,
            d: [self.d[0] + o.d[0], self.d[1] + o.d[1], self.d[2] + o.d[2]],
        }
    }
}
impl Sub for Dual3 {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        Self {
            v: self.v - o.v,
            d: [self.d[0] - o.d[0], self.d[1] - o.d[1], self.d[2] - o.d[2]],
        }
    }
}
impl Mul for Dual3 {
    type Output = Self;
    #[inline]
    fn mul(self, o: Self) -> Self {
        Self {
            v: self.v * o.v,
            d: [
                self.d[0] * o.v + self.v * o.d[0],
                self.d[1] * o.v + self.v * o.d[1],
                self.d[2] * o.v + self.v * o.d[2],
            ],
        }
    }
}
impl Div for Dual3 {
    type Output = Self;
    #[inline]
    fn div(self, o: Self) -> Self {
        let inv = 1.0 / o.v;
        let q = self.v * inv;
        Self {
            v: q,
            d: [
                (self.d[0] - q * o.d[0]) * inv,
                (self.d[1] - q * o.d[1]) * inv,
                (self.d[2] - q * o.d[2]) * inv,
            ],
        }
    }
}
impl Neg for Dual3 {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self {
            v: -self.v,
            d: [-self.d[0], -self.d[1], -self.d[2]],
        }
    }
}
impl Add<f64> for Dual3 {
    type Output = Self;
    #[inline]
    fn add(self, o: f64) -> Self {
        Self {
            v: self.v + o,
            d: self.d,
        }
    }
}
impl Mul<f64> for Dual3 {
    type Output = Self;
    #[inline]
    fn mul(self, o: f64) -> Self {
        Self {
            v: self.v * o,
            d: [self.d[0] * o, self.d[1] * o, self.d[2] * o],
        }
    }
}

impl Scalar for Dual3 {
    #[inline]
    fn cst(v: f64) -> Self {
        Self { v, d: [0.0; 3] }
    }
    #[inline]
    fn val(self) -> f64 {
        self.v
    }
    #[inline]
    fn sqrt(self) -> Self {
        let r = self.v.sqrt();
        let h = if r > 0.0 { 0.5 / r } else { 0.0 };
        Self {
            v: r,
            d: [self.d[0] * h, self.d[1] * h, self.d[2] * h],
        }
    }
}

/// A 3-vector of scalars.
#[derive(Debug, Clone, Copy)]
pub struct V3<S> {
    pub x: S,
    pub y: S,
    pub z: S,
}

// Plain methods rather than operator traits: the same code runs on f64 and on duals, and
// the trait bounds of `S` stay minimal.
#[allow(clippy::should_implement_trait)]
impl<S: Scalar> V3<S> {
    #[inline]
    pub fn new(x: S, y: S, z: S) -> Self {
        Self { x, y, z }
    }
    #[inline]
    pub fn cst(p: glam::DVec3) -> Self {
        Self::new(S::cst(p.x), S::cst(p.y), S::cst(p.z))
    }
    #[inline]
    pub fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
    #[inline]
    pub fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
    #[inline]
    pub fn scale(self, s: S) -> Self {
        Self::new(self.x * s, self.y * s, self.z * s)
    }
    #[inline]
    pub fn dot(self, o: Self) -> S {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline]
    pub fn cross(self, o: Self) -> Self {
        Self::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }
    #[inline]
    pub fn value(self) -> glam::DVec3 {
        glam::DVec3::new(self.x.val(), self.y.val(), self.z.val())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dual_derivatives_match_finite_differences() {
        // f(a, b, c) = sqrt(a² + b c) / (a + c) at (0.3, 0.7, 1.1).
        let f = |a: Dual3, b: Dual3, c: Dual3| (a * a + b * c).sqrt() / (a + c);
        let x = [0.3, 0.7, 1.1];
        let r = f(
            Dual3::var(x[0], 0),
            Dual3::var(x[1], 1),
            Dual3::var(x[2], 2),
        );
        for i in 0..3 {
            let h = 1e-6;
            let mut p = x;
            let mut m = x;
            p[i] += h;
            m[i] -= h;
            let fp = f(Dual3::cst(p[0]), Dual3::cst(p[1]), Dual3::cst(p[2])).v;
            let fm = f(Dual3::cst(m[0]), Dual3::cst(m[1]), Dual3::cst(m[2])).v;
            let fd = (fp - fm) / (2.0 * h);
            assert!((r.d[i] - fd).abs() < 1e-8, "d{i}: {} vs {fd}", r.d[i]);
        }
    }
}
