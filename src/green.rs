//! The kernels of the boundary integral equations, in free space or above the no-slip wall
//! `x_3 = 0`, with the `1 / (8 pi)` factors of the integral operators included.
//!
//! The point tensors themselves (Stokeslet, stresslet, Blake's system) live in
//! [`leuko_fmm::green`], so that the FMM and the quadrature share one definition.

pub use leuko_fmm::green::*;

use crate::geometry::vec3::{sub, V3};
use std::f64::consts::PI;

/// The fluid domain: unbounded, or the half space above the no-slip plane `x_3 = 0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Domain {
    FreeSpace,
    Wall,
}

/// Velocity tensor `G_ij(x, y)` (Stokeslet or Blake): `u = G f / (8 pi mu)`.
#[inline]
pub fn velocity_tensor(domain: Domain, x: V3, y: V3) -> [[f64; 3]; 3] {
    match domain {
        Domain::FreeSpace => stokeslet(sub(x, y)),
        Domain::Wall => blake(x, y),
    }
}

/// Field gradient of the velocity tensor with field point `x`, pole `y`: `g[k][i][j] = d_k G_ij`.
#[inline]
fn velocity_gradient(domain: Domain, x: V3, y: V3) -> Tensor3 {
    match domain {
        Domain::FreeSpace => stokeslet_gradient(sub(x, y)),
        Domain::Wall => blake_gradient(x, y).grad,
    }
}

/// Stress tensor `T_ijk(x, y)` at `x` of a point force at `y` (stresslet or Blake stress).
#[inline]
pub fn stress_tensor(domain: Domain, x: V3, y: V3) -> Tensor3 {
    match domain {
        Domain::FreeSpace => stresslet(sub(x, y)),
        Domain::Wall => blake_stress(x, y),
    }
}

/// Double-layer kernel `K[j][i](x, y)`, so that `D[q](x) = int K(x, y) q(y) dS(y)`:
///
/// `K_ji(x, y) = -(1 / (8 pi)) T_ijk(y, x) n_k(y)`,
///
/// the stress at the surface point `y` of a point force at the target `x` (Pozrikidis 1992,
/// eq. 2.3.11 with the Blake pole at the target, so the wall terms drop out of the reciprocal
/// identity), with `n` the outward normal of the cell. In free space
/// `K_ji = -(3 / (4 pi)) r_i r_j (r . n) / r^5`, `r = x - y`. With this sign a constant density
/// `c` gives `D[c] = c` inside the cell, `0` outside and `c / 2` (principal value) on it.
#[inline]
pub fn double_layer(domain: Domain, x: V3, y: V3, n: V3) -> [[f64; 3]; 3] {
    let t = stress_tensor(domain, y, x);
    let mut k = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            k[j][i] = -(t[i][j][0] * n[0] + t[i][j][1] * n[1] + t[i][j][2] * n[2]) / (8.0 * PI);
        }
    }
    k
}

/// Rotlet tensor `R[i][m](x, y)`: velocity `u = R L / (8 pi mu)` at `x` of a point torque `L`
/// at `y`, `R_im = (1/2) eps_klm d G_il(x, y) / d y_k` (antisymmetric force dipole; Pozrikidis
/// 1992 eq. 2.2.16; with the wall, Blake & Chwang 1974). By reciprocity
/// `G_il(x, y) = G_li(y, x)`, the source derivative is a field derivative with the pole at `x`.
/// In free space `R L = L x r / r^3`, `r = x - y`.
#[inline]
pub fn rotlet(domain: Domain, x: V3, y: V3) -> [[f64; 3]; 3] {
    let g = velocity_gradient(domain, y, x);
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        // eps_klm for (k, l, m) cyclic: (0,1,2), (1,2,0), (2,0,1) -> +1.
        row[0] = 0.5 * (g[1][2][i] - g[2][1][i]);
        row[1] = 0.5 * (g[2][0][i] - g[0][2][i]);
        row[2] = 0.5 * (g[0][1][i] - g[1][0][i]);
    }
    r
}
