//! The reconstructed volume and its projections.

use crate::FitError;
use serde::{Deserialize, Serialize};

/// An axis-aligned box in the wall frame (metres): x, y over the wall, z = depth from
/// the wall into the hidden scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl VolumeBox {
    pub fn validate(&self) -> Result<(), FitError> {
        for a in 0..3 {
            if !(self.min[a].is_finite() && self.max[a].is_finite() && self.max[a] > self.min[a]) {
                return Err(FitError::Param {
                    name: "volume",
                    why: format!("axis {a}: need finite min < max, got {:?}", self),
                });
            }
        }
        Ok(())
    }
}

/// `nx × ny × nz` voxels over a [`VolumeBox`]; voxel `(ix, iy, iz)` is the cell centred at
/// `min + (i + ½)·size/n` and is stored at `data[(ix·ny + iy)·nz + iz]` (depth fastest,
/// like the transient-major capture layout).
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    pub dims: [usize; 3],
    pub bbox: VolumeBox,
    pub data: Vec<f32>,
}

/// Which way to look through the volume for a maximum-intensity projection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Projection {
    /// Along z (looking from the wall): an `nx × ny` image.
    Front,
    /// Along x: an `ny × nz` image.
    Side,
    /// Along y: an `nx × nz` image.
    Top,
}

/// A 2-D image, row-major: `data[r * cols + c]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f32>,
}

impl Image {
    /// Values scaled to 0..=255 by the image's maximum (0 if the image is all ≤ 0).
    pub fn to_gray8(&self) -> Vec<u8> {
        let m = self.data.iter().cloned().fold(0.0f32, f32::max);
        self.data
            .iter()
            .map(|&v| {
                if m > 0.0 {
                    (v.max(0.0) / m * 255.0).round() as u8
                } else {
                    0
                }
            })
            .collect()
    }
}

impl Volume {
    pub fn zeros(dims: [usize; 3], bbox: VolumeBox) -> Result<Self, FitError> {
        bbox.validate()?;
        if dims.contains(&0) {
            return Err(FitError::Param {
                name: "resolution",
                why: format!("every axis needs at least one voxel, got {dims:?}"),
            });
        }
        let n = dims[0] as u128 * dims[1] as u128 * dims[2] as u128;
        let limit = crate::MEMORY_LIMIT_BYTES;
        if n * 4 > limit {
            return Err(FitError::TooLarge {
                what: "the volume",
                bytes: n * 4,
                limit,
            });
        }
        Ok(Self {
            dims,
            bbox,
            data: vec![0.0; n as usize],
        })
    }

    #[inline]
    pub fn index(&self, ix: usize, iy: usize, iz: usize) -> usize {
        (ix * self.dims[1] + iy) * self.dims[2] + iz
    }

    pub fn get(&self, ix: usize, iy: usize, iz: usize) -> f32 {
        self.data[self.index(ix, iy, iz)]
    }

    /// Voxel size along each axis, metres.
    pub fn voxel_size(&self) -> [f64; 3] {
        std::array::from_fn(|a| (self.bbox.max[a] - self.bbox.min[a]) / self.dims[a] as f64)
    }

    /// Centre of voxel `i` along axis `a`.
    #[inline]
    pub fn centre(&self, a: usize, i: usize) -> f64 {
        self.bbox.min[a]
            + (i as f64 + 0.5) * (self.bbox.max[a] - self.bbox.min[a]) / self.dims[a] as f64
    }

    /// Voxel centres along axis `a`.
    pub fn centres(&self, a: usize) -> Vec<f64> {
        (0..self.dims[a]).map(|i| self.centre(a, i)).collect()
    }

    /// Index and value of the brightest voxel.
    pub fn argmax(&self) -> ([usize; 3], f32) {
        let (mut best, mut bv) = (0usize, f32::NEG_INFINITY);
        for (i, &v) in self.data.iter().enumerate() {
            if v > bv {
                bv = v;
                best = i;
            }
        }
        let nz = self.dims[2];
        let ny = self.dims[1];
        ([best / (ny * nz), (best / nz) % ny, best % nz], bv)
    }

