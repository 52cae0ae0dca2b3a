//! The confocal Fourier-domain methods: LCT (O'Toole, Lindell, Wetzstein, Nature 2018)
//! and f-k migration (Lindell, Wetzstein, O'Toole, SIGGRAPH 2019), on a
//! [`ConfocalCube`]. Both return the native volume
//! `[ix][iy][t]` (n × n × m) whose depth sample `t` covers `[t, t+1)·bin_m/2`.

use crate::fft3::fft3_region;
use crate::frame::ConfocalCube;
use rayon::prelude::*;
use rustfft::{num_complex::Complex32, FftDirection, FftPlanner};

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
/// Fourier domain of the 2n × 2n × 2m zero-padded cube, and resampled back.
///
/// The cube is real, so only the half spectrum along v (k_v = 0..=m) is formed: one
/// complex FFT transforms two columns at once (the real one in the real part, the other
/// in the imaginary part, split by Hermitian symmetry). The lateral 2-D transforms then
/// run plane by plane (each 2n × 2n plane of one k_v stays in cache), and the kernel's
/// spectrum is formed per plane too: along v the light cone δ(x² + y² − v) is one sample
/// per lateral offset, whose DFT is a root of unity in closed form, so only its lateral
/// 2-D FFT is computed and the kernel cube is never stored. [`light_cone_reference`]
/// (tests) is the same pipeline with full complex 3-D FFTs.
fn light_cone(
    cube: &ConfocalCube,
    zpow: i32,
    filter: impl Fn(Complex32) -> Complex32 + Sync,
) -> Vec<f32> {
    let zp: Vec<f32> = (0..cube.m)
        .map(|i| ((i as f32 + 0.5) / cube.m as f32).powi(zpow))
        .collect();
    let mut vol = light_cone_linear(cube, &zp, 2 * cube.m, filter);
    vol.iter_mut().for_each(|x| *x = x.max(0.0));
    vol
}

/// The light-cone kernel h(x, y, v) = δ(x² + y² − v) on the 2n × 2n lateral offsets of
/// the padded grid: `shift[ix·2n + iy]` is the v-index that lateral offset (i, j) pitches
/// reaches, (i² + j²)·pitch²·m / R² with R = m·bin/2 the depth range (`usize::MAX` from
/// `max_shift` on), and the norm √(#taps) that scales h to unit energy. LCT keeps taps
/// up to the padded depth 2m; the linear operator ([`crate::confocal_op`]) only up to m,
/// which is all the cropped output can see and keeps the circular convolution free of
/// wrap-around.
pub(crate) fn light_cone_shifts(cube: &ConfocalCube, max_shift: usize) -> (Vec<usize>, f64) {
    let (n, m) = (cube.n, cube.m);
    let (n2, m2) = (2 * n, 2 * m);
    let r = m as f64 * cube.bin_m / 2.0;
    let kr = cube.pitch * cube.pitch * m as f64 / (r * r);
    let signed = |i: usize| {
        if i < n {
            i as f64
        } else {
            i as f64 - n2 as f64
        }
    };
    let mut shift = vec![usize::MAX; n2 * n2];
    for ix in 0..n2 {
        for iy in 0..n2 {
            let (di, dj) = (signed(ix), signed(iy));
            let s = ((di * di + dj * dj) * kr).round();
            if s < max_shift.min(m2) as f64 {
                shift[ix * n2 + iy] = s as usize;
            }
        }
    }
    let ones = shift.iter().filter(|&&s| s != usize::MAX).count();
    (shift, (ones as f64).sqrt())
}

