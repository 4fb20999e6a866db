//! Green's functions of Stokes flow as point tensors: free space and above a no-slip wall.
//!
//! These are the reference evaluations (one pair of points at a time) used by the boundary
//! element quadrature and as the exact direct sums the FMM is tested against. Normalisation is
//! Pozrikidis (1992): the velocity of a point force `f` at `y` in a fluid of viscosity `mu` is
//! `u_i(x) = G_ij(x, y) f_j / (8 pi mu)`, the pressure `p(x) = P_j(x, y) f_j / (8 pi)`, and the
//! stress `sigma_ik(x) = T_ijk(x, y) f_j / (8 pi)`.

#![allow(clippy::needless_range_loop)] // tensor formulas read best with indices

mod blake;
mod free;

pub use blake::{
    blake, blake_gradient, blake_stress, image as blake_image, image_stress as blake_image_stress,
    BlakeGradient,
};
pub use free::{stokeslet, stokeslet_gradient, stokeslet_pressure, stresslet};

/// `T[i][j][k]`: a third-order tensor, indices in the order of the formula on each function.
pub type Tensor3 = [[[f64; 3]; 3]; 3];

/// Stress `T_ijk = -delta_ik P_j + d_k G_ij + d_i G_kj` of a velocity/pressure pair, from its
/// gradient `grad[k][i][j] = d G_ij / d x_k` and pressure `P_j` (unit viscosity).
pub fn stress_from_gradient(grad: &Tensor3, p: &[f64; 3]) -> Tensor3 {
    let mut t = [[[0.0; 3]; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            for k in 0..3 {
                let delta = if i == k { p[j] } else { 0.0 };
                t[i][j][k] = -delta + grad[k][i][j] + grad[i][k][j];
            }
        }
    }
    t
}
