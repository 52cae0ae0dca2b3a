//! Relay-wall mis-calibration: the geometry of the supplement's Fig. S3 ablation.
//!
//! A mis-calibrated wall is the true wall plane rotated rigidly **about the scanner
//! origin o** (the authors' `miscali_*.mat` keep the plane offset w of n·x + w = 0 in the
//! scanner frame, so the distance from o to the plane is unchanged):
//!
//! * [`Rotation::CounterClockwise`] by α: a right-handed rotation by +α about `up` (the
//!   scanner's vertical axis; counter-clockwise seen from above, looking down −up). The
//!   authors' `miscali_<+α>.mat`.
//! * [`Rotation::Clockwise`] by α: the same rotation by −α (`miscali_<−α>.mat`).
//! * [`Rotation::Forward`] by α: a right-handed rotation by +α about the wall's
//!   horizontal axis e₁ = (up × n)/|up × n|, n the wall normal pointing towards the
//!   scanner. Then n' = n cos α − e₂ sin α and e₂' = e₂ cos α + n sin α: the top of the
//!   wall tips towards the scanner (`miscali_fwd-<α>.mat`).
//!
//! The wall frame of a plane (n, w) is the authors': origin c = the point where the ray
//! from o through the centre of the scan meets the plane, e₁ = (up × n)/|up × n|,
//! e₂ = n × e₁ (so e₂ is `up` projected on the plane).
//!
//! Two ways to turn a wall error into scan-point error:
//!
//! * [`aimed_at_believed_grid`] (the authors' construction, checked point by point
//!   against their files): the system aims its galvo at a regular grid P on the
//!   *believed* wall; the rays land on the true wall at points whose true wall
//!   coordinates are P'; the displacement is RMS |P' − P| (`positions_error`).
//! * [`believed_points`] (what a reconstruction of a *given* capture sees): the capture
//!   was measured at true points X on the true wall; a system that believes the
//!   mis-calibrated wall places each one where its galvo ray meets that wall, at
//!   believed wall coordinates Q; the displacement is RMS |Q − P_true|.
//!
//! To first order in α the two displacements are equal and opposite.

use crate::error::{invalid, CalibError};
use crate::wall::Plane;
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

/// The direction a mis-calibrated wall is rotated in (see the module docs for the axes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Rotation {
    /// −α about the vertical axis `up` (clockwise seen from above).
    #[serde(rename = "cw")]
    Clockwise,
    /// +α about the vertical axis `up` (counter-clockwise seen from above).
    #[serde(rename = "ccw")]
    CounterClockwise,
    /// +α about the wall's horizontal axis e₁ = up × n: the top tips towards the scanner.
    #[serde(rename = "fwd")]
    Forward,
}

impl Rotation {
    pub const ALL: [Rotation; 3] = [
        Rotation::Clockwise,
        Rotation::CounterClockwise,
        Rotation::Forward,
    ];

    /// The short name used in sweep files and outputs: `cw`, `ccw`, `fwd`.
    pub fn name(self) -> &'static str {
        match self {
            Rotation::Clockwise => "cw",
            Rotation::CounterClockwise => "ccw",
            Rotation::Forward => "fwd",
        }
    }

    /// The signed rotation (axis, angle in radians) for a wall with normal `n`.
    pub fn axis_angle(self, n: DVec3, up: DVec3, angle_deg: f64) -> (DVec3, f64) {
        let a = angle_deg.to_radians();
        match self {
            Rotation::Clockwise => (up, -a),
            Rotation::CounterClockwise => (up, a),
            Rotation::Forward => (up.cross(n).normalize(), a),
        }
    }
}

/// A wall error: rotation direction and angle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Miscalibration {
    pub rotation: Rotation,
    pub angle_deg: f64,
}

/// An orthonormal frame on a wall plane: `origin` on the plane, in-plane axes e₁, e₂ and
/// the normal n = e₁ × e₂.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFrame {
    pub origin: DVec3,
    pub e1: DVec3,
    pub e2: DVec3,
    pub n: DVec3,
}

