//! Backprojection (Velten et al., Nat. Commun. 2012) and its filtered form
//! (Arellano et al., Opt. Express 2017, Laplacian filter along depth).

use crate::operator::Operator;
use crate::volume::Volume;
use rayon::prelude::*;

/// Backprojection: f(p) = Σ_k τ_k(|l_k−p| + |p−s_k|), the adjoint of Eq. S22 with g = 1
/// (`Falloff::None`), i.e. Ψᵀτ with the same linear interpolation between bins.
pub fn backproject(op: &Operator, tau: &[f32]) -> Vec<f32> {
    op.adjoint(tau)
}

/// Filtered backprojection: the negative second difference along z of the backprojected
/// volume, f'(z) = −(f(z−1) − 2f(z) + f(z+1)) (the end values repeated beyond the ends, so
/// the box faces do not light up), clipped at 0.
pub fn laplacian_z(vol: &mut Volume) {
    let nz = vol.dims[2];
    vol.data.par_chunks_mut(nz).for_each(|col| {
        let src = col.to_vec();
        for iz in 0..nz {
            let a = if iz > 0 { src[iz - 1] } else { src[0] };
            let c = if iz + 1 < nz {
                src[iz + 1]
            } else {
                src[nz - 1]
            };
            col[iz] = (2.0 * src[iz] - a - c).max(0.0);
        }
    });
}
