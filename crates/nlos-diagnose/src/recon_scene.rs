//! A scene for a real capture that has none: the hidden surface read off a
//! reconstruction, written as a scene file that nlos-render renders with the capture's
//! own scan points, device origins and time axis.
//!
//! Each lateral column of the reconstructed volume f̂ gives a peak (its depth by a
//! parabola through the brightest voxel and its neighbours, its amplitude the peak
//! value). Columns whose peak is below `threshold` × the 99th percentile of all peaks
//! are empty. What remains becomes square Lambertian facets, one per column:
//!
//! - [`SurfaceModel::Plane`] (a planar target such as the Onsite checkerboard): one
//!   plane z = z₀ + a·x + b·y fitted to the peak depths (weighted by amplitude, with
//!   columns more than three voxels off the plane dropped and the fit repeated); every
//!   facet is its column's cell projected onto that plane, so it has the plane's tilt.
//! - [`SurfaceModel::HeightField`] (S-U): each facet at its own column's depth, facing
//!   the wall.
//!
//! The albedo of a facet is its peak over the 99th percentile (clamped to 1), quantised
//! to `levels` values because a hidden object has one material: one OBJ file per level.
//! Only the shape and relative albedo come from f̂; the expectation itself is then an
//! independent render of Eq. S13 (visibility, cosines, 1/r² on both legs) — not Ψf̂.

use crate::DiagnoseError;
use nlos_core::numerics::invert_spd;
use nlos_core::{Capture, CaptureMode, DVec3, PathTiming};
use std::path::{Path, PathBuf};

/// An orthonormal frame of the wall in world coordinates: the reconstruction's
/// coordinates (x, y, z) are the point `origin + x·u + y·v + z·n`.
#[derive(Debug, Clone, Copy)]
pub struct WallFrame {
    pub origin: DVec3,
    pub u: DVec3,
    pub v: DVec3,
    pub n: DVec3,
}