/// The linear light-cone pipeline: τ·`zp` (per depth sample), t → v, `filter(H)` in the
/// padded 3-D Fourier domain, v → t; no clipping. With `filter = H` it is the LCT forward
/// model's core Rᵀ·C·R (R the resampling, C the light-cone convolution with zero padding
/// and crop), with `filter = H*` its exact transpose Rᵀ·Cᵀ·R. `max_shift`: see
/// [`light_cone_shifts`].
pub(crate) fn light_cone_linear(
    cube: &ConfocalCube,
    zp: &[f32],
    max_shift: usize,
    filter: impl Fn(Complex32) -> Complex32 + Sync,
) -> Vec<f32> {
    let (n, m) = (cube.n, cube.m);
    let (n2, m2) = (2 * n, 2 * m);
    let kv = m + 1;
    let cells = n * n;
    let plane = n2 * n2;
    let zero = Complex32::new(0.0, 0.0);
    let i_unit = Complex32::new(0.0, 1.0);
    let rows = resampling_rows(m);
    let mut planner = FftPlanner::<f32>::new();
    let (fwd_v, inv_v) = (planner.plan_fft_forward(m2), planner.plan_fft_inverse(m2));
    let (fwd_l, inv_l) = (planner.plan_fft_forward(n2), planner.plan_fft_inverse(n2));
    let scratch_len = [&fwd_v, &inv_v, &fwd_l, &inv_l]
        .iter()
        .map(|p| p.get_inplace_scratch_len())
        .max()
        .unwrap_or(0);

    // τ·z^zpow, t → v, and the half spectrum along v: `half[cell][k]`, two cells per FFT.
    let mut half = vec![zero; cells * kv];
    half.par_chunks_mut(2 * kv)
        .zip(cube.data.par_chunks(2 * m))
        .for_each_init(
            || (vec![zero; m2], vec![zero; scratch_len]),
            |(buf, scratch), (out, src)| {
                buf.fill(zero);
                for (j, col) in src.chunks(m).enumerate() {
                    for (v, row) in rows.iter().enumerate() {
                        let s: f32 = row.iter().map(|&(c, w)| w * (col[c] * zp[c])).sum();
                        if j == 0 {
                            buf[v].re = s;
                        } else {
                            buf[v].im = s;
                        }
                    }
                }
                fwd_v.process_with_scratch(buf, scratch);
                let (a, b) = out.split_at_mut(kv);
                for k in 0..kv {
                    let (z, zc) = (buf[k], buf[(m2 - k) % m2].conj());
                    a[k] = (z + zc) * 0.5;
                    if let Some(bk) = b.get_mut(k) {
                        *bk = (z - zc) * Complex32::new(0.0, -0.5);
                    }
                }
            },
        );

    // The light-cone kernel, normalised to unit energy.
    let (shift, norm) = light_cone_shifts(cube, max_shift);
    // Its DFT along v: h(k) = e^{−2πi·k·s/2m} / norm.
    let roots: Vec<Complex32> = (0..m2)
        .map(|j| {
            let a = -2.0 * std::f64::consts::PI * j as f64 / m2 as f64;
            Complex32::new((a.cos() / norm) as f32, (a.sin() / norm) as f32)
        })
        .collect();

    // Per k: lateral FFT of data and kernel, filter, inverse lateral FFT; keep the
    // n × n region that the inverse needs: `lat[k][cell]`.
    let scale = 1.0 / (n2 * n2 * m2) as f32;
    let mut lat = vec![zero; kv * cells];
    lat.par_chunks_mut(cells).enumerate().for_each_init(
        || {
            (
                vec![zero; n * n2],
                vec![zero; plane],
                vec![zero; plane],
                vec![zero; scratch_len],
            )
        },
        |(d, h, tr, scratch), (k, out)| {
            // Kernel: rows along y, transpose, rows along x → tr = H[k_y][k_x].
            for (hv, &s) in h.iter_mut().zip(&shift) {
                *hv = if s == usize::MAX {
                    zero
                } else {
                    roots[(k * s) % m2]
                };
            }
            fwd_l.process_with_scratch(h, scratch);
            transpose_into(h, n2, n2, tr);
            fwd_l.process_with_scratch(tr, scratch);
            // Data: the n × n block zero-padded to 2n along y, rows along y (x < n only).
            for ix in 0..n {
                let row = &mut d[ix * n2..(ix + 1) * n2];
                for (iy, v) in row.iter_mut().enumerate() {
                    *v = if iy < n {
                        half[(ix * n + iy) * kv + k]
                    } else {
                        zero
                    };
                }
            }
            fwd_l.process_with_scratch(d, scratch);
            // h[k_y][x], zero-padded along x, then rows along x.
            for (iy, row) in h.chunks_exact_mut(n2).enumerate() {
                for (ix, v) in row.iter_mut().enumerate() {
                    *v = if ix < n { d[ix * n2 + iy] } else { zero };
                }
            }
            fwd_l.process_with_scratch(h, scratch);
            for (x, &hk) in h.iter_mut().zip(tr.iter()) {
                *x = *x * filter(hk) * scale;
            }
            inv_l.process_with_scratch(h, scratch);
            // Back to rows along y for x < n, inverse along y, keep y < n.
            for ix in 0..n {
                for iy in 0..n2 {
                    d[ix * n2 + iy] = h[iy * n2 + ix];
                }
            }
            inv_l.process_with_scratch(d, scratch);
            for ix in 0..n {
                out[ix * n..(ix + 1) * n].copy_from_slice(&d[ix * n2..ix * n2 + n]);
            }
        },
    );
    drop(half);

    // Inverse along v from the half spectrum (two cells per FFT), then v → t:
    // vol[t] = Σ_v mtx[v][t] · tvol[v], clipped at 0.
    let mut vol = vec![0.0f32; cells * m];
    vol.par_chunks_mut(2 * m).enumerate().for_each_init(
        || (vec![zero; m2], vec![zero; scratch_len]),
        |(buf, scratch), (p, out)| {
            let c0 = 2 * p;
            let two = out.len() > m;
            for k in 0..kv {
                let a = lat[k * cells + c0];
                let b = if two { lat[k * cells + c0 + 1] } else { zero };
                buf[k] = a + i_unit * b;
                if k > 0 && k < m {
                    buf[m2 - k] = a.conj() + i_unit * b.conj();
                }
            }
            inv_v.process_with_scratch(buf, scratch);
            for (j, o) in out.chunks_mut(m).enumerate() {
                for (v, row) in rows.iter().enumerate() {
                    let a = if j == 0 { buf[v].re } else { buf[v].im };
                    for &(c, w) in row {
                        o[c] += w * a;
                    }
                }
            }
        },
    );
    vol
}