impl PlaneFrame {
    /// Wall coordinates (along e₁, e₂) of a point.
    pub fn coords(&self, p: DVec3) -> [f64; 2] {
        let d = p - self.origin;
        [d.dot(self.e1), d.dot(self.e2)]
    }
    /// The point with wall coordinates `q`.
    pub fn point(&self, q: [f64; 2]) -> DVec3 {
        self.origin + self.e1 * q[0] + self.e2 * q[1]
    }
}

fn check_geometry(plane: &Plane, origin: DVec3, up: DVec3) -> Result<DVec3, CalibError> {
    let what = "wall mis-calibration";
    if !(plane.normal.is_finite() && (plane.normal.length() - 1.0).abs() < 1e-6) {
        return Err(invalid(what, "the wall normal must be a unit vector"));
    }
    if !(plane.offset.is_finite() && origin.is_finite() && up.is_finite()) {
        return Err(invalid(
            what,
            "non-finite wall offset, scanner origin or up axis",
        ));
    }
    if plane.distance(origin) <= 0.0 {
        return Err(invalid(
            what,
            "the wall normal must point towards the scanner (n·o + w > 0)",
        ));
    }
    let up = up
        .try_normalize()
        .ok_or_else(|| invalid(what, "up axis is zero"))?;
    if up.cross(plane.normal).length() < 0.1 {
        return Err(invalid(
            what,
            "the up axis is within 6° of the wall normal: no horizontal wall axis",
        ));
    }
    Ok(up)
}

/// The wall rotated rigidly about the scanner origin `origin` (n' = R n; the distance
/// n·o + w from o to the plane is kept, so w' = n·o + w − n'·o).
pub fn miscalibrated_plane(
    wall: &Plane,
    origin: DVec3,
    up: DVec3,
    m: Miscalibration,
) -> Result<Plane, CalibError> {
    let up = check_geometry(wall, origin, up)?;
    if !m.angle_deg.is_finite() {
        return Err(invalid("wall mis-calibration", "angle is not finite"));
    }
    let (axis, a) = m.rotation.axis_angle(wall.normal, up, m.angle_deg);
    let n = (DMat3::from_axis_angle(axis, a) * wall.normal).normalize();
    let dist = wall.distance(origin);
    Ok(Plane {
        normal: n,
        offset: dist - n.dot(origin),
    })
}

/// `v` turned by the wall error's rotation (for normals of the believed scan points).
pub fn rotate_vector(
    wall: &Plane,
    up: DVec3,
    m: Miscalibration,
    v: DVec3,
) -> Result<DVec3, CalibError> {
    let up = up
        .try_normalize()
        .ok_or_else(|| invalid("wall mis-calibration", "up axis is zero"))?;
    let (axis, a) = m.rotation.axis_angle(wall.normal, up, m.angle_deg);
    Ok(DMat3::from_axis_angle(axis, a) * v)
}

/// Where the ray from `origin` through `through` meets `plane` (in front of the origin).
pub fn ray_hit(plane: &Plane, origin: DVec3, through: DVec3) -> Option<DVec3> {
    let w = through - origin;
    plane.ray_range(origin, w).map(|r| origin + w * r)
}

/// The authors' wall frame of `plane` for a scan whose centre is seen from `origin` in
/// direction `centre - origin` (see the module docs).
pub fn plane_frame(
    plane: &Plane,
    origin: DVec3,
    up: DVec3,
    centre: DVec3,
) -> Result<PlaneFrame, CalibError> {
    let up = check_geometry(plane, origin, up)?;
    let c = ray_hit(plane, origin, centre).ok_or_else(|| {
        invalid(
            "wall mis-calibration",
            "the ray through the scan centre misses the wall",
        )
    })?;
    let n = plane.normal;
    let e1 = up.cross(n).normalize();
    Ok(PlaneFrame {
        origin: c,
        e1,
        e2: n.cross(e1),
        n,
    })
}

fn rms_and_max(a: &[[f64; 2]], b: &[[f64; 2]]) -> (f64, f64) {
    let mut s = 0.0;
    let mut mx = 0.0f64;
    for (p, q) in a.iter().zip(b) {
        let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
        s += d2;
        mx = mx.max(d2.sqrt());
    }
    ((s / a.len().max(1) as f64).sqrt(), mx)
}