/// A reconstructed volume: `data[(ix·ny + iy)·nz + iz]`, voxel centres at
/// `min + (i + ½)(max − min)/n` in the frame's coordinates.
#[derive(Debug, Clone, Copy)]
pub struct VolumeView<'a> {
    pub data: &'a [f32],
    pub dims: [usize; 3],
    pub min: [f64; 3],
    pub max: [f64; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurfaceModel {
    Plane,
    HeightField,
}

#[derive(Debug, Clone, Copy)]
pub struct SurfaceOptions {
    pub model: SurfaceModel,
    /// Columns whose peak is below this fraction of the 99th percentile are empty.
    pub threshold: f64,
}

/// One square facet (two triangles) with its albedo.
#[derive(Debug, Clone, Copy)]
pub struct Facet {
    /// World corners, in order around the quad.
    pub corners: [DVec3; 4],
    pub albedo: f64,
}

/// The plane of [`SurfaceModel::Plane`] in the frame's coordinates.
#[derive(Debug, Clone, Copy)]
pub struct PlaneFit {
    /// Depth at the frame origin (m).
    pub z0: f64,
    /// dz/dx, dz/dy.
    pub slope: [f64; 2],
    /// RMS of the kept columns' depths about the plane (m).
    pub rms_m: f64,
    /// Columns in the final fit.
    pub used: usize,
}

impl PlaneFit {
    /// Angle between the plane's normal and the wall normal (degrees).
    pub fn tilt_deg(&self) -> f64 {
        let [a, b] = self.slope;
        (1.0 / (1.0 + a * a + b * b).sqrt()).acos().to_degrees()
    }
}

#[derive(Debug, Clone)]
pub struct Surface {
    pub facets: Vec<Facet>,
    pub plane: Option<PlaneFit>,
    /// Columns of the volume, and those above the threshold.
    pub columns: usize,
    pub kept: usize,
    /// Range of the facets' depths (frame z, m).
    pub depth_range: [f64; 2],
}

fn bad(detail: String) -> DiagnoseError {
    DiagnoseError::InvalidInput {
        what: "reconstruction scene",
        detail,
    }
}

/// Weighted least squares z = c₀ + c₁x + c₂y.
fn fit_plane(pts: &[(f64, f64, f64, f64)]) -> Option<[f64; 3]> {
    let mut a = [0.0f64; 9];
    let mut r = [0.0f64; 3];
    for &(x, y, z, w) in pts {
        let f = [1.0, x, y];
        for i in 0..3 {
            r[i] += w * f[i] * z;
            for j in 0..3 {
                a[i * 3 + j] += w * f[i] * f[j];
            }
        }
    }
    let inv = invert_spd(&a, 3)?;
    Some([0, 1, 2].map(|i| (0..3).map(|j| inv[i * 3 + j] * r[j]).sum()))
}

/// Reads the hidden surface off a reconstruction (see the module docs).
pub fn surface_from_volume(
    vol: &VolumeView,
    frame: &WallFrame,
    opts: &SurfaceOptions,
) -> Result<Surface, DiagnoseError> {
    let [nx, ny, nz] = vol.dims;
    if nx == 0 || ny == 0 || nz < 3 || vol.data.len() != nx * ny * nz {
        return Err(bad(format!(
            "volume of {:?} voxels with {} values (need at least 3 depths)",
            vol.dims,
            vol.data.len()
        )));
    }
    if !(opts.threshold > 0.0 && opts.threshold < 1.0) {
        return Err(bad(format!(
            "threshold {} (expected in (0, 1))",
            opts.threshold
        )));
    }
    let d = [0, 1, 2].map(|a| (vol.max[a] - vol.min[a]) / vol.dims[a] as f64);
    if d.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(bad(format!("box {:?}..{:?}", vol.min, vol.max)));
    }
    let centre = |a: usize, i: f64| vol.min[a] + (i + 0.5) * d[a];
    // Peak depth and amplitude per column.
    let mut peaks = Vec::with_capacity(nx * ny);
    for ix in 0..nx {
        for iy in 0..ny {
            let col = &vol.data[(ix * ny + iy) * nz..(ix * ny + iy + 1) * nz];
            let (iz, &m) = col
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .unwrap_or((0, &0.0));
            let mut z = iz as f64;
            if iz > 0 && iz + 1 < nz {
                let (a, b, c) = (col[iz - 1] as f64, m as f64, col[iz + 1] as f64);
                let den = a - 2.0 * b + c;
                if den < 0.0 {
                    z += (0.5 * (a - c) / den).clamp(-0.5, 0.5);
                }
            }
            peaks.push((ix, iy, centre(2, z), (m as f64).max(0.0)));
        }
    }
    let mut amps: Vec<f64> = peaks.iter().map(|p| p.3).collect();
    amps.sort_by(f64::total_cmp);
    let p99 = amps[((amps.len() - 1) as f64 * 0.99).round() as usize];
    if p99.is_nan() || p99 <= 0.0 {
        return Err(bad("the reconstruction has no positive voxel".into()));
    }
    let kept: Vec<_> = peaks
        .into_iter()
        .filter(|p| p.3 >= opts.threshold * p99)
        .collect();
    let xy = |p: &(usize, usize, f64, f64)| (centre(0, p.0 as f64), centre(1, p.1 as f64));
    let world = |x: f64, y: f64, z: f64| frame.origin + frame.u * x + frame.v * y + frame.n * z;
    let mut plane = None;
    let depth_of: Box<dyn Fn(f64, f64, f64) -> f64> = match opts.model {
        SurfaceModel::HeightField => Box::new(|_, _, z| z),
        SurfaceModel::Plane => {
            let mut pts: Vec<(f64, f64, f64, f64)> = kept
                .iter()
                .map(|p| {
                    let (x, y) = xy(p);
                    (x, y, p.2, p.3)
                })
                .collect();
            let mut c = fit_plane(&pts).ok_or_else(|| bad("plane fit is singular".into()))?;
            for _ in 0..3 {
                pts.retain(|&(x, y, z, _)| (z - c[0] - c[1] * x - c[2] * y).abs() <= 3.0 * d[2]);
                c = fit_plane(&pts)
                    .ok_or_else(|| bad("plane fit is singular after dropping outliers".into()))?;
            }
            let (s, w) = pts.iter().fold((0.0, 0.0), |(s, w), &(x, y, z, wt)| {
                let r = z - c[0] - c[1] * x - c[2] * y;
                (s + wt * r * r, w + wt)
            });
            plane = Some(PlaneFit {
                z0: c[0],
                slope: [c[1], c[2]],
                rms_m: (s / w).sqrt(),
                used: pts.len(),
            });
            Box::new(move |x, y, _| c[0] + c[1] * x + c[2] * y)
        }
    };
    let mut facets = Vec::with_capacity(kept.len());
    let mut range = [f64::INFINITY, f64::NEG_INFINITY];
    for p in &kept {
        let (x, y) = xy(p);
        let (hx, hy) = (0.5 * d[0], 0.5 * d[1]);
        let mut corner = |sx: f64, sy: f64| {
            let (cx, cy) = (x + sx * hx, y + sy * hy);
            let z = depth_of(cx, cy, p.2);
            range = [range[0].min(z), range[1].max(z)];
            world(cx, cy, z)
        };
        let corners = [
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
        ];
        facets.push(Facet {
            corners,
            albedo: (p.3 / p99).min(1.0),
        });
    }
    if range[0] <= 0.0 {
        return Err(bad(format!(
            "a facet reaches depth {:.3} m, on or behind the wall",
            range[0]
        )));
    }
    Ok(Surface {
        facets,
        plane,
        columns: nx * ny,
        kept: kept.len(),
        depth_range: range,
    })
}

