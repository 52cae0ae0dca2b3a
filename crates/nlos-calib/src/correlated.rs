//! The wall fit's robust pose covariance from the residuals' spatial structure
//! (docs/calibration.md §3, "Coverage"), in O(n²) time and O(n) memory.
//!
//! The model: whitened path errors ε̃ = timing noise (c₀I) + a smooth field s²K̃_ℓ,
//! K̃_ij = exp(−d_ij²/(2ℓ²))/(σ_iσ_j); residuals ẽ = Mε̃ with M = I − G X Gᵀ,
//! X = (GᵀG)⁻¹ (n × k, k ≤ 4). Written out, (c₀, s²) per ℓ is a least-squares fit
//! over the pairs i ≤ j of ẽ_iẽ_j against M_ij and B_ij = (M K̃ M)_ij, which needs only
//! sums over pairs of products of M, B and ẽẽᵀ. Every such sum is a trace of k × k
//! matrices once F = K̃G and K̃ẽ are known (one pass over the pairs, no n × n matrix):
//! with S = GᵀG, W = GᵀK̃G = GᵀF, Q = FᵀF, C = XWX and B = K̃ + GCGᵀ − GXFᵀ − FXGᵀ,
//!
//!   tr B² = ΣK̃² + tr CSCS + 2 tr XWXW + 2 tr CW − 4 tr XQ − 2 tr CSXW − 2 tr CWXS + 2 tr XQXS
//!   tr MB = tr B − tr X(W + SCS − SXW − WXS),   tr M² = n − 2 tr XS + tr XSXS
//!   ẽᵀBẽ = ẽᵀK̃ẽ + (Gᵀẽ)ᵀC(Gᵀẽ) − 2(Gᵀẽ)ᵀX(Fᵀẽ),   ẽᵀMẽ = ẽᵀẽ − (Gᵀẽ)ᵀX(Gᵀẽ)
//!
//! and Σ_{i≤j} Y_ij Z_ij = (tr YZ + Σ_i Y_ii Z_ii)/2 for symmetric Y, Z. The dense
//! evaluation (n × n matrices and their products, O(n³)) is kept in the tests as the
//! reference this one is checked against. Rows are summed in parallel and added in row
//! order, so the result has the same bits at any thread count.

#![allow(clippy::needless_range_loop)] // k × k index algebra reads better with indices

use crate::wall::{ResidualModel, RANSAC_DOMAIN};
use rand::RngExt;
use rayon::prelude::*;

/// The correlation lengths tried, in units of the scan's spacing. The pass over pairs
/// evaluates exp(−a/f²) for all of them from two exponentials: f = 8 → 4 → 2 → 1 → ½
/// and f = 6 → 3 → 1.5 → 0.75 each raise the previous to the 4th power.
const ELL_FACTORS: [f64; 9] = [0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0];
/// Seeded white-residual draws behind the significance test of the correlated part.
const DRAWS: usize = 200;
/// Rows per parallel block of the significance test (fixed: the bits do not depend on
/// the thread count).
const ROW_BLOCK: usize = 32;

/// One scan spot of the fit: the whitened gradient g_i = ∂L̂_i/∂q / σ_i (the first `np`
/// entries used), the whitened residual ẽ_i, its in-plane position (metres) and σ_i.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Spot {
    pub g: [f64; 4],
    pub e: f64,
    pub pos: (f64, f64),
    pub sigma: f64,
}

/// `k × k` row-major helpers (k ≤ 4).
fn mul(a: &[f64], b: &[f64], k: usize) -> Vec<f64> {
    (0..k * k)
        .map(|rc| (0..k).map(|x| a[rc / k * k + x] * b[x * k + rc % k]).sum())
        .collect()
}
/// tr(AB).
fn tr2(a: &[f64], b: &[f64], k: usize) -> f64 {
    (0..k)
        .map(|r| (0..k).map(|c| a[r * k + c] * b[c * k + r]).sum::<f64>())
        .sum()
}
/// uᵀ A v.
fn quad(u: &[f64], a: &[f64], v: &[f64], k: usize) -> f64 {
    (0..k)
        .map(|r| u[r] * (0..k).map(|c| a[r * k + c] * v[c]).sum::<f64>())
        .sum()
}
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
/// Σ aᵢbᵢ with four running sums (vectorisable; a fixed order, so fixed bits).
fn dot4(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut s = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            s[l] += x[l] * y[l];
        }
    }
    (s[0] + s[1]) + (s[2] + s[3]) + dot(ra, rb)
}