    /// Maximum-intensity projection, drawn as seen from the relay wall looking into the
    /// hidden scene (+z) with +y up: in the right-handed wall frame the viewer's right is
    /// then −x, so the picture is not mirrored (nlos-io's LCT axes follow the same view, so
    /// the "SU" capture reads "SU"). Front: rows = y (row 0 = largest y), cols = x (col 0
    /// = largest x). Side: rows = y (row 0 = largest y), cols = z (col 0 = nearest the
    /// wall). Top: rows = z (row 0 = nearest the wall), cols = x (col 0 = largest x).
    pub fn mip(&self, p: Projection) -> Image {
        let [nx, ny, nz] = self.dims;
        match p {
            Projection::Front => {
                let mut d = vec![f32::NEG_INFINITY; nx * ny];
                for ix in 0..nx {
                    for iy in 0..ny {
                        let col = &self.data[self.index(ix, iy, 0)..self.index(ix, iy, 0) + nz];
                        d[(ny - 1 - iy) * nx + (nx - 1 - ix)] =
                            col.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                    }
                }
                Image {
                    rows: ny,
                    cols: nx,
                    data: d,
                }
            }
            Projection::Side => {
                let mut d = vec![f32::NEG_INFINITY; ny * nz];
                for ix in 0..nx {
                    for iy in 0..ny {
                        for iz in 0..nz {
                            let r = &mut d[(ny - 1 - iy) * nz + iz];
                            *r = r.max(self.get(ix, iy, iz));
                        }
                    }
                }
                Image {
                    rows: ny,
                    cols: nz,
                    data: d,
                }
            }
            Projection::Top => {
                let mut d = vec![f32::NEG_INFINITY; nz * nx];
                for ix in 0..nx {
                    for iy in 0..ny {
                        for iz in 0..nz {
                            let r = &mut d[iz * nx + (nx - 1 - ix)];
                            *r = r.max(self.get(ix, iy, iz));
                        }
                    }
                }
                Image {
                    rows: nz,
                    cols: nx,
                    data: d,
                }
            }
        }
    }

    /// Depth map: for each (x, y) the z (metres) of the brightest voxel, laid out like the
    /// front MIP; `NaN` where the column is all ≤ `threshold` × the volume maximum.
    pub fn depth_map(&self, threshold: f32) -> Image {
        let [nx, ny, nz] = self.dims;
        let vmax = self.data.iter().cloned().fold(0.0f32, f32::max);
        let mut d = vec![f32::NAN; nx * ny];
        for ix in 0..nx {
            for iy in 0..ny {
                let s = self.index(ix, iy, 0);
                let col = &self.data[s..s + nz];
                let (mut bi, mut bv) = (0, f32::NEG_INFINITY);
                for (i, &v) in col.iter().enumerate() {
                    if v > bv {
                        bv = v;
                        bi = i;
                    }
                }
                if bv > threshold * vmax && bv > 0.0 {
                    d[(ny - 1 - iy) * nx + (nx - 1 - ix)] = self.centre(2, bi) as f32;
                }
            }
        }
        Image {
            rows: ny,
            cols: nx,
            data: d,
        }
    }

    /// Resampling onto another grid: each output voxel averages trilinear samples of this
    /// volume taken ⌈h_out/h_in⌉ times per axis across the voxel (a box filter when the
    /// output is coarser, so a thin surface keeps its brightness whatever its sub-voxel
    /// depth). Samples outside this volume's voxel-centre hull count as zero.
    pub fn resample(&self, dims: [usize; 3], bbox: VolumeBox) -> Result<Volume, FitError> {
        self.resample_pooled(dims, bbox, false)
    }

    /// Like [`Volume::resample`], but along z each output voxel takes the maximum of its
    /// sub-samples instead of their mean, so a surface thinner than an output voxel keeps
    /// its peak (no depth banding in a front MIP). Used for LCT and f-k, whose native
    /// depth sampling is finer than the requested one.
    pub fn resample_max_z(&self, dims: [usize; 3], bbox: VolumeBox) -> Result<Volume, FitError> {
        self.resample_pooled(dims, bbox, true)
    }

