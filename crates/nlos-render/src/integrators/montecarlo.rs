//! The Monte Carlo integrator of Eq. S13: area sampling of the hidden surfaces with
//! next-event connections to l and s, optionally continued through inter-reflections.
//!
//! * Sampling: a hidden triangle with probability ∝ area, then a uniform point on it, so
//!   pdf_A = 1/A_total and a sample's estimate is Γ(s) f g v · A_total (Eq. S13, S15).
//! * Randomness: transient k draws from `rng::stream(seed, PATH_SAMPLING, k)`; samples
//!   run in batches of [`BATCH`] (progressive accumulation, one stream per transient), so
//!   the result does not depend on threads.
//! * Temporal footprint: every connection is splatted with a unit-area tent of half-width
//!   one bin (linear interpolation between the two nearest bin centres). It preserves the
//!   mean arrival time and the energy, and a flat surface gives no comb.
//! * Standard error: per bin, from the per-sample sums of x and x²:
//!   se_b = sqrt((Σx²/N − (Σx/N)²)/(N − 1)); likewise for each transient's total.
//! * Inter-reflection (`terms.interreflection`, `max_bounces` = hidden-surface bounces):
//!   from p1 the path continues by cosine sampling about the normal on the side light
//!   arrived from (pdf cosθ/π, so the throughput gains f·π), the closest hit p2 must be a
//!   hidden surface (the wall ends the path), and at every vertex p_k (k ≥ 2) a next-event
//!   connection to s adds f(p_k) (ω_p→s·n_p)(ω_s→p·n_s) v / |p_k−s|² at path
//!   |p1−l| + Σ|p_i−p_i+1| + |s−p_k|. The single-bounce part is also kept separately.

use crate::kit::{Accumulator, Pair, Prepared, TransientResult};
use crate::world::Sampling;
use glam::DVec3;
use nlos_core::rng;
use rand::Rng;
use std::f64::consts::PI;

/// Samples per progressive batch.
pub const BATCH: u64 = 1024;