/// `dst[j][i] = src[i][j]` for an `r × c` row-major `src`.
fn transpose_into(src: &[Complex32], r: usize, c: usize, dst: &mut [Complex32]) {
    for (i, row) in src.chunks_exact(c).take(r).enumerate() {
        for (j, &v) in row.iter().enumerate() {
            dst[j * r + i] = v;
        }
    }
}

/// [`light_cone`] the direct way (the implementation before the half-spectrum one):
/// the padded cube and the kernel cube as full complex 3-D FFTs. The fast-vs-slow
/// reference of the tests.
#[cfg(test)]
fn light_cone_reference(
    cube: &ConfocalCube,
    zpow: i32,
    filter: impl Fn(Complex32) -> Complex32 + Sync,
) -> Vec<f32> {
    use crate::fft3::fft3;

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

    /// A cube with a few bright columns and a smooth background, deterministic.
    fn test_cube(n: usize, m: usize) -> ConfocalCube {
        let data = (0..n * n * m)
            .map(|i| {
                let (cell, t) = (i / m, i % m);
                let spike = if (cell * 7 + 3) % 5 == 0 && t == (cell * 3) % m {
                    5.0
                } else {
                    0.0
                };
                spike + ((i as f32 * 0.37).sin() + 1.0) * 0.1
            })
            .collect();
        ConfocalCube {
            n,
            m,
            x0: -0.3,
            pitch: 0.6 / (n - 1) as f64,
            bin_m: 0.02,
            data,
        }
    }

    #[test]
    fn half_spectrum_light_cone_matches_the_full_complex_one() {
        // Odd and even cell counts (the last FFT carries one column), LCT's Wiener
        // filter with z⁴ and backprojection's H* with z.
        for (n, m) in [(6, 16), (5, 24), (8, 32)] {
            let cube = test_cube(n, m);
            let inv_snr = 1.0 / 0.8f32;
            let wiener = move |h: Complex32| h.conj() / (h.norm_sqr() + inv_snr);
            let adj = |h: Complex32| h.conj();
            for (zpow, fast, slow) in [
                (
                    4,
                    light_cone(&cube, 4, wiener),
                    light_cone_reference(&cube, 4, wiener),
                ),
                (
                    1,
                    light_cone(&cube, 1, adj),
                    light_cone_reference(&cube, 1, adj),
                ),
            ] {
                assert_eq!(fast.len(), slow.len());
                let peak = slow.iter().fold(0.0f32, |a, &b| a.max(b.abs()));
                let worst = fast
                    .iter()
                    .zip(&slow)
                    .fold(0.0f32, |a, (x, y)| a.max((x - y).abs()));
                assert!(peak > 0.0, "n {n} m {m} z^{zpow}: empty reference");
                assert!(
                    worst <= 1e-5 * peak,
                    "n {n} m {m} z^{zpow}: worst difference {worst:e} vs peak {peak:e}"
                );
            }
        }
    }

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