/// Scan points under a wall error, in both walls' coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct MiscalibratedScan {
    /// The mis-calibrated (believed) wall.
    pub believed_wall: Plane,
    /// Scan points on the believed wall (scanner frame).
    pub believed_points: Vec<DVec3>,
    /// Their coordinates in the believed wall's frame.
    pub believed_positions: Vec<[f64; 2]>,
    /// Where the same galvo rays meet the true wall (scanner frame).
    pub true_points: Vec<DVec3>,
    /// Their coordinates in the true wall's frame.
    pub true_positions: Vec<[f64; 2]>,
    /// RMS and largest |believed − true| wall-coordinate displacement, metres.
    pub rms_displacement_m: f64,
    pub max_displacement_m: f64,
}

fn all_hits(plane: &Plane, origin: DVec3, pts: &[DVec3]) -> Result<Vec<DVec3>, CalibError> {
    pts.iter()
        .enumerate()
        .map(|(k, &p)| {
            ray_hit(plane, origin, p).ok_or_else(|| {
                invalid(
                    "wall mis-calibration",
                    format!("the galvo ray of scan point {k} misses the other wall"),
                )
            })
        })
        .collect()
}

/// The authors' construction (`miscali_*.mat`): the galvo is aimed at the regular grid
/// `positions` (coordinates on the believed wall, frame origin on the ray through
/// `centre`, a point of the true wall); the rays land on the true wall. The true frame
/// has its origin at `centre`.
pub fn aimed_at_believed_grid(
    wall: &Plane,
    origin: DVec3,
    up: DVec3,
    centre: DVec3,
    positions: &[[f64; 2]],
    m: Miscalibration,
) -> Result<MiscalibratedScan, CalibError> {
    let believed_wall = miscalibrated_plane(wall, origin, up, m)?;
    let tf = plane_frame(wall, origin, up, centre)?;
    let bf = plane_frame(&believed_wall, origin, up, centre)?;
    let believed_points: Vec<DVec3> = positions.iter().map(|&q| bf.point(q)).collect();
    let true_points = all_hits(wall, origin, &believed_points)?;
    let true_positions: Vec<[f64; 2]> = true_points.iter().map(|&p| tf.coords(p)).collect();
    let (rms, mx) = rms_and_max(positions, &true_positions);
    Ok(MiscalibratedScan {
        believed_wall,
        believed_points,
        believed_positions: positions.to_vec(),
        true_points,
        true_positions,
        rms_displacement_m: rms,
        max_displacement_m: mx,
    })
}