#[inline]
fn uniform(r: &mut impl Rng) -> f64 {
    (r.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Per-sample deposits, merged per bin for the x² sums.
struct SampleBins {
    list: Vec<(i64, f64)>,
}

impl SampleBins {
    fn push(&mut self, i: i64, w: f64) {
        if let Some(e) = self.list.iter_mut().find(|e| e.0 == i) {
            e.1 += w;
        } else {
            self.list.push((i, w));
        }
    }
}

/// An orthonormal basis (t, b) around unit n.
#[inline]
fn basis(n: DVec3) -> (DVec3, DVec3) {
    let sign = 1f64.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (
        DVec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        DVec3::new(b, sign + n.y * n.y * a, -n.y),
    )
}

/// Stratified replicates per transient (fewer when there are fewer samples).
pub const REPLICATES: u64 = 16;

/// The per-transient sampling state shared by both sampling plans.
struct Sampler<'p, 'a, R: Rng> {
    prep: &'p Prepared<'a>,
    pair: Pair,
    cdf: Vec<f64>,
    a_total: f64,
    multi: bool,
    max_bounces: u32,
    rng: R,
    acc: Accumulator,
    single: Option<Accumulator>,
    sb: SampleBins,
    rays: u64,
    cont_rays: u64,
}

impl<R: Rng> Sampler<'_, '_, R> {
    /// One area sample: the triangle holding CDF position `x` ∈ [0, A_total) (∝ area),
    /// then the uniform point (u1, u2) on it (√-parametrisation). Deposits the sample's
    /// estimate, leaves its per-bin parts in `sb` and returns its total.
    fn sample(&mut self, x: f64, u1: f64, u2: f64) -> f64 {
        let prep = self.prep;
        let pair = self.pair;
        let (t0, inv_bin) = (prep.time.t_start_m, 1.0 / prep.time.bin_width_m);
        self.sb.list.clear();
        let mut sample_total = 0.0;
        let ti = self
            .cdf
            .partition_point(|&c| c <= x)
            .min(self.cdf.len() - 1);
        let tri = &prep.hidden[ti];
        let su = u1.sqrt();
        let p = tri.v[0] * (1.0 - su) + tri.v[1] * (su * (1.0 - u2)) + tri.v[2] * (su * u2);
        // Two-sided: the normal facing l.
        let n = if tri.n.dot(pair.l - p) >= 0.0 {
            tri.n
        } else {
            -tri.n
        };
        let vis_on = prep.terms.visibility;
        // Single bounce: Γ f g v A_total.
        let w = pair.gamma * prep.integrand(&pair, p, n, &tri.material) * self.a_total;
        let mut lit: Option<bool> = None;
        if w > 0.0 {
            let vl = !vis_on || {
                self.rays += 1;
                prep.occ.visible(pair.l, p)
            };
            lit = Some(vl);
            let vs = vl
                && (pair.same_point || !vis_on || {
                    self.rays += 1;
                    prep.occ.visible(pair.s, p)
                });
            if vs {
                let u = (prep.path(&pair, p) - t0) * inv_bin;
                let sb = &mut self.sb;
                self.acc.deposit_tent(u, w, &mut |i, x| sb.push(i, x));
                if let Some(s) = self.single.as_mut() {
                    s.deposit_tent(u, w, &mut |_, _| {});
                }
                sample_total += w;
            }
        }
        if self.multi {
            let cos_l = (p - pair.l).normalize().dot(pair.nl);
            if cos_l > 0.0 && n.dot(pair.l - p) > 0.0 {
                let is_lit = match lit {
                    Some(v) => v,
                    None => {
                        !vis_on || {
                            self.rays += 1;
                            prep.occ.visible(pair.l, p)
                        }
                    }
                };
                if is_lit {
                    sample_total += continue_path(
                        prep,
                        &pair,
                        p,
                        n,
                        ti,
                        self.a_total,
                        self.max_bounces,
                        &mut self.rng,
                        &mut self.acc,
                        &mut self.sb,
                        &mut self.rays,
                        &mut self.cont_rays,
                    );
                }
            }
        }
        sample_total
    }
}

/// Eq. S13 for transient `k` by Monte Carlo.
///
/// [`Sampling::Independent`]: i.i.d. samples, standard errors from the per-sample sums of
/// x and x². [`Sampling::Stratified`]: the samples form up to [`REPLICATES`] independent
/// replicates, each a stratified sample of the area CDF (replicate r of n_r samples puts
/// sample i at x = (i + ξ)/n_r · A_total; the hidden triangles are in Morton order, so a
/// stratum is a small patch of surface). Each replicate is unbiased, the estimate is the
/// mean over all samples, and the standard errors come from the spread of the replicate
/// means: se² = Σ_r (m_r − m̄)² / (R (R − 1)) (equal-size replicates; sizes differ by at
/// most one sample).
pub(crate) fn render_transient(
    prep: &Prepared,
    k: usize,
    spp: u64,
    max_bounces: u32,
    sampling: Sampling,
) -> TransientResult {
    let bins = prep.time.bins;
    let multi = prep.terms.interreflection && max_bounces >= 2;
    // Area CDF over hidden triangles.
    let mut cdf = Vec::with_capacity(prep.hidden.len());
    let mut a_total = 0.0;
    for t in &prep.hidden {
        a_total += t.area;
        cdf.push(a_total);
    }
    let mut s = Sampler {
        prep,
        pair: prep.pair(k),
        cdf,
        a_total,
        multi,
        max_bounces,
        rng: rng::stream(prep.seed, rng::domain::PATH_SAMPLING, k as u64),
        acc: Accumulator::new(bins),
        single: multi.then(|| Accumulator::new(bins)),
        sb: SampleBins {
            list: Vec::with_capacity(16),
        },
        rays: 0,
        cont_rays: 0,
    };
    let nf = spp as f64;
    let se_of = |mean: f64, s2: f64| {
        if spp < 2 {
            0.0
        } else {
            ((s2 / nf - mean * mean).max(0.0) / (nf - 1.0)).sqrt()
        }
    };
    let (std_error, total_std_error): (Vec<f64>, f64) = match sampling {
        Sampling::Independent => {
            let mut sum2 = vec![0.0f64; bins];
            let (mut tot1, mut tot2) = (0.0f64, 0.0f64);
            let mut draws: Vec<(f64, f64, f64)> = Vec::with_capacity(BATCH as usize);
            let mut remaining = if a_total > 0.0 { spp } else { 0 };
            while remaining > 0 {
                let batch = remaining.min(BATCH);
                remaining -= batch;
                // Draw the batch's triangle choices and points first, then visit them in
                // triangle order (the triangles are spatially sorted): the same i.i.d.
                // samples, coherent memory access and shadow rays.
                draws.clear();
                for _ in 0..batch {
                    let x = uniform(&mut s.rng) * a_total;
                    draws.push((x, uniform(&mut s.rng), uniform(&mut s.rng)));
                }
                draws.sort_by(|a, b| a.0.total_cmp(&b.0));
                for &(x, u1, u2) in &draws {
                    let sample_total = s.sample(x, u1, u2);
                    for &(i, x) in &s.sb.list {
                        if i >= 0 && (i as usize) < bins {
                            sum2[i as usize] += x * x;
                        }
                    }
                    tot1 += sample_total;
                    tot2 += sample_total * sample_total;
                }
            }
            let means = s.acc.bins.iter().map(|&v| v * (1.0 / nf));
            (
                means.zip(&sum2).map(|(m, &s2)| se_of(m, s2)).collect(),
                se_of(tot1 / nf, tot2),
            )
        }
        Sampling::Stratified => {
            let r = REPLICATES.min(spp).max(1);
            // Per replicate: its per-bin sums, then Σ_r m_r and Σ_r m_r² per bin.
            let mut rep = Accumulator::new(bins);
            let (mut m1, mut m2) = (vec![0.0f64; bins], vec![0.0f64; bins]);
            let (mut t1, mut t2) = (0.0f64, 0.0f64);
            for ri in 0..r {
                let n_r = spp / r + u64::from(ri < spp % r);
                let mut total = 0.0;
                rep.bins.iter_mut().for_each(|v| *v = 0.0);
                let inv_n = 1.0 / n_r as f64;
                for i in 0..n_r {
                    if a_total <= 0.0 {
                        break;
                    }
                    let x = ((i as f64 + uniform(&mut s.rng)) * inv_n * a_total).min(a_total);
                    let (u1, u2) = (uniform(&mut s.rng), uniform(&mut s.rng));
                    total += s.sample(x, u1, u2);
                    for &(i, x) in &s.sb.list {
                        if i >= 0 && (i as usize) < bins {
                            rep.bins[i as usize] += x;
                        }
                    }
                }
                for ((a, b), &v) in m1.iter_mut().zip(m2.iter_mut()).zip(&rep.bins) {
                    let m = v * inv_n;
                    *a += m;
                    *b += m * m;
                }
                t1 += total * inv_n;
                t2 += (total * inv_n).powi(2);
            }
            let rf = r as f64;
            let se_r = |a: f64, b: f64| {
                if r < 2 {
                    0.0
                } else {
                    ((b - a * a / rf).max(0.0) / (rf * (rf - 1.0))).sqrt()
                }
            };
            (
                m1.iter().zip(&m2).map(|(&a, &b)| se_r(a, b)).collect(),
                se_r(t1, t2),
            )
        }
    };

    // Means: divide sums by N.
    let scale = 1.0 / nf;
    let mut acc = s.acc;
    for v in acc.bins.iter_mut() {
        *v *= scale;
    }
    acc.before *= scale;
    acc.after *= scale;
    let three_bounce = s.single.map(|mut a| {
        a.bins.iter_mut().for_each(|v| *v *= scale);
        a.bins
    });
    TransientResult {
        acc,
        three_bounce,
        std_error: Some(std_error),
        total_std_error,
        shadow_rays: s.rays,
        continuation_rays: s.cont_rays,
        paths: spp,
        depth_map_decisions: 0,
    }
}

/// Continues an area-sampled, lit vertex p1 through hidden-surface inter-reflections and
/// returns the sample's added estimate. Throughput at p1 (Eq. S4 with pdf_A = 1/A_total):
/// β = Γ (ω_p→l·n_p)(ω_l→p·n_l)/|l−p|² · A_total; each cosine-sampled bounce multiplies β by
/// f·π (the pdf cosθ/π cancels the geometry term of the area measure).
#[allow(clippy::too_many_arguments)]
fn continue_path(
    prep: &Prepared,
    pair: &Pair,
    p1: DVec3,
    n1: DVec3,
    t1: usize,
    a_total: f64,
    max_bounces: u32,
    rng: &mut impl Rng,
    acc: &mut Accumulator,
    sb: &mut SampleBins,
    rays: &mut u64,
    cont_rays: &mut u64,
) -> f64 {
    let t = &prep.terms;
    let pick = |on: bool, v: f64| if on { v } else { 1.0 };
    let dl = pair.l - p1;
    let rl2 = dl.length_squared();
    let wl = dl / rl2.sqrt();
    let mut beta = pair.gamma
        * pick(t.object_cos_laser, n1.dot(wl))
        * pick(t.wall_cos_laser, -wl.dot(pair.nl))
        * pick(t.falloff_laser, 1.0 / rl2)
        * a_total;
    let mut path = rl2.sqrt() + pair.offset_m;
    let (mut p, mut n, mut ti, mut w_in) = (p1, n1, t1, wl);
    let inv_bin = 1.0 / prep.time.bin_width_m;
    let t0 = prep.time.t_start_m;
    let mut added = 0.0;
    for _bounce in 2..=max_bounces {
        // Cosine-sample the hemisphere on the lit side of p.
        let (u1, u2) = (uniform(rng), uniform(rng));
        let r = u1.sqrt();
        let phi = 2.0 * PI * u2;
        let (bt, bb) = basis(n);
        let dir = (bt * (r * phi.cos()) + bb * (r * phi.sin()) + n * (1.0 - u1).max(0.0).sqrt())
            .normalize();
        let mat = prep.hidden[ti].material;
        // β ← β f(p; ω_in, ω_out) π
        beta *= mat.eval(n, w_in, dir) * PI;
        *cont_rays += 1;
        let Some((hit, dist)) = prep.occ.closest_hit(p + n * 1e-5, dir, 1e-4) else {
            break;
        };
        let hi = prep.hidden_of_input[hit];
        if hi == u32::MAX {
            break;
        }
        let q = p + n * 1e-5 + dir * dist;
        let tri = &prep.hidden[hi as usize];
        let w_back = -dir; // ω_q→p
        let nq = if tri.n.dot(w_back) >= 0.0 {
            tri.n
        } else {
            -tri.n
        };
        path += dist;
        // Next-event connection q → s.
        {
            let ds = pair.s - q;
            let rs2 = ds.length_squared();
            let ws = ds / rs2.sqrt();
            let cos_qs = nq.dot(ws);
            let cos_s = -ws.dot(pair.ns);
            if cos_qs > 0.0 && cos_s > 0.0 {
                let c = beta
                    * tri.material.eval(nq, w_back, ws)
                    * pick(t.object_cos_sensor, cos_qs)
                    * pick(t.wall_cos_sensor, cos_s)
                    * pick(t.falloff_sensor, 1.0 / rs2);
                if c > 0.0 && {
                    *rays += 1;
                    !t.visibility || prep.occ.visible(pair.s, q)
                } {
                    let u = (path + rs2.sqrt() - t0) * inv_bin;
                    acc.deposit_tent(u, c, &mut |i, x| sb.push(i, x));
                    added += c;
                }
            }
        }
        p = q;
        n = nq;
        ti = hi as usize;
        w_in = w_back;
        if beta.is_nan() || beta <= 0.0 {
            break;
        }
    }
    added
}
