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
    double_layer_of(&stress_tensor(domain, y, x), n)
}

/// Both free-space layer kernels of one pair: `(K_ji, K'_ij)` of [`double_layer`] and
/// [`adjoint_double_layer`] in free space, which share `S = -(3 / (4 pi)) r r^T / r^5`
/// (`r = x - y`): `K = S (r . n_y)`, `K' = S (r . n_x)`. One evaluation for the two own-cell
/// blocks of a step.
#[inline]
pub fn free_layers(x: V3, nx: V3, y: V3, ny: V3) -> ([[f64; 3]; 3], [[f64; 3]; 3]) {
    let r = sub(x, y);
    let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    let c = -3.0 / (4.0 * PI * r2 * r2 * r2.sqrt());
    let (rny, rnx) = (
        r[0] * ny[0] + r[1] * ny[1] + r[2] * ny[2],
        r[0] * nx[0] + r[1] * nx[1] + r[2] * nx[2],
    );
    let mut d = [[0.0; 3]; 3];
    let mut a = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let s = c * r[i] * r[j];
            d[i][j] = s * rny;
            a[i][j] = s * rnx;
        }
    }
    (d, a)
}

/// The wall image part of [`double_layer`]`(Domain::Wall, ..)`: regular on the surface, so it
/// needs no singular quadrature.
#[inline]
pub fn double_layer_image(x: V3, y: V3, n: V3) -> [[f64; 3]; 3] {
    double_layer_of(&blake_image_stress(y, x), n)
}

/// `K_ji = -T_ijk n_k / (8 pi)` of a stress tensor `T(y, x)`.
#[inline]
fn double_layer_of(t: &Tensor3, n: V3) -> [[f64; 3]; 3] {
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

/// Adjoint double-layer kernel `K'[i][j](x, y) = (1 / (8 pi)) T_ijk(x, y) n_k(x)`: traction at
/// the target `x` (normal `n(x)`) of a point force at the surface point `y`, so that the
/// traction of the single layer `u = -(1/(8 pi mu)) int G f dS` approaches
/// `f/2 - int K' f dS` from outside (Pozrikidis 1992, sec. 4.2).
#[inline]
pub fn adjoint_double_layer(domain: Domain, x: V3, nx: V3, y: V3) -> [[f64; 3]; 3] {
    adjoint_double_layer_of(&stress_tensor(domain, x, y), nx)
}

/// The wall image part of [`adjoint_double_layer`]`(Domain::Wall, ..)` (regular on the surface).
#[inline]
pub fn adjoint_double_layer_image(x: V3, nx: V3, y: V3) -> [[f64; 3]; 3] {
    adjoint_double_layer_of(&blake_image_stress(x, y), nx)
}

/// `K'_ij = T_ijk n_k / (8 pi)` of a stress tensor `T(x, y)`.
#[inline]
fn adjoint_double_layer_of(t: &Tensor3, nx: V3) -> [[f64; 3]; 3] {
    let mut k = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            k[i][j] = (t[i][j][0] * nx[0] + t[i][j][1] * nx[1] + t[i][j][2] * nx[2]) / (8.0 * PI);
        }
    }
    k
}

/// Kelvinlet: displacement `U[l][k](x, y)` in direction `k` at `x` of a unit point force in
/// direction `l` at `y`, in an unbounded linear elastic solid of shear modulus `g` and
/// Poisson ratio `nu` (symmetric in `l, k`):
/// `U_lk = [(3 - 4 nu) delta_lk + r_l r_k / r^2] / (16 pi g (1 - nu) r)`, `r = x - y`
/// (Brebbia & Dominguez 1992, eq. 5.13; REFERENCES.md).
#[inline]
pub fn kelvinlet(x: V3, y: V3, nu: f64, g: f64) -> [[f64; 3]; 3] {
    let r = sub(x, y);
    let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    let rn = r2.sqrt();
    let c = 1.0 / (16.0 * PI * g * (1.0 - nu) * rn);
    let mut u = [[0.0; 3]; 3];
    for l in 0..3 {
        for k in 0..3 {
            u[l][k] = c * (r[l] * r[k] / r2 + if l == k { 3.0 - 4.0 * nu } else { 0.0 });
        }
    }
    u
}

/// Kelvinlet traction kernel `P[l][k](x, y; n(x))`: traction component `k` on the surface at
/// `x` with outward normal `n` of a unit point force in direction `l` at `y`:
/// `P_lk = -[(dr/dn) ((1 - 2 nu) delta_lk + 3 r,l r,k) - (1 - 2 nu)(r,l n_k - r,k n_l)] /
/// (8 pi (1 - nu) r^2)`, `r = x - y`, `r,i = r_i / r` (Brebbia & Dominguez 1992, eq. 5.14).
/// With the pole inside a closed surface, `int P dS = -I`; outside, 0.
#[inline]
pub fn kelvinlet_traction(x: V3, n: V3, y: V3, nu: f64) -> [[f64; 3]; 3] {
    let r = sub(x, y);
    let rn = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    let d = [r[0] / rn, r[1] / rn, r[2] / rn];
    let drdn = d[0] * n[0] + d[1] * n[1] + d[2] * n[2];
    let c = -1.0 / (8.0 * PI * (1.0 - nu) * rn * rn);
    let a = 1.0 - 2.0 * nu;
    let mut p = [[0.0; 3]; 3];
    for l in 0..3 {
        for k in 0..3 {
            let delta = if l == k { a } else { 0.0 };
            p[l][k] = c * (drdn * (delta + 3.0 * d[l] * d[k]) - a * (d[l] * n[k] - d[k] * n[l]));
        }
    }
    p
}
