//! A 3-D FFT over `[a][b][c]` arrays (c contiguous) built from rustfft's 1-D plans,
//! parallel over lines with rayon.

use rayon::prelude::*;
use rustfft::{num_complex::Complex32, FftDirection, FftPlanner};

/// Out-of-place transpose of an `r × c` matrix of complex numbers, in parallel blocks.
fn transpose(src: &[Complex32], r: usize, c: usize) -> Vec<Complex32> {
    let mut dst = vec![Complex32::new(0.0, 0.0); r * c];
    const B: usize = 32;
    dst.par_chunks_mut(B * r)
        .enumerate()
        .for_each(|(jb, chunk)| {
            let j0 = jb * B;
            let jn = (j0 + B).min(c);
            for i0 in (0..r).step_by(B) {
                let in_ = (i0 + B).min(r);
                for j in j0..jn {
                    let row = &mut chunk[(j - j0) * r..(j - j0 + 1) * r];
                    for i in i0..in_ {
                        row[i] = src[i * c + j];
                    }
                }
            }
        });
    dst
}

fn fft_rows(data: &mut [Complex32], len: usize, dir: FftDirection) {
    let plan = FftPlanner::<f32>::new().plan_fft(len, dir);
    let scratch_len = plan.get_inplace_scratch_len();
    let per = (data.len() / len / (4 * rayon::current_num_threads()).max(1)).max(1);
    data.par_chunks_mut(len * per).for_each(|chunk| {
        let mut scratch = vec![Complex32::new(0.0, 0.0); scratch_len];
        plan.process_with_scratch(chunk, &mut scratch);
    });
}

/// In-place 3-D DFT of `data` with shape `[a, b, c]`. The inverse is unnormalised
/// (divide by a·b·c yourself, or fold it into a kernel).
#[cfg(test)]
pub fn fft3(data: &mut Vec<Complex32>, shape: [usize; 3], dir: FftDirection) {
    fft3_region(data, shape, dir, [shape[0], shape[1]]);
}

/// [`fft3`] for zero-padded cubes. Forward: the input is known to be zero outside
/// `ix < ext[0], iy < ext[1]`, so the c and b passes skip those lines. Inverse: only the
/// output inside that region is wanted (the rest is left unspecified), so the passes run
/// in the order a, b, c and the last two skip the lines outside it.
pub fn fft3_region(
    data: &mut Vec<Complex32>,
    shape: [usize; 3],
    dir: FftDirection,
    ext: [usize; 2],
) {
    let [a, b, c] = shape;
    let slab = b * c;
    let pass_c = |data: &mut Vec<Complex32>| {
        let plan = FftPlanner::<f32>::new().plan_fft(c, dir);
        let sl = plan.get_inplace_scratch_len();
        data.par_chunks_mut(slab).take(ext[0]).for_each(|s| {
            let mut scratch = vec![Complex32::new(0.0, 0.0); sl];
            plan.process_with_scratch(&mut s[..ext[1] * c], &mut scratch);
        });
    };
    let pass_b = |data: &mut Vec<Complex32>| {
        let plan = FftPlanner::<f32>::new().plan_fft(b, dir);
        let sl = plan.get_inplace_scratch_len();
        data.par_chunks_mut(slab).take(ext[0]).for_each(|s| {
            let mut t = transpose(s, b, c);
            let mut scratch = vec![Complex32::new(0.0, 0.0); sl];
            plan.process_with_scratch(&mut t, &mut scratch);
            s.copy_from_slice(&transpose(&t, c, b));
        });
    };
    let pass_a = |data: &mut Vec<Complex32>| {
        // The whole array as an a × (b·c) matrix.
        let mut t = transpose(data, a, slab);
        fft_rows(&mut t, a, dir);
        *data = transpose(&t, slab, a);
    };
    match dir {
        FftDirection::Forward => {
            pass_c(data);
            pass_b(data);
            pass_a(data);
        }
        FftDirection::Inverse => {
            pass_a(data);
            pass_b(data);
            pass_c(data);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn region_transforms_agree_with_the_full_one_where_promised() {
        let shape = [6, 4, 8];
        let mut x = vec![Complex32::new(0.0, 0.0); 6 * 4 * 8];
        for ix in 0..3 {
            for iy in 0..2 {
                for t in 0..8 {
                    x[(ix * 4 + iy) * 8 + t] =
                        Complex32::new((ix + 3 * iy) as f32 - 0.3 * t as f32, 0.1 * t as f32);
                }
            }
        }
        let (mut full, mut part) = (x.clone(), x.clone());
        fft3(&mut full, shape, FftDirection::Forward);
        fft3_region(&mut part, shape, FftDirection::Forward, [3, 2]);
        for (a, b) in full.iter().zip(&part) {
            assert!((a - b).norm() < 1e-4);
        }
        fft3(&mut full, shape, FftDirection::Inverse);
        fft3_region(&mut part, shape, FftDirection::Inverse, [3, 2]);
        for ix in 0..3 {
            for iy in 0..2 {
                for t in 0..8 {
                    let i = (ix * 4 + iy) * 8 + t;
                    assert!(
                        (full[i] / 192.0 - x[i]).norm() < 1e-4 && (part[i] - full[i]).norm() < 1e-3
                    );
                }
            }
        }
    }

    #[test]
    fn fft3_matches_a_naive_dft() {
        let shape = [3, 4, 5];
        let n = 60;
        let x: Vec<Complex32> = (0..n)
            .map(|i| Complex32::new((i as f32 * 0.37).sin(), (i as f32 * 0.11).cos()))
            .collect();
        let mut y = x.clone();
        fft3(&mut y, shape, FftDirection::Forward);
        for (k, yk) in y.iter().enumerate() {
            let (ka, kb, kc) = (k / 20, (k / 5) % 4, k % 5);
            let mut acc = rustfft::num_complex::Complex64::new(0.0, 0.0);
            for (j, xj) in x.iter().enumerate() {
                let (ja, jb, jc) = (j / 20, (j / 5) % 4, j % 5);
                let ph = -2.0
                    * std::f64::consts::PI
                    * ((ka * ja) as f64 / 3.0 + (kb * jb) as f64 / 4.0 + (kc * jc) as f64 / 5.0);
                acc += rustfft::num_complex::Complex64::new(xj.re as f64, xj.im as f64)
                    * rustfft::num_complex::Complex64::from_polar(1.0, ph);
            }
            assert!(
                (acc.re - yk.re as f64).abs() < 1e-4 && (acc.im - yk.im as f64).abs() < 1e-4,
                "{k}: {acc} vs {yk}"
            );
        }
    }
}