/// Pose covariance (k × k, row-major, k = `np`) from the residuals' spatial structure
/// and the fitted [`ResidualModel`]; `inv` is (GᵀG)⁻¹ as the fit inverted it. `None`
/// with fewer than 2(k + 2) spots or no usable spacing.
pub(crate) fn correlated_covariance(
    spots: &[Spot],
    inv: &[f64],
    np: usize,
    seed: u64,
) -> Option<(Vec<f64>, ResidualModel)> {
    let n = spots.len();
    if n < 2 * (np + 2) {
        return None;
    }
    let d2 = |i: usize, j: usize| {
        let (p, q) = (spots[i].pos, spots[j].pos);
        (p.0 - q.0).powi(2) + (p.1 - q.1).powi(2)
    };
    // Median nearest-neighbour distance: the scan's spacing, the unit of the ℓ grid.
    let mut nn: Vec<f64> = (0..n)
        .into_par_iter()
        .map(|i| {
            (0..n)
                .filter(|&j| j != i)
                .map(|j| d2(i, j))
                .fold(f64::INFINITY, f64::min)
                .sqrt()
        })
        .collect();
    nn.sort_by(f64::total_cmp);
    let spacing = nn[n / 2];
    if !(spacing.is_finite() && spacing > 0.0) {
        return None;
    }
    let k = np;
    let g = |i: usize| &spots[i].g[..k];
    let e: Vec<f64> = spots.iter().map(|s| s.e).collect();
    // X symmetrised (the inverse is symmetric up to rounding).
    let x: Vec<f64> = (0..k * k)
        .map(|rc| 0.5 * (inv[rc] + inv[rc % k * k + rc / k]))
        .collect();
    let xg: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..k).map(|r| dot(&x[r * k..(r + 1) * k], g(i))).collect())
        .collect();
    let mut s = vec![0.0; k * k];
    let mut ge = vec![0.0; k];
    for i in 0..n {
        for r in 0..k {
            ge[r] += g(i)[r] * e[i];
            for c in 0..k {
                s[r * k + c] += g(i)[r] * g(i)[c];
            }
        }
    }
    let m_diag: Vec<f64> = (0..n).map(|i| 1.0 - dot(g(i), &xg[i])).collect();
    let xs = mul(&x, &s, k);
    let tr_m2 = n as f64 - 2.0 * tr2(&x, &s, k) + tr2(&xs, &xs, k);
    let ee: f64 = e.iter().map(|v| v * v).sum();
    let e_m_e = ee - quad(&ge, &x, &ge, k);
    let s00 = 0.5 * (tr_m2 + m_diag.iter().map(|m| m * m).sum::<f64>());
    let y0 = 0.5 * (e_m_e + (0..n).map(|i| m_diag[i] * e[i] * e[i]).sum::<f64>());
    let yy = 0.5 * (ee * ee + e.iter().map(|v| v.powi(4)).sum::<f64>());

    // One pass over all pairs for every ℓ: per row i and factor f, (K̃G)_i (k values),
    // (K̃ẽ)_i and Σ_j K̃_ij².
    let inv2s2 = 1.0 / (2.0 * spacing * spacing);
    let rows: Vec<[[f64; 6]; 9]> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut acc = [[0.0f64; 6]; 9];
            for j in 0..n {
                let a = d2(i, j) * inv2s2;
                let mut kv = [0.0f64; 9];
                // Chains of 4th powers: exp(−a/64) → /16 → /4 → /1 → ·4, and
                // exp(−a/36) → /9 → ·4/9 → ·16/9 (indices of ELL_FACTORS).
                let p4 = |v: f64| (v * v) * (v * v);
                kv[8] = (-a / 64.0).exp();
                kv[6] = p4(kv[8]);
                kv[4] = p4(kv[6]);
                kv[2] = p4(kv[4]);
                kv[0] = p4(kv[2]);
                kv[7] = (-a / 36.0).exp();
                kv[5] = p4(kv[7]);
                kv[3] = p4(kv[5]);
                kv[1] = p4(kv[3]);
                let w = 1.0 / (spots[i].sigma * spots[j].sigma);
                let gj = g(j);
                for (f, row) in acc.iter_mut().enumerate() {
                    let kij = kv[f] * w;
                    for c in 0..k {
                        row[c] += kij * gj[c];
                    }
                    row[4] += kij * e[j];
                    row[5] += kij * kij;
                }
            }
            acc
        })
        .collect();

    let mut best: Option<(f64, f64, f64, usize, Vec<f64>)> = None;
    for fi in 0..ELL_FACTORS.len() {
        let fr = |i: usize| &rows[i][fi][..k];
        let mut w = vec![0.0; k * k];
        let mut q = vec![0.0; k * k];
        let mut fe = vec![0.0; k];
        let (mut eke, mut k2) = (0.0, 0.0);
        for i in 0..n {
            let fi_ = fr(i);
            for r in 0..k {
                fe[r] += fi_[r] * e[i];
                for c in 0..k {
                    w[r * k + c] += g(i)[r] * fi_[c];
                    q[r * k + c] += fi_[r] * fi_[c];
                }
            }
            eke += e[i] * rows[i][fi][4];
            k2 += rows[i][fi][5];
        }
        let w: Vec<f64> = (0..k * k)
            .map(|rc| 0.5 * (w[rc] + w[rc % k * k + rc / k]))
            .collect();
        let c = mul(&mul(&x, &w, k), &x, k);
        // B_ii = K̃_ii + g_iᵀCg_i − 2 (Xg_i)·F_i.
        let b_diag: Vec<f64> = (0..n)
            .map(|i| {
                1.0 / (spots[i].sigma * spots[i].sigma) + quad(g(i), &c, g(i), k)
                    - 2.0 * dot(&xg[i], fr(i))
            })
            .collect();
        let (xw, cs, xq) = (mul(&x, &w, k), mul(&c, &s, k), mul(&x, &q, k));
        let tr_b2 = k2 + tr2(&cs, &cs, k) + 2.0 * tr2(&xw, &xw, k) + 2.0 * tr2(&c, &w, k)
            - 4.0 * tr2(&x, &q, k)
            - 2.0 * tr2(&cs, &xw, k)
            - 2.0 * tr2(&mul(&c, &w, k), &xs, k)
            + 2.0 * tr2(&xq, &xs, k);
        // GᵀBG = W + SCS − SXW − WXS.
        let (scs, sxw, wxs) = (
            mul(&mul(&s, &c, k), &s, k),
            mul(&s, &xw, k),
            mul(&w, &xs, k),
        );
        let gbg: Vec<f64> = (0..k * k)
            .map(|rc| w[rc] + scs[rc] - sxw[rc] - wxs[rc])
            .collect();
        let tr_b: f64 = b_diag.iter().sum();
        let tr_mb = tr_b - tr2(&x, &gbg, k);
        let e_b_e = eke + quad(&ge, &c, &ge, k) - 2.0 * quad(&ge, &x, &fe, k);
        let s01 = 0.5 * (tr_mb + (0..n).map(|i| m_diag[i] * b_diag[i]).sum::<f64>());
        let s11 = 0.5 * (tr_b2 + b_diag.iter().map(|b| b * b).sum::<f64>());
        let y1 = 0.5 * (e_b_e + (0..n).map(|i| b_diag[i] * e[i] * e[i]).sum::<f64>());
        let det = s00 * s11 - s01 * s01;
        let (mut c0, mut s2) = if det.abs() > 1e-300 {
            ((y0 * s11 - y1 * s01) / det, (y1 * s00 - y0 * s01) / det)
        } else {
            (y0 / s00, 0.0)
        };
        if s2 < 0.0 {
            s2 = 0.0;
            c0 = y0 / s00;
        }
        if c0 < 1.0 {
            c0 = 1.0;
            s2 = ((y1 - s01) / s11).max(0.0);
        }
        let ss =
            yy - 2.0 * (c0 * y0 + s2 * y1) + c0 * c0 * s00 + 2.0 * c0 * s2 * s01 + s2 * s2 * s11;
        if best.as_ref().is_none_or(|b| ss < b.0) {
            best = Some((ss, c0, s2, fi, w));
        }
    }
    let (_, c0, mut s2, fi, w_best) = best?;
    let ell = ELL_FACTORS[fi] * spacing;

    // Is the correlation real? T = ẽᵀRẽ/ẽᵀẽ with R_ij = exp(−d²/(2ℓ²)) (i ≠ j), against
    // its distribution for white residuals ẽ = Mz, z ~ N(0, I) (200 seeded draws): the
    // correlated part is kept only when T is beyond the 95th percentile, so that white
    // noise (timing, binning) is not mistaken for structure and over-covered.
    let mut rng = nlos_core::rng::stream(seed, RANSAC_DOMAIN, 1);
    let mut vs: Vec<f64> = Vec::with_capacity((DRAWS + 1) * n);
    vs.extend_from_slice(&e);
    for _ in 0..DRAWS {
        let z: Vec<f64> = (0..n)
            .map(|_| {
                // Box–Muller.
                let (u1, u2): (f64, f64) = (rng.random(), rng.random());
                (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
            })
            .collect();
        // Mz = z − G X Gᵀz.
        let mut gz = vec![0.0; k];
        for (i, zi) in z.iter().enumerate() {
            for r in 0..k {
                gz[r] += g(i)[r] * zi;
            }
        }
        vs.extend((0..n).map(|i| z[i] - dot(&xg[i], &gz)));
    }
    let nv = DRAWS + 1;
    let inv2l2 = 1.0 / (2.0 * ell * ell);
    // Σ_{i≠j} v_i R_ij v_j = 2 Σ_i v_i Σ_{j>i} R_ij v_j, for all vectors at once.
    let parts: Vec<Vec<f64>> = (0..n.div_ceil(ROW_BLOCK))
        .into_par_iter()
        .map(|b| {
            let (lo, hi) = (b * ROW_BLOCK, ((b + 1) * ROW_BLOCK).min(n));
            let rrows: Vec<Vec<f64>> = (lo..hi)
                .map(|i| (i + 1..n).map(|j| (-d2(i, j) * inv2l2).exp()).collect())
                .collect();
            (0..nv)
                .map(|v| {
                    let vv = &vs[v * n..(v + 1) * n];
                    (lo..hi)
                        .map(|i| vv[i] * dot4(&rrows[i - lo], &vv[i + 1..]))
                        .sum::<f64>()
                })
                .collect()
        })
        .collect();
    let stat = |v: usize| -> f64 {
        let num: f64 = 2.0 * parts.iter().map(|p| p[v]).sum::<f64>();
        let vv = &vs[v * n..(v + 1) * n];
        num / vv.iter().map(|x| x * x).sum::<f64>().max(1e-300)
    };
    let observed = stat(0);
    let above = (1..nv).filter(|&v| stat(v) >= observed).count();
    if (above as f64) / (DRAWS as f64) > 0.05 {
        s2 = 0.0;
    }
    let c0 = if s2 == 0.0 {
        // White only: c₀ = ẽᵀẽ / tr(M) = χ²/dof (floored at 1).
        (ee / (n - np) as f64).max(1.0)
    } else {
        c0
    };
    // Cov = A⁻¹ Gᵀ (c₀ I + s² K̃) G A⁻¹ = A⁻¹ (c₀ S + s² W) A⁻¹.
    let meat: Vec<f64> = (0..k * k).map(|rc| c0 * s[rc] + s2 * w_best[rc]).collect();
    let out = mul(&mul(inv, &meat, k), inv, k);
    let model = ResidualModel {
        white_scale: c0,
        correlated_rms_m: s2.sqrt(),
        correlation_length_m: ell,
    };
    out.iter().all(|v| v.is_finite()).then_some((out, model))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// The evaluation this module replaces, kept as the slow reference: the n × n
    /// matrices M, K̃_ℓ and M K̃ M formed and multiplied (O(n³) per ℓ), the significance
    /// statistic re-evaluated pair by pair for every draw.
    fn dense_reference(
        spots: &[Spot],
        inv: &[f64],
        np: usize,
        seed: u64,
    ) -> Option<(Vec<f64>, ResidualModel)> {
        let n = spots.len();
        if n < 2 * (np + 2) {
            return None;
        }
        let pos: Vec<(f64, f64)> = spots.iter().map(|s| s.pos).collect();
        let sig: Vec<f64> = spots.iter().map(|s| s.sigma).collect();
        let e: Vec<f64> = spots.iter().map(|s| s.e).collect();
        let d2 = |i: usize, j: usize| (pos[i].0 - pos[j].0).powi(2) + (pos[i].1 - pos[j].1).powi(2);
        // Median nearest-neighbour distance: the scan's spacing, the unit of the ℓ grid.
        let mut nn: Vec<f64> = (0..n)
            .map(|i| {
                (0..n)
                    .filter(|&j| j != i)
                    .map(|j| d2(i, j))
                    .fold(f64::INFINITY, f64::min)
                    .sqrt()
            })
            .collect();
        nn.sort_by(f64::total_cmp);
        let spacing = nn[n / 2];
        if !(spacing.is_finite() && spacing > 0.0) {
            return None;
        }
        // M = I − G A⁻¹ Gᵀ.
        let ai = inv;
        let g = |r: usize, k: usize| spots[r].g[k];
        let mut m = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                let mut h = 0.0;
                for x in 0..np {
                    for y in 0..np {
                        h += g(i, x) * ai[x * np + y] * g(j, y);
                    }
                }
                m[i * n + j] = f64::from(u8::from(i == j)) - h;
            }
        }
        let mkm = |k: &[f64]| -> Vec<f64> {
            let mut t = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    t[i * n + j] = (0..n).map(|x| m[i * n + x] * k[x * n + j]).sum();
                }
            }
            let mut out = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    out[i * n + j] = (0..n).map(|x| t[i * n + x] * m[x * n + j]).sum();
                }
            }
            out
        };
        let kern = |ell: f64| -> Vec<f64> {
            let mut k = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    k[i * n + j] = (-d2(i, j) / (2.0 * ell * ell)).exp() / (sig[i] * sig[j]);
                }
            }
            k
        };
        let mut best: Option<(f64, f64, f64, f64, Vec<f64>)> = None;
        for f in [0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0] {
            let ell = f * spacing;
            let k = kern(ell);
            let b1 = mkm(&k);
            // Least squares of Y = ẽẽᵀ on (M, M K̃ M) over i ≤ j.
            let (mut s00, mut s01, mut s11, mut y0, mut y1, mut yy) =
                (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
            for i in 0..n {
                for j in i..n {
                    let (a0, a1, y) = (m[i * n + j], b1[i * n + j], e[i] * e[j]);
                    s00 += a0 * a0;
                    s01 += a0 * a1;
                    s11 += a1 * a1;
                    y0 += a0 * y;
                    y1 += a1 * y;
                    yy += y * y;
                }
            }
            let det = s00 * s11 - s01 * s01;
            let (mut c0, mut s2) = if det.abs() > 1e-300 {
                ((y0 * s11 - y1 * s01) / det, (y1 * s00 - y0 * s01) / det)
            } else {
                (y0 / s00, 0.0)
            };
            if s2 < 0.0 {
                s2 = 0.0;
                c0 = y0 / s00;
            }
            if c0 < 1.0 {
                c0 = 1.0;
                s2 = ((y1 - s01) / s11).max(0.0);
            }
            let ss = yy - 2.0 * (c0 * y0 + s2 * y1)
                + c0 * c0 * s00
                + 2.0 * c0 * s2 * s01
                + s2 * s2 * s11;
            if best.as_ref().is_none_or(|b| ss < b.0) {
                best = Some((ss, c0, s2, ell, k));
            }
        }
        let (_, c0, mut s2, ell, k) = best?;
        // Is the correlation real? T = ẽᵀRẽ/ẽᵀẽ with R_ij = exp(−d²/(2ℓ²)) (i ≠ j), against
        // its distribution for white residuals ẽ = Mz, z ~ N(0, I) (200 seeded draws): the
        // correlated part is kept only when T is beyond the 95th percentile, so that white
        // noise (timing, binning) is not mistaken for structure and over-covered.
        let corr = |i: usize, j: usize| {
            if i == j {
                0.0
            } else {
                (-d2(i, j) / (2.0 * ell * ell)).exp()
            }
        };
        let stat = |v: &[f64]| -> f64 {
            let mut num = 0.0;
            for i in 0..n {
                for j in 0..n {
                    num += v[i] * corr(i, j) * v[j];
                }
            }
            num / v.iter().map(|x| x * x).sum::<f64>().max(1e-300)
        };
        let observed = stat(&e);
        let mut rng = nlos_core::rng::stream(seed, RANSAC_DOMAIN, 1);
        let mut above = 0usize;
        let draws = 200;
        for _ in 0..draws {
            let z: Vec<f64> = (0..n)
                .map(|_| {
                    // Box–Muller.
                    let (u1, u2): (f64, f64) = (rng.random(), rng.random());
                    (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
                })
                .collect();
            let mz: Vec<f64> = (0..n)
                .map(|i| (0..n).map(|j| m[i * n + j] * z[j]).sum())
                .collect();
            above += usize::from(stat(&mz) >= observed);
        }
        if (above as f64) / (draws as f64) > 0.05 {
            s2 = 0.0;
        }
        let c0 = if s2 == 0.0 {
            // White only: c₀ = ẽᵀẽ / tr(M) = χ²/dof (floored at 1).
            (e.iter().map(|x| x * x).sum::<f64>() / (n - np) as f64).max(1.0)
        } else {
            c0
        };
        // Cov = A⁻¹ Gᵀ (c₀ I + s² K̃) G A⁻¹.
        let mut meat = vec![0.0; np * np];
        for i in 0..n {
            for j in 0..n {
                let kij = s2 * k[i * n + j] + if i == j { c0 } else { 0.0 };
                if kij == 0.0 {
                    continue;
                }
                for x in 0..np {
                    for y in 0..np {
                        meat[x * np + y] += g(i, x) * kij * g(j, y);
                    }
                }
            }
        }
        let mut out = vec![0.0; np * np];
        for r_ in 0..np {
            for c in 0..np {
                let mut v = 0.0;
                for x in 0..np {
                    for y in 0..np {
                        v += ai[r_ * np + x] * meat[x * np + y] * ai[y * np + c];
                    }
                }
                out[r_ * np + c] = v;
            }
        }
        let model = ResidualModel {
            white_scale: c0,
            correlated_rms_m: s2.sqrt(),
            correlation_length_m: ell,
        };
        out.iter().all(|v| v.is_finite()).then_some((out, model))
    }

    /// A jittered `side × side` scan over ±0.2 m with whitened gradients of a plane-like
    /// fit (two tilts, an offset, optionally δ; the offset's gradient varies over the scan
    /// by 12 %, as 2/cos θ does over ±0.36 rad, so δ is as nearly degenerate with it as in
    /// a real fit) and residuals ẽ = M(a·z + field/σ): white
    /// noise of scale `a` plus a smooth field of amplitude `field` σ.
    fn scan(side: usize, np: usize, a: f64, field: f64, seed: u64) -> (Vec<Spot>, Vec<f64>) {
        let mut rng = nlos_core::rng::stream(seed, 0xC0DE, 0);
        let mut spots = Vec::new();
        for i in 0..side {
            for j in 0..side {
                let f = |k: usize| (k as f64 / (side - 1) as f64 * 2.0 - 1.0) * 0.2;
                let u = f(i) + 0.004 * (rng.random::<f64>() - 0.5);
                let v = f(j) + 0.004 * (rng.random::<f64>() - 0.5);
                let sigma = 1e-3 * (1.0 + 0.3 * rng.random::<f64>());
                let g = [
                    1.2 * (u + 0.1 * v * v) / sigma,
                    1.2 * v / sigma,
                    (2.0 + 3.0 * (u * u + v * v)) / sigma,
                    if np == 4 { 1.0 / sigma } else { 0.0 },
                ];
                let (u1, u2): (f64, f64) = (rng.random(), rng.random());
                let z = (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                let smooth = field * ((u / 0.08 + 0.3).sin() * (v / 0.1).cos());
                spots.push(Spot {
                    g,
                    e: a * z + smooth,
                    pos: (u, v),
                    sigma,
                });
            }
        }
        let mut s = vec![0.0; np * np];
        for sp in &spots {
            for r in 0..np {
                for c in 0..np {
                    s[r * np + c] += sp.g[r] * sp.g[c];
                }
            }
        }
        let inv = nlos_core::numerics::invert_spd(&s, np).unwrap();
        // Project out what the fit absorbs: ẽ = (I − G A⁻¹ Gᵀ) ẽ_raw.
        let mut ge = vec![0.0; np];
        for sp in &spots {
            for r in 0..np {
                ge[r] += sp.g[r] * sp.e;
            }
        }
        let h: Vec<f64> = (0..np)
            .map(|r| dot(&inv[r * np..(r + 1) * np], &ge))
            .collect();
        for sp in &mut spots {
            sp.e -= dot(&sp.g[..np], &h);
        }
        (spots, inv)
    }

    #[test]
    fn the_pairwise_sums_give_the_dense_covariance_and_residual_model() {
        // (side, k, white scale, field in σ): a correlated field kept, with δ, white
        // noise above the timing σ, and white noise below it (c₀ floored at 1).
        let cases = [
            (12, 3, 1.0, 3.0),
            (16, 4, 1.0, 3.0),
            (16, 3, 1.3, 0.0),
            (12, 4, 0.5, 0.0),
            (16, 3, 0.5, 1.0),
        ];
        for (ci, &(side, np, a, field)) in cases.iter().enumerate() {
            let (spots, inv) = scan(side, np, a, field, ci as u64);
            let (fast, fm) = correlated_covariance(&spots, &inv, np, 7).unwrap();
            let (slow, sm) = dense_reference(&spots, &inv, np, 7).unwrap();
            println!("case {ci}: fast {fm:?}\n        dense {sm:?}");
            assert_eq!(
                fm.correlation_length_m, sm.correlation_length_m,
                "case {ci}"
            );
            assert_eq!(
                fm.correlated_rms_m == 0.0,
                sm.correlated_rms_m == 0.0,
                "case {ci}"
            );
            let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-300);
            assert!(rel(fm.white_scale, sm.white_scale) < 1e-9, "case {ci}");
            assert!(
                (fm.correlated_rms_m - sm.correlated_rms_m).abs()
                    < 1e-9 * sm.correlated_rms_m.max(1.0),
                "case {ci}"
            );
            let scale = (0..np).map(|r| slow[r * np + r].abs()).fold(0.0, f64::max);
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(x, y)| (x - y).abs() / scale)
                .fold(0.0, f64::max);
            println!("        covariance: largest difference {worst:.1e} of the largest variance");
            assert!(worst < 1e-9, "case {ci}: {fast:?} vs {slow:?}");
        }
    }

    #[test]
    fn the_covariance_has_the_same_bits_at_one_two_and_three_threads() {
        let (spots, inv) = scan(16, 3, 1.0, 3.0, 11);
        let run = |t: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap();
            let (c, m) = pool.install(|| correlated_covariance(&spots, &inv, 3, 7).unwrap());
            (
                c.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                [m.white_scale, m.correlated_rms_m, m.correlation_length_m].map(f64::to_bits),
            )
        };
        let one = run(1);
        for t in [2, 3] {
            assert_eq!(run(t), one, "{t} threads");
        }
    }
}
