//! The wall frame and the per-transient geometry every method works in.

use crate::FitError;
use nlos_core::{Capture, CaptureMode, DVec3, ScanPoints};

/// An orthonormal frame on the relay wall: `origin` at the centroid of the sensor points,
/// `n` the mean wall normal (pointing into the hidden scene, so depth z > 0 there),
/// `u` the grid's first index direction (or world x projected on the wall), `v = n × u`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallFrame {
    pub origin: DVec3,
    pub u: DVec3,
    pub v: DVec3,
    pub n: DVec3,
}

impl WallFrame {
    /// Derives the frame from the capture's sensor points (laser points for a
    /// single-sensor set-up are not needed: they are expressed in the same frame).
    pub fn from_capture(cap: &Capture) -> Result<Self, FitError> {
        let pts = &cap.sensors;
        let m = pts.len() as f64;
        let origin = pts.points.iter().copied().sum::<DVec3>() / m;
        let nsum: DVec3 = pts.normals.iter().copied().sum();
        if nsum.length() < 1e-9 * m {
            return Err(FitError::Capture(
                "the sensor normals cancel out: no wall plane".into(),
            ));
        }
        let n = nsum.normalize();
        let mut u = DVec3::ZERO;
        if let Some([nx, ny]) = pts.grid {
            if nx > 1 {
                u = pts.points[ny] - pts.points[0];
            } else if ny > 1 {
                // A single column: take its direction as v below.
                let v = pts.points[1] - pts.points[0];
                u = v.cross(n);
            }
        }
        u -= n * u.dot(n);
        if u.length() < 1e-12 {
            u = DVec3::X - n * n.x;
            if u.length() < 1e-6 {
                u = DVec3::Y - n * n.y;
            }
        }
        let u = u.normalize();
        let v = n.cross(u);
        Ok(Self { origin, u, v, n })
    }

    /// Wall-frame coordinates (x, y, depth) of a world point.
    pub fn to_wall(&self, p: DVec3) -> DVec3 {
        let d = p - self.origin;
        DVec3::new(d.dot(self.u), d.dot(self.v), d.dot(self.n))
    }

    /// World point of wall-frame coordinates.
    pub fn to_world(&self, w: DVec3) -> DVec3 {
        self.origin + self.u * w.x + self.v * w.y + self.n * w.z
    }

    /// A world direction in wall-frame components.
    pub fn dir_to_wall(&self, d: DVec3) -> DVec3 {
        DVec3::new(d.dot(self.u), d.dot(self.v), d.dot(self.n))
    }
}

/// The geometry of one transient in the wall frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairGeom {
    pub l: DVec3,
    pub nl: DVec3,
    pub s: DVec3,
    pub ns: DVec3,
    /// Path length the capture's time axis counts outside the wall-to-wall part:
    /// |l−o| + |d−s| under `PathTiming::IncludeDeviceLegs`, else 0.
    pub offset_m: f64,
}

/// Per-transient geometry of a capture in `frame`.
pub fn pair_geometry(cap: &Capture, frame: &WallFrame) -> Vec<PairGeom> {
    let legs = cap.time.timing.includes_device_legs();
    (0..cap.n_transients())
        .map(|k| {
            let ((l, nl), (s, ns)) = cap.pair_points(k);
            let offset_m = if legs {
                (l - cap.laser_origin).length() + (cap.sensor_origin - s).length()
            } else {
                0.0
            };
            PairGeom {
                l: frame.to_wall(l),
                nl: frame.dir_to_wall(nl),
                s: frame.to_wall(s),
                ns: frame.dir_to_wall(ns),
                offset_m,
            }
        })
        .collect()
}

/// A confocal capture on a regular square `n × n` grid, re-binned onto a time axis that
/// starts at zero wall-to-wall path: `data[(ix·n + iy)·m + t]`, bin `t` covering path
/// lengths `[t·bin_m, (t+1)·bin_m)`, i.e. depth `[t, t+1)·bin_m/2`.
#[derive(Debug, Clone)]
pub struct ConfocalCube {
    pub n: usize,
    pub m: usize,
    /// Wall-frame x (= y) of grid index 0 and the grid pitch, metres.
    pub x0: f64,
    pub pitch: f64,
    pub bin_m: f64,
    pub data: Vec<f32>,
}

