//! The confocal Fourier-domain methods: LCT (O'Toole, Lindell, Wetzstein, Nature 2018)
//! and f-k migration (Lindell, Wetzstein, O'Toole, SIGGRAPH 2019), on a
//! [`ConfocalCube`](crate::frame::ConfocalCube). Both return the native volume
//! `[ix][iy][t]` (n × n × m) whose depth sample `t` covers `[t, t+1)·bin_m/2`.

use crate::fft3::{fft3, fft3_region};
use crate::frame::ConfocalCube;
use rayon::prelude::*;
use rustfft::{num_complex::Complex32, FftDirection};

/// The LCT resampling t → v = t² (their `resamplingOperator`) as sparse rows: row `v`
/// (v_n ∈ (v/m, (v+1)/m]) averages the fine samples x = v·m+1 ..= (v+1)·m of
/// 1/√x · [t = ⌈√x⌉ − 1]. Its transpose is the inverse map v → t.
fn resampling_rows(m: usize) -> Vec<Vec<(usize, f32)>> {
    let mut rows = vec![Vec::<(usize, f32)>::new(); m];
    for x in 1..=(m * m) {
        let v = (x - 1) / m;
        let xf = x as f64;
        let mut t = xf.sqrt().ceil() as usize;
        // Guard the ceil against rounding of exact squares.
        if (t - 1) * (t - 1) >= x {
            t -= 1;
        }
        let w = (1.0 / (m as f64 * xf.sqrt())) as f32;
        let row = &mut rows[v];
        match row.last_mut() {
            Some((c, acc)) if *c == t - 1 => *acc += w,
            _ => row.push((t - 1, w)),
        }
    }
    rows
}

fn pad(cube: &ConfocalCube, col: impl Fn(&[f32], &mut [Complex32]) + Sync) -> Vec<Complex32> {
    let (n, m) = (cube.n, cube.m);
    let (n2, m2) = (2 * n, 2 * m);
    let mut t = vec![Complex32::new(0.0, 0.0); n2 * n2 * m2];
    t.par_chunks_mut(n2 * m2)
        .enumerate()
        .for_each(|(ix, slab)| {
            if ix >= n {
                return;
            }
            for iy in 0..n {
                let src = &cube.data[(ix * n + iy) * m..(ix * n + iy + 1) * m];
                col(src, &mut slab[iy * m2..iy * m2 + m]);
            }
        });
    t
}

/// LCT: radiometric scaling by z⁴ (diffuse), the t → v resampling, Wiener deconvolution
/// with the light-cone kernel h(x, y, v) = δ(x² + y² − v) in the 3-D Fourier domain
/// (H* / (|H|² + 1/snr)), and the inverse resampling v → z. Negative values are clipped.
pub fn lct(cube: &ConfocalCube, snr: f64) -> Vec<f32> {
    let inv_snr = (1.0 / snr) as f32;
    light_cone(cube, 4, move |h| h.conj() / (h.norm_sqr() + inv_snr))
}

/// Backprojection in the light-cone domain (the FBP path of Lindell et al.'s
/// `cnlos_reconstruction`, before its filter): the t → v resampling, the adjoint of the
/// light-cone convolution (H*), and v → z. For a confocal grid every voxel then sums the
/// transient samples on its sphere x² + y² + z² = (ct/2)², as the explicit
/// backprojection does, in O(N log N) instead of O(voxels × scan points).
///
/// The resampling's 1/√x weights (the Jacobian dt/dv = 1/(2√v)) would weight each
/// sample by 1/t; τ is scaled by z ∝ t first, so the result is the plain backprojection
/// (g = 1) up to one constant factor.
pub fn light_cone_backprojection(cube: &ConfocalCube) -> Vec<f32> {
    light_cone(cube, 1, |h| h.conj())
}

