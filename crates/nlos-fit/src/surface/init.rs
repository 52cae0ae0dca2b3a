//! Starting surfaces: read a height field off a reconstructed volume (LCT/FBP on grids,
//! backprojection otherwise).

use super::model::HeightField;
use crate::{Volume, WallFrame};

/// The height field over the volume's x–y box on `nx × ny` cells: each cell's depth is
/// the depth of the brightest voxel of the column under its centre, its albedo that
/// voxel's value (clamped at zero; a relative start, scaled by the fit). Columns below
/// `floor` of the brightest column take the median depth of the others, so empty parts
/// of the scene start at a plausible depth. Node depths are the means of their cells'.
pub fn from_volume(
    vol: &Volume,
    frame: WallFrame,
    nx: usize,
    ny: usize,
    floor: f64,
) -> HeightField {
    let b = vol.bbox;
    let (dx, dy) = (
        (b.max[0] - b.min[0]) / nx as f64,
        (b.max[1] - b.min[1]) / ny as f64,
    );
    let mut hf = HeightField::flat(frame, nx, ny, b.min[0], b.min[1], dx, dy, 0.0, 0.0);
    let [vx, vy, vz] = vol.dims;
    let mut cell_depth = vec![0.0; nx * ny];
    let mut peak = vec![0.0f64; nx * ny];
    for i in 0..nx {
        for j in 0..ny {
            let x = b.min[0] + (i as f64 + 0.5) * dx;
            let y = b.min[1] + (j as f64 + 0.5) * dy;
            let ix = (((x - b.min[0]) / (b.max[0] - b.min[0]) * vx as f64) as usize).min(vx - 1);
            let iy = (((y - b.min[1]) / (b.max[1] - b.min[1]) * vy as f64) as usize).min(vy - 1);
            let (mut best, mut bz) = (f32::NEG_INFINITY, 0);
            for iz in 0..vz {
                let v = vol.get(ix, iy, iz);
                if v > best {
                    best = v;
                    bz = iz;
                }
            }
            // Sub-voxel depth: the vertex of the parabola through the peak and its
            // neighbours.
            let mut z = vol.centre(2, bz);
            if bz > 0 && bz + 1 < vz {
                let (a, b, c) = (
                    f64::from(vol.get(ix, iy, bz - 1)),
                    f64::from(best),
                    f64::from(vol.get(ix, iy, bz + 1)),
                );
                let den = a - 2.0 * b + c;
                if den < 0.0 {
                    let off = (0.5 * (a - c) / den).clamp(-0.5, 0.5);
                    z += off * vol.voxel_size()[2];
                }
            }
            cell_depth[i * ny + j] = z;
            peak[i * ny + j] = f64::from(best.max(0.0));
        }
    }
    let top = peak.iter().cloned().fold(0.0, f64::max);
    let mut strong: Vec<f64> = (0..nx * ny)
        .filter(|&c| peak[c] >= floor * top && top > 0.0)
        .map(|c| cell_depth[c])
        .collect();
    strong.sort_by(f64::total_cmp);
    let median = strong
        .get(strong.len() / 2)
        .copied()
        .unwrap_or(0.5 * (b.min[2] + b.max[2]));
    for c in 0..nx * ny {
        if !(peak[c] >= floor * top && top > 0.0) {
            cell_depth[c] = median;
        }
        hf.albedo[c] = peak[c].max(1e-3 * top).max(1e-300);
    }
    for i in 0..=nx {
        for j in 0..=ny {
            let mut s = 0.0;
            let mut n = 0.0;
            for (a, bb) in [
                (i.wrapping_sub(1), j.wrapping_sub(1)),
                (i.wrapping_sub(1), j),
                (i, j.wrapping_sub(1)),
                (i, j),
            ] {
                if a < nx && bb < ny {
                    s += cell_depth[a * ny + bb];
                    n += 1.0;
                }
            }
            let nd = hf.node(i, j);
            hf.depth[nd] = s / n;
        }
    }
    hf
}