/// Checks that `pts` form a square regular grid in `frame` and returns, for each grid
/// index `(ix, iy)` in the frame's +x/+y order, the capture's point index.
fn grid_order(
    pts: &ScanPoints,
    frame: &WallFrame,
    method: &'static str,
) -> Result<(usize, f64, f64, Vec<usize>), FitError> {
    let [nx, ny] = pts.grid.ok_or_else(|| FitError::Unsupported {
        method,
        need: "a regular grid scan",
        got: format!("has {} scan points with no grid", pts.len()),
    })?;
    if nx != ny || nx < 2 {
        return Err(FitError::Unsupported {
            method,
            need: "a square grid of at least 2×2",
            got: format!("is a {nx}×{ny} grid"),
        });
    }
    let w: Vec<DVec3> = pts.points.iter().map(|&p| frame.to_wall(p)).collect();
    let dx = w[ny] - w[0];
    let dy = w[1] - w[0];
    let pitch = dx.length();
    let flip_y = dy.y < 0.0;
    if (dy.length() - pitch).abs() > 1e-3 * pitch
        || dx.y.abs() > 1e-3 * pitch
        || dy.x.abs() > 1e-3 * pitch
    {
        return Err(FitError::Unsupported {
            method,
            need: "a square grid with equal pitch in x and y",
            got: format!("has steps {dx:?} and {dy:?}"),
        });
    }
    let mut order = vec![0usize; nx * ny];
    let x0 = w[0].x;
    let y0 = if flip_y { w[ny - 1].y } else { w[0].y };
    for ix in 0..nx {
        for iy in 0..ny {
            let k = ix * ny + iy;
            let jy = if flip_y { ny - 1 - iy } else { iy };
            let e = DVec3::new(x0 + ix as f64 * pitch, y0 + jy as f64 * pitch, 0.0);
            if (w[k] - e).length() > 1e-2 * pitch {
                return Err(FitError::Unsupported {
                    method,
                    need: "a planar regular grid",
                    got: format!(
                        "has point {k} off the grid by {:.3e} m",
                        (w[k] - e).length()
                    ),
                });
            }
            order[ix * ny + jy] = k;
        }
    }
    Ok((nx, x0, pitch, order))
}

/// Builds the confocal cube used by LCT and f-k: bins outside `bin_range` are dropped,
/// the device legs (if the axis counts them) are removed per transient, and source bins
/// are summed into bins `factor` times wider. `m` is the cube's bin count (the window is
/// cut or zero-padded to it).
pub fn confocal_cube(
    cap: &Capture,
    frame: &WallFrame,
    bin_range: [usize; 2],
    bin_m: f64,
    m: usize,
    method: &'static str,
) -> Result<ConfocalCube, FitError> {
    if cap.mode != CaptureMode::Confocal {
        return Err(FitError::Unsupported {
            method,
            need: "a confocal capture",
            got: format!("is {:?}", cap.mode),
        });
    }
    let (n, x0, pitch, order) = grid_order(&cap.sensors, frame, method)?;
    let geom = pair_geometry(cap, frame);
    let time = cap.time;
    let mut data = vec![0.0f32; n * n * m];
    use rayon::prelude::*;
    data.par_chunks_mut(m).enumerate().for_each(|(cell, out)| {
        let k = order[cell];
        let tr = cap.transient(k);
        let off = geom[k].offset_m;
        for (j, &v) in tr.iter().enumerate().take(bin_range[1]).skip(bin_range[0]) {
            let path = time.bin_centre_m(j) - off;
            if path < 0.0 {
                continue;
            }
            let t = (path / bin_m) as usize;
            if t < m {
                out[t] += v;
            }
        }
    });
    Ok(ConfocalCube {
        n,
        m,
        x0,
        pitch,
        bin_m,
        data,
    })
}