fn io_err(path: &Path, e: std::io::Error) -> DiagnoseError {
    bad(format!("{}: {e}", path.display()))
}

/// Writes `text` to `path` through a temporary file and a rename.
fn write_atomic(path: &Path, text: &str) -> Result<(), DiagnoseError> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    std::fs::write(&tmp, text).map_err(|e| io_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| io_err(path, e))
}

/// Writes `DIR/STEM.scene.json`, its facets as `DIR/STEM.albedoNN.obj` (one file per
/// albedo level of `levels`) and the scan points of `like` as `DIR/STEM.points.csv`.
/// The scene has `like`'s scan points (in order), device origins and time axis, a wall
/// in `frame` covering the points, Γ = 1, an ideal sensor and the deterministic method:
/// its render is the noise-free expectation on the same bins as `like`.
pub fn write_scene(
    dir: &Path,
    stem: &str,
    surface: &Surface,
    like: &Capture,
    frame: &WallFrame,
    levels: usize,
) -> Result<PathBuf, DiagnoseError> {
    if like.mode != CaptureMode::Confocal {
        return Err(bad(format!(
            "capture mode {:?}: only confocal scans are written",
            like.mode
        )));
    }
    if levels == 0 || surface.facets.is_empty() {
        return Err(bad(format!(
            "{} facets in {levels} albedo levels",
            surface.facets.len()
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let mut objs = vec![String::new(); levels];
    let mut counts = vec![0usize; levels];
    for f in &surface.facets {
        let q = ((f.albedo * levels as f64).round() as usize).clamp(1, levels) - 1;
        let o = &mut objs[q];
        let base = 4 * counts[q];
        for c in &f.corners {
            o.push_str(&format!("v {:.7} {:.7} {:.7}\n", c.x, c.y, c.z));
        }
        o.push_str(&format!(
            "f {} {} {}\nf {} {} {}\n",
            base + 1,
            base + 2,
            base + 3,
            base + 1,
            base + 3,
            base + 4
        ));
        counts[q] += 1;
    }
    let mut hidden = Vec::new();
    for (q, text) in objs.iter().enumerate() {
        if counts[q] == 0 {
            continue;
        }
        let name = format!("{stem}.albedo{:02}.obj", q + 1);
        write_atomic(
            &dir.join(&name),
            &format!(
                "# {} facets of albedo {}/{levels} (nlos-diagnose recon_scene)\n{text}",
                counts[q],
                q + 1
            ),
        )?;
        hidden.push(serde_json::json!({
            "name": format!("albedo {}/{levels}", q + 1),
            "mesh": name,
            "material": {"type": "lambertian", "albedo": (q + 1) as f64 / levels as f64},
        }));
    }
    let pts = &like.sensors.points;
    let mut csv = String::from("x,y,z\n");
    let mut half = [0.0f64; 2];
    for p in pts {
        csv.push_str(&format!("{:.9},{:.9},{:.9}\n", p.x, p.y, p.z));
        let r = *p - frame.origin;
        half = [
            half[0].max(r.dot(frame.u).abs()),
            half[1].max(r.dot(frame.v).abs()),
        ];
    }
    let points = format!("{stem}.points.csv");
    write_atomic(&dir.join(&points), &csv)?;
    let v3 = |v: DVec3| [v.x, v.y, v.z];
    let t = like.time;
    let scene = serde_json::json!({
        "description": format!(
            "{stem}: hidden surface read off a reconstruction ({} of {} columns, {} facets), \
             the capture's scan points, device origins and time axis (nlos-diagnose recon_scene)",
            surface.kept, surface.columns, surface.facets.len()
        ),
        "wall": {
            "center": v3(frame.origin),
            "normal": v3(frame.n),
            "u_axis": v3(frame.u),
            "size_m": [2.0 * half[0] + 0.2, 2.0 * half[1] + 0.2],
            "albedo": 1.0,
        },
        "capture": {
            "mode": "confocal",
            "laser_origin": v3(like.laser_origin),
            "sensor_origin": v3(like.sensor_origin),
            "scan": {"type": "file", "path": points},
        },
        "time": {
            "bins": t.bins,
            "bin_width": {"m": t.bin_width_m},
            "start": {"m": t.t_start_m},
            "path_timing": match t.timing {
                PathTiming::ExcludeDeviceLegs => "exclude_device_legs",
                PathTiming::IncludeDeviceLegs => "include_device_legs",
            },
        },
        "hidden": hidden,
    });
    let path = dir.join(format!("{stem}.scene.json"));
    let text = serde_json::to_string_pretty(&scene).map_err(|e| bad(format!("{e}")))?;
    write_atomic(&path, &text)?;
    Ok(path)
}

/// Sums `s × s` neighbouring scan points of a square confocal grid and `t` neighbouring
/// bins (sums of Poisson counts are Poisson, so pooled counts are still counts; the
/// pooled point is the mean of its points, its normal their normalised sum). Left-over
/// rows, columns and bins at the ends are dropped.
pub fn pool_capture(cap: &Capture, s: usize, t: usize) -> Result<Capture, DiagnoseError> {
    let Some([nx, ny]) = cap.sensors.grid else {
        return Err(bad("pooling needs a grid scan".into()));
    };
    if cap.mode != CaptureMode::Confocal || s == 0 || t == 0 || nx < s || ny < s {
        return Err(bad(format!(
            "pooling {s} x {s} points and {t} bins of a {:?} {nx} x {ny} scan",
            cap.mode
        )));
    }
    let (mx, my, bins) = (nx / s, ny / s, cap.time.bins / t);
    if bins == 0 {
        return Err(bad(format!("{} bins pooled by {t}", cap.time.bins)));
    }
    let mut pts = Vec::with_capacity(mx * my);
    let mut nrm = Vec::with_capacity(mx * my);
    let mut data = vec![0.0f32; mx * my * bins];
    for ix in 0..mx {
        for iy in 0..my {
            let k = ix * my + iy;
            let (mut p, mut n) = (DVec3::ZERO, DVec3::ZERO);
            for a in 0..s {
                for b in 0..s {
                    let i = (ix * s + a) * ny + iy * s + b;
                    p += cap.sensors.points[i];
                    n += cap.sensors.normals[i];
                    let row = cap.transient(i);
                    for (j, v) in data[k * bins..(k + 1) * bins].iter_mut().enumerate() {
                        *v += row[j * t..(j + 1) * t].iter().sum::<f32>();
                    }
                }
            }
            pts.push(p / (s * s) as f64);
            nrm.push(n.normalize());
        }
    }
    let scan = nlos_core::ScanPoints::new(pts, nrm, Some([mx, my]))
        .map_err(|e| bad(format!("pooled points: {e}")))?;
    let time = nlos_core::TimeAxis {
        bins,
        bin_width_m: cap.time.bin_width_m * t as f64,
        ..cap.time
    };
    let mut out = Capture::zeros(
        cap.mode,
        cap.laser_origin,
        cap.sensor_origin,
        scan.clone(),
        scan,
        time,
    )
    .map_err(|e| bad(format!("pooled capture: {e}")))?;
    out.data = data;
    Ok(out)
}
