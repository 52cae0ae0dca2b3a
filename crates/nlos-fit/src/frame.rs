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
        if pts.points.is_empty() || pts.points.len() != pts.normals.len() {
            return Err(FitError::Capture(format!(
                "{} sensor points but {} normals",
                pts.points.len(),
                pts.normals.len()
            )));
        }
        if let Some([a, b]) = pts.grid {
            if a * b != pts.len() {
                return Err(FitError::Capture(format!(
                    "grid {a}x{b} does not match {} sensor points",
                    pts.len()
                )));
            }
        }
        let m = pts.len() as f64;
        let origin = pts.points.iter().copied().sum::<DVec3>() / m;
        let nsum: DVec3 = pts.normals.iter().copied().sum();
        if nsum.length() < 1e-9 * m {
            return Err(FitError::Capture(
                "the sensor normals cancel out: no wall plane".into(),
            ));
        }
        let n = nsum.normalize();
        // x follows world X projected on the wall (world Y if the wall faces X) ...
        let mut u = DVec3::X - n * n.x;
        if u.length() < 0.3 {
            u = DVec3::Y - n * n.y;
        }
        let u0 = u.normalize();
        // ... snapped to the nearest grid direction (±axis 0 or ±axis 1), so that grid
        // scans are axis-aligned in the frame.
        if let Some([nx, ny]) = pts.grid {
            let mut dirs = Vec::new();
            if nx > 1 {
                dirs.push(pts.points[ny] - pts.points[0]);
            }
            if ny > 1 {
                dirs.push(pts.points[1] - pts.points[0]);
            }
            let mut best = 0.0;
            for d in dirs {
                let d = d - n * d.dot(n);
                if d.length() < 1e-12 {
                    continue;
                }
                let d = d.normalize();
                let c = d.dot(u0);
                if c.abs() > best {
                    best = c.abs();
                    u = d * c.signum();
                }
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

/// A planar regular `nx × ny` scan grid in the wall frame: point `(ix, iy)` (frame +x/+y
/// order) lies at `(x0 + ix·pitch, y0 + iy·pitch)` and is the capture's point `order[ix·ny
/// + iy]`. `nx` counts the frame-x direction.
#[derive(Debug, Clone)]
pub(crate) struct GridLayout {
    pub nx: usize,
    pub ny: usize,
    pub x0: f64,
    pub y0: f64,
    pub pitch: f64,
    pub order: Vec<usize>,
}

/// Checks that `pts` form a square regular grid in `frame` and returns, for each grid
/// index `(ix, iy)` in the frame's +x/+y order, the capture's point index.
fn grid_order(
    pts: &ScanPoints,
    frame: &WallFrame,
    method: &'static str,
) -> Result<(usize, f64, f64, Vec<usize>), FitError> {
    if let Some([nx, ny]) = pts.grid {
        if nx != ny || nx < 2 {
            return Err(FitError::Unsupported {
                method,
                need: "a square grid of at least 2×2",
                got: format!("is a {nx}×{ny} grid"),
            });
        }
    }
    let g = regular_grid(pts, frame, method)?;
    Ok((g.nx, g.x0, g.pitch, g.order))
}

/// Checks that `pts` form a regular grid (at least 2×2) with equal pitch along the
/// frame's x and y, and returns its layout.
pub(crate) fn regular_grid(
    pts: &ScanPoints,
    frame: &WallFrame,
    method: &'static str,
) -> Result<GridLayout, FitError> {
    let [n0, n1] = pts.grid.ok_or_else(|| FitError::Unsupported {
        method,
        need: "a regular grid scan",
        got: format!("has {} scan points with no grid", pts.len()),
    })?;
    if n0 < 2 || n1 < 2 {
        return Err(FitError::Unsupported {
            method,
            need: "a grid of at least 2×2",
            got: format!("is a {n0}×{n1} grid"),
        });
    }
    let w: Vec<DVec3> = pts.points.iter().map(|&p| frame.to_wall(p)).collect();
    // Steps along grid axis 0 (index n1) and axis 1 (index 1); one must lie along the
    // frame's x, the other along y, with equal pitch.
    let a0 = w[n1] - w[0];
    let a1 = w[1] - w[0];
    let pitch = a0.length();
    let tol = 1e-3 * pitch;
    let axis0_is_x = a0.x.abs() > a0.y.abs();
    let (sx, sy) = if axis0_is_x { (a0, a1) } else { (a1, a0) };
    if (a1.length() - pitch).abs() > tol
        || sx.y.abs() > tol
        || sy.x.abs() > tol
        || sx.x.abs() < tol
        || sy.y.abs() < tol
    {
        return Err(FitError::Unsupported {
            method,
            need: "a square grid with equal pitch along the wall's x and y",
            got: format!("has steps {a0:?} and {a1:?} in the wall frame"),
        });
    }
    let (nx, ny) = if axis0_is_x { (n0, n1) } else { (n1, n0) };
    let x0 = w.iter().map(|p| p.x).fold(f64::INFINITY, f64::min);
    let y0 = w.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
    let mut order = vec![usize::MAX; nx * ny];
    for (k, p) in w.iter().enumerate() {
        let fx = (p.x - x0) / pitch;
        let fy = (p.y - y0) / pitch;
        let (ix, iy) = (fx.round(), fy.round());
        let off = ((fx - ix).powi(2) + (fy - iy).powi(2)).sqrt() * pitch;
        if off > 1e-2 * pitch || ix < 0.0 || iy < 0.0 || ix as usize >= nx || iy as usize >= ny {
            return Err(FitError::Unsupported {
                method,
                need: "a planar regular grid",
                got: format!("has point {k} off the grid by {off:.3e} m"),
            });
        }
        let cell = ix as usize * ny + iy as usize;
        if order[cell] != usize::MAX {
            return Err(FitError::Unsupported {
                method,
                need: "a regular grid with one point per cell",
                got: format!("has points {} and {k} in the same cell", order[cell]),
            });
        }
        order[cell] = k;
    }
    Ok(GridLayout {
        nx,
        ny,
        x0,
        y0,
        pitch,
        order,
    })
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
    let mut data = vec![0.0f32; n * n * m];
    use rayon::prelude::*;
    data.par_chunks_mut(m).enumerate().for_each(|(cell, out)| {
        let k = order[cell];
        rebin_from_zero(cap, k, geom[k].offset_m, bin_range, bin_m, out);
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

/// Transient `k` re-binned as in [`confocal_cube`]: the bins in `bin_range`, the device
/// legs `off` removed, summed into `out`'s bins of `bin_m` from path zero.
fn rebin_from_zero(
    cap: &Capture,
    k: usize,
    off: f64,
    bin_range: [usize; 2],
    bin_m: f64,
    out: &mut [f32],
) {
    let time = cap.time;
    for (j, &v) in cap
        .transient(k)
        .iter()
        .enumerate()
        .take(bin_range[1])
        .skip(bin_range[0])
    {
        let path = time.bin_centre_m(j) - off;
        if path < 0.0 {
            continue;
        }
        let t = (path / bin_m) as usize;
        if t < out.len() {
            out[t] += v;
        }
    }
}

/// Every transient of a confocal capture re-binned as in [`confocal_cube`], in capture
/// order (`m` bins each), whatever the scan pattern.
pub fn confocal_rows(
    cap: &Capture,
    frame: &WallFrame,
    bin_range: [usize; 2],
    bin_m: f64,
    m: usize,
    method: &'static str,
) -> Result<Vec<f32>, FitError> {
    if cap.mode != CaptureMode::Confocal {
        return Err(FitError::Unsupported {
            method,
            need: "a confocal capture",
            got: format!("is {:?}", cap.mode),
        });
    }
    let geom = pair_geometry(cap, frame);
    let mut data = vec![0.0f32; cap.n_transients() * m];
    use rayon::prelude::*;
    data.par_chunks_mut(m).enumerate().for_each(|(k, out)| {
        rebin_from_zero(cap, k, geom[k].offset_m, bin_range, bin_m, out);
    });
    Ok(data)
}
