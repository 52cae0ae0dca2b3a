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
pub fn fft3(data: &mut Vec<Complex32>, shape: [usize; 3], dir: FftDirection) {
    let [a, b, c] = shape;
    // Along c.
    fft_rows(data, c, dir);
    // Along b: each a-slab is a b × c matrix.
    let slab = b * c;
    data.par_chunks_mut(slab).for_each(|s| {
        let mut t = transpose(s, b, c);
        let plan = FftPlanner::<f32>::new().plan_fft(b, dir);
        let mut scratch = vec![Complex32::new(0.0, 0.0); plan.get_inplace_scratch_len()];
        plan.process_with_scratch(&mut t, &mut scratch);
        s.copy_from_slice(&transpose(&t, c, b));
    });
    // Along a: the whole array is an a × (b·c) matrix.
    let mut t = transpose(data, a, slab);
    fft_rows(&mut t, a, dir);
    *data = transpose(&t, slab, a);
}

#[cfg(test)]
mod tests {
    use super::*;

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