/// A given scan under a wall error: `true_points` (on the true wall) were measured; a
/// system that believes the mis-calibrated wall puts each where its galvo ray from
/// `origin` meets that wall. Both frames have their origin on the ray through the
/// centroid of `true_points`.
pub fn believed_points(
    wall: &Plane,
    origin: DVec3,
    up: DVec3,
    true_points: &[DVec3],
    m: Miscalibration,
) -> Result<MiscalibratedScan, CalibError> {
    if true_points.is_empty() {
        return Err(invalid("wall mis-calibration", "no scan points"));
    }
    let centre = true_points.iter().copied().sum::<DVec3>() / true_points.len() as f64;
    let believed_wall = miscalibrated_plane(wall, origin, up, m)?;
    let tf = plane_frame(wall, origin, up, centre)?;
    let bf = plane_frame(&believed_wall, origin, up, centre)?;
    let believed = all_hits(&believed_wall, origin, true_points)?;
    let believed_positions: Vec<[f64; 2]> = believed.iter().map(|&p| bf.coords(p)).collect();
    let true_positions: Vec<[f64; 2]> = true_points.iter().map(|&p| tf.coords(p)).collect();
    let (rms, mx) = rms_and_max(&believed_positions, &true_positions);
    Ok(MiscalibratedScan {
        believed_wall,
        believed_points: believed,
        believed_positions,
        true_points: true_points.to_vec(),
        true_positions,
        rms_displacement_m: rms,
        max_displacement_m: mx,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn wall() -> Plane {
        // 1 m in front of the scanner, facing it, tilted 40° about y.
        let t = 40f64.to_radians();
        let n = DVec3::new(t.sin(), 0.0, -t.cos());
        Plane {
            normal: n,
            offset: 1.0,
        }
    }

    #[test]
    fn rotations_keep_the_scanner_distance_and_turn_the_normal_by_the_angle() {
        let w = wall();
        let o = DVec3::new(0.1, -0.2, 0.05);
        let w = Plane {
            offset: w.offset - w.normal.dot(o) + 0.3,
            ..w
        };
        for rot in Rotation::ALL {
            let m = Miscalibration {
                rotation: rot,
                angle_deg: 7.5,
            };
            let p = miscalibrated_plane(&w, o, DVec3::Y, m).unwrap();
            let ang = p.normal.dot(w.normal).acos().to_degrees();
            assert!((ang - 7.5).abs() < 1e-9, "{rot:?}: {ang}");
            assert!((p.distance(o) - w.distance(o)).abs() < 1e-12);
        }
        // cw and ccw are mirror images: the y component is kept, x–z turn opposite ways.
        let f = |r| {
            miscalibrated_plane(
                &w,
                o,
                DVec3::Y,
                Miscalibration {
                    rotation: r,
                    angle_deg: 5.0,
                },
            )
            .unwrap()
            .normal
        };
        let (cw, ccw, fwd) = (
            f(Rotation::Clockwise),
            f(Rotation::CounterClockwise),
            f(Rotation::Forward),
        );
        assert!((cw.y - w.normal.y).abs() < 1e-12 && (ccw.y - w.normal.y).abs() < 1e-12);
        assert!(((cw + ccw) / 2.0).normalize().dot(w.normal) > 1.0 - 1e-12);
        // Forward: the normal (towards the scanner) tips down, by sin 5°.
        assert!((fwd.y + 5f64.to_radians().sin()).abs() < 1e-12);
    }

    #[test]
    fn zero_angle_is_no_displacement_and_the_two_constructions_agree_to_first_order() {
        let w = wall();
        let o = DVec3::ZERO;
        let c = ray_hit(&w, o, DVec3::new(0.2, 0.0, 1.0)).unwrap();
        let tf = plane_frame(&w, o, DVec3::Y, c).unwrap();
        let grid: Vec<[f64; 2]> = (0..49)
            .map(|i| [((i / 7) as f64 - 3.0) * 0.1, ((i % 7) as f64 - 3.0) * 0.1])
            .collect();
        let pts: Vec<DVec3> = grid.iter().map(|&q| tf.point(q)).collect();
        for rot in Rotation::ALL {
            let zero = Miscalibration {
                rotation: rot,
                angle_deg: 0.0,
            };
            let a = aimed_at_believed_grid(&w, o, DVec3::Y, c, &grid, zero).unwrap();
            let b = believed_points(&w, o, DVec3::Y, &pts, zero).unwrap();
            assert!(a.rms_displacement_m < 1e-12 && b.rms_displacement_m < 1e-12);
            let small = Miscalibration {
                rotation: rot,
                angle_deg: 0.1,
            };
            let a = aimed_at_believed_grid(&w, o, DVec3::Y, c, &grid, small).unwrap();
            let b = believed_points(&w, o, DVec3::Y, &pts, small).unwrap();
            let rel = (a.rms_displacement_m - b.rms_displacement_m).abs() / a.rms_displacement_m;
            assert!(a.rms_displacement_m > 1e-4, "{rot:?}");
            assert!(
                rel < 0.01,
                "{rot:?}: {} vs {}",
                a.rms_displacement_m,
                b.rms_displacement_m
            );
            // Round trip: aiming at the believed positions b found lands on the true points.
            let back =
                aimed_at_believed_grid(&w, o, DVec3::Y, c, &b.believed_positions, small).unwrap();
            for (p, q) in back.true_points.iter().zip(&pts) {
                assert!((*p - *q).length() < 1e-9);
            }
        }
    }

    #[test]
    fn bad_geometry_is_an_error() {
        let w = wall();
        let m = Miscalibration {
            rotation: Rotation::Forward,
            angle_deg: 5.0,
        };
        let flipped = Plane {
            normal: -w.normal,
            offset: -w.offset,
        };
        assert!(miscalibrated_plane(&flipped, DVec3::ZERO, DVec3::Y, m).is_err());
        assert!(miscalibrated_plane(&w, DVec3::ZERO, w.normal, m).is_err());
        assert!(miscalibrated_plane(&w, DVec3::ZERO, DVec3::ZERO, m).is_err());
    }
}