    fn resample_pooled(
        &self,
        dims: [usize; 3],
        bbox: VolumeBox,
        max_z: bool,
    ) -> Result<Volume, FitError> {
        use rayon::prelude::*;
        let mut out = Volume::zeros(dims, bbox)?;
        // Per axis and output index: the native indices and weights it draws on.
        let taps: Vec<Vec<Vec<(usize, f32)>>> = (0..3)
            .map(|a| {
                let n = self.dims[a];
                let h_in = (self.bbox.max[a] - self.bbox.min[a]) / n as f64;
                let h_out = (bbox.max[a] - bbox.min[a]) / dims[a] as f64;
                let sub = ((h_out / h_in).ceil() as usize).clamp(1, 64);
                (0..dims[a])
                    .map(|i| {
                        let mut t: Vec<(usize, f32)> = Vec::new();
                        for s in 0..sub {
                            let x =
                                out.centre(a, i) + ((s as f64 + 0.5) / sub as f64 - 0.5) * h_out;
                            let c = (x - self.bbox.min[a]) / h_in - 0.5;
                            if c < -0.5 || c > n as f64 - 0.5 {
                                continue;
                            }
                            let c = c.clamp(0.0, (n - 1) as f64);
                            let i0 = c.floor() as usize;
                            let i1 = (i0 + 1).min(n - 1);
                            let f = (c - i0 as f64) as f32;
                            let w = if max_z && a == 2 {
                                1.0
                            } else {
                                1.0 / sub as f32
                            };
                            t.push((i0, w * (1.0 - f)));
                            t.push((i1, w * f));
                        }
                        t
                    })
                    .collect()
            })
            .collect();
        let [_, ny, nz] = dims;
        out.data
            .par_chunks_mut(ny * nz)
            .enumerate()
            .for_each(|(ix, slab)| {
                for iy in 0..ny {
                    for iz in 0..nz {
                        let zt = &taps[2][iz];
                        let lateral = |zt: &[(usize, f32)]| {
                            let mut acc = 0.0f32;
                            for &(i, wi) in &taps[0][ix] {
                                for &(j, wj) in &taps[1][iy] {
                                    let base = self.index(i, j, 0);
                                    let s: f32 =
                                        zt.iter().map(|&(k, wk)| wk * self.data[base + k]).sum();
                                    acc += wi * wj * s;
                                }
                            }
                            acc
                        };
                        slab[iy * nz + iz] = if max_z {
                            // Taps come in (i0, i1) pairs, one pair per sub-sample.
                            zt.chunks(2).map(lateral).fold(0.0f32, f32::max)
                        } else {
                            lateral(zt)
                        };
                    }
                }
            });
        Ok(out)
    }
}

/// Pearson correlation of two equally long sample vectors.
pub fn correlation(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len().min(b.len()) as f64;
    let ma = a.iter().map(|&v| v as f64).sum::<f64>() / n;
    let mb = b.iter().map(|&v| v as f64).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x as f64 - ma, y as f64 - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa == 0.0 || sbb == 0.0 {
        return 0.0;
    }
    sab / (saa * sbb).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vol() -> Volume {
        let bbox = VolumeBox {
            min: [0.0, 0.0, 0.0],
            max: [3.0, 2.0, 4.0],
        };
        let mut v = Volume::zeros([3, 2, 4], bbox).unwrap_or_else(|e| panic!("{e}"));
        let i = v.index(2, 0, 3);
        v.data[i] = 5.0;
        let j = v.index(0, 1, 1);
        v.data[j] = 2.0;
        v
    }

    #[test]
    fn projections_follow_the_camera_convention() {
        let v = vol();
        let f = v.mip(Projection::Front);
        assert_eq!((f.rows, f.cols), (2, 3));
        // Row 0 = largest y, col 0 = largest x: (2, 0) -> (row 1, col 0); (0, 1) -> (0, 2).
        assert_eq!(f.data[3], 5.0);
        assert_eq!(f.data[2], 2.0);
        let t = v.mip(Projection::Top);
        assert_eq!((t.rows, t.cols), (4, 3));
        assert_eq!(t.data[3 * 3], 5.0);
        let s = v.mip(Projection::Side);
        assert_eq!((s.rows, s.cols), (2, 4));
        assert_eq!(s.data[4 + 3], 5.0);
        assert_eq!(s.data[1], 2.0);
        let d = v.depth_map(0.1);
        assert_eq!(d.data[3], 3.5);
        assert_eq!(d.data[2], 1.5);
        assert!(d.data[0].is_nan());
        assert_eq!(v.argmax(), ([2, 0, 3], 5.0));
    }

    #[test]
    fn resampling_onto_the_same_grid_is_the_identity_and_max_pooling_keeps_peaks() {
        let v = vol();
        let same = v.resample(v.dims, v.bbox).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(same.data, v.data);
        // Halving z: the mean spreads a peak, the max keeps it.
        let half = [3, 2, 2];
        let mean = v.resample(half, v.bbox).unwrap_or_else(|e| panic!("{e}"));
        let max = v
            .resample_max_z(half, v.bbox)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(
            (mean.get(2, 0, 1) - 2.5).abs() < 1e-6,
            "{}",
            mean.get(2, 0, 1)
        );
        assert!(
            (max.get(2, 0, 1) - 5.0).abs() < 1e-6,
            "{}",
            max.get(2, 0, 1)
        );
    }
}