/// The light-cone transform pipeline shared by LCT and its backprojection: τ is scaled
/// by z^`zpow` (z = (t + ½)/m), resampled to v = t², multiplied by `filter(H)` in the 3-D
/// Fourier domain, and resampled back.
fn light_cone(
    cube: &ConfocalCube,
    zpow: i32,
    filter: impl Fn(Complex32) -> Complex32 + Sync,
) -> Vec<f32> {
    let (n, m) = (cube.n, cube.m);
    let (n2, m2) = (2 * n, 2 * m);
    let rows = resampling_rows(m);
    // Step 1-2: τ·z^zpow, then resample to v (mtx · data along t).
    let mut t = pad(cube, |src, dst| {
        let scaled: Vec<f32> = src
            .iter()
            .enumerate()
            .map(|(i, &v)| v * ((i as f32 + 0.5) / m as f32).powi(zpow))
            .collect();
        for (v, row) in rows.iter().enumerate() {
            dst[v] = Complex32::new(row.iter().map(|&(c, w)| w * scaled[c]).sum(), 0.0);
        }
    });
    // The light-cone kernel: lateral offset (i, j) pitches reaches v-index
    // (i² + j²)·pitch²·m / R², R = m·bin/2 the depth range.
    let r = m as f64 * cube.bin_m / 2.0;
    let k = cube.pitch * cube.pitch * m as f64 / (r * r);
    let mut psf = vec![Complex32::new(0.0, 0.0); n2 * n2 * m2];
    let mut ones = 0usize;
    for ix in 0..n2 {
        let di = if ix < n {
            ix as f64
        } else {
            ix as f64 - n2 as f64
        };
        for iy in 0..n2 {
            let dj = if iy < n {
                iy as f64
            } else {
                iy as f64 - n2 as f64
            };
            let s = ((di * di + dj * dj) * k).round();
            if s < m2 as f64 {
                psf[(ix * n2 + iy) * m2 + s as usize] = Complex32::new(1.0, 0.0);
                ones += 1;
            }
        }
    }
    let norm = (ones as f32).sqrt();
    psf.par_iter_mut().for_each(|v| *v /= norm);
    fft3(&mut psf, [n2, n2, m2], FftDirection::Forward);
    fft3_region(&mut t, [n2, n2, m2], FftDirection::Forward, [n, n]);
    let scale = 1.0 / (n2 * n2 * m2) as f32;
    t.par_iter_mut().zip(psf.par_iter()).for_each(|(x, h)| {
        *x = *x * filter(*h) * scale;
    });
    fft3_region(&mut t, [n2, n2, m2], FftDirection::Inverse, [n, n]);
    // Inverse resampling: vol[t] = Σ_v mtx[v][t] · tvol[v].
    let mut vol = vec![0.0f32; n * n * m];
    vol.par_chunks_mut(m).enumerate().for_each(|(cell, out)| {
        let (ix, iy) = (cell / n, cell % n);
        let col = &t[(ix * n2 + iy) * m2..(ix * n2 + iy) * m2 + m];
        for (v, row) in rows.iter().enumerate() {
            let a = col[v].re;
            for &(c, w) in row {
                out[c] += w * a;
            }
        }
        out.iter_mut().for_each(|x| *x = x.max(0.0));
    });
    vol
}

/// f-k migration: the wavefield ψ = √(τ·z²), its 3-D spectrum, the Stolt change of
/// variables k_z → √(α²(k_x² + k_y²) + k_z²) with α = bin/(2·pitch) in the padded grid's
/// normalised frequencies (linear interpolation along k_z, the Jacobian k_z/√(…), the
/// evanescent half k_z ≤ 0 dropped), the inverse FFT and |ψ|².
pub fn fk(cube: &ConfocalCube) -> Vec<f32> {
    let (n, m) = (cube.n, cube.m);
    let (n2, m2) = (2 * n, 2 * m);
    let mut t = pad(cube, |src, dst| {
        for (i, (&v, d)) in src.iter().zip(dst.iter_mut()).enumerate() {
            let z = (i as f32 + 0.5) / m as f32;
            *d = Complex32::new((v * z * z).max(0.0).sqrt(), 0.0);
        }
    });
    fft3_region(&mut t, [n2, n2, m2], FftDirection::Forward, [n, n]);
    let alpha2 = (cube.bin_m / (2.0 * cube.pitch)).powi(2);
    let freq = |i: usize, len: usize| -> f64 {
        let h = len / 2;
        if i < h {
            i as f64
        } else {
            i as f64 - len as f64
        }
    };
    t.par_chunks_mut(m2).enumerate().for_each(|(cell, col)| {
        let (ix, iy) = (cell / n2, cell % n2);
        let xn = freq(ix, n2) / n as f64;
        let yn = freq(iy, n2) / n as f64;
        let src = col.to_vec();
        let lat = alpha2 * (xn * xn + yn * yn);
        for (iz, out) in col.iter_mut().enumerate() {
            let kz = freq(iz, m2);
            if kz <= 0.0 {
                *out = Complex32::new(0.0, 0.0);
                continue;
            }
            let zn = kz / m as f64;
            let zs = (lat + zn * zn).sqrt();
            let q = zs * m as f64;
            let q0 = q.floor();
            // Grid of k_z indices −m..m−1 (interpn with zero outside).
            if q0 + 1.0 > (m - 1) as f64 {
                *out = Complex32::new(0.0, 0.0);
                continue;
            }
            let fr = (q - q0) as f32;
            let i0 = q0 as usize;
            let v = src[i0] * (1.0 - fr) + src[i0 + 1] * fr;
            *out = v * (zn / zs.max(1e-6)) as f32;
        }
    });
    fft3_region(&mut t, [n2, n2, m2], FftDirection::Inverse, [n, n]);
    let mut vol = vec![0.0f32; n * n * m];
    vol.par_chunks_mut(m).enumerate().for_each(|(cell, out)| {
        let (ix, iy) = (cell / n, cell % n);
        let col = &t[(ix * n2 + iy) * m2..(ix * n2 + iy) * m2 + m];
        for (o, c) in out.iter_mut().zip(col) {
            *o = c.norm_sqr();
        }
    });
    vol
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_rows_are_their_halved_operator() {
        // For m = 4 the authors' halving loop gives row v = mean over x ∈ (4v, 4v+4] of
        // 1/√x at column ⌈√x⌉−1; check a few entries by hand.
        let r = resampling_rows(4);
        assert_eq!(r.len(), 4);
        let row0: f32 = r[0].iter().filter(|e| e.0 == 0).map(|e| e.1).sum();
        assert!((row0 - 0.25).abs() < 1e-6, "{row0}");
        let row0c1: f32 = r[0].iter().filter(|e| e.0 == 1).map(|e| e.1).sum();
        let want = (1.0 / 2f32.sqrt() + 1.0 / 3f32.sqrt() + 0.5) / 4.0;
        assert!((row0c1 - want).abs() < 1e-6);
    }
}
