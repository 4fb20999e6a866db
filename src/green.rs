//! The kernels of the boundary integral equations, in free space or above the no-slip wall
//! `x_3 = 0`, with the `1 / (8 pi)` factors of the integral operators included.
//!
//! The point tensors themselves (Stokeslet, stresslet, Blake's system) live in
//! [`leuko_fmm::green`], so that the FMM and the quadrature share one definition.

pub use leuko_fmm::green::*;

use crate::geometry::vec3::{add, dot, mirror, sub, V3};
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
    let free = double_layer_of(&stress_tensor(Domain::FreeSpace, y, x), n);
    match domain {
        Domain::FreeSpace => free,
        // The stress is linear in its parts: the image's closed form rather than the stress
        // of Blake's whole system (the preconditioner's group blocks evaluate it at every
        // pair; 200 cells: a layer's groups 30-60 -> 20-45 ms).
        Domain::Wall => {
            let image = double_layer_image(x, y, n);
            std::array::from_fn(|j| add(free[j], image[j]))
        }
    }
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
///
/// In closed form (the near corrections evaluate it at every refined quadrature point, and the
/// generic path through the image's 27-entry gradient took half their time): with the pole at
/// the target, `h = x_3`, `xi = y - x* = (y_1 - x_1, y_2 - x_2, y_3 + x_3)`, `R = |xi|`,
/// `e = (1, 1, -1)` and `xn = xi . n`,
/// `K_ji = -(1 / (8 pi)) [a xi_j xi_i + e_j ((b n_i + c xi_i) xi_j + s (n_j xi_i + delta_ji xn)
/// + delta_j3 2 h a xi_i)]`, `a = 6 xn / R^5`, `b = -12 h^2 / R^5`, `c = -60 h y_3 xn / R^7`,
/// `s = 12 h y_3 / R^5`: the P2P image stresslet's `u = A xi + e (B xi + C S xi + e_3 D)`
/// (`leuko_fmm::kernel`) differentiated in `q_i`. Tested against
/// `-T^img_ijk(y, x) n_k / (8 pi)` from [`blake_image_stress`].
#[inline]
pub fn double_layer_image(x: V3, y: V3, n: V3) -> [[f64; 3]; 3] {
    let (h, y3) = (x[2], y[2]);
    let xi = sub(y, mirror(x));
    let ri2 = 1.0 / dot(xi, xi);
    let ri5 = ri2 * ri2 * ri2.sqrt();
    let xn = dot(xi, n);
    let a = 6.0 * xn * ri5;
    let b = -12.0 * h * h * ri5;
    let c = -60.0 * h * y3 * xn * ri5 * ri2;
    let s = 12.0 * h * y3 * ri5;
    let d = 2.0 * h * a;
    let scale = -1.0 / (8.0 * PI);
    let mut k = [[0.0; 3]; 3];
    for j in 0..3 {
        let e = if j == 2 { -1.0 } else { 1.0 };
        for i in 0..3 {
            let mut w = (b * n[i] + c * xi[i]) * xi[j] + s * n[j] * xi[i];
            if i == j {
                w += s * xn;
            }
            if j == 2 {
                w += d * xi[i];
            }
            k[j][i] = scale * (a * xi[j] * xi[i] + e * w);
        }
    }
    k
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
    let free = adjoint_double_layer_of(&stress_tensor(Domain::FreeSpace, x, y), nx);
    match domain {
        Domain::FreeSpace => free,
        Domain::Wall => {
            let image = adjoint_double_layer_image(x, nx, y);
            std::array::from_fn(|i| add(free[i], image[i]))
        }
    }
}

/// The wall image part of [`adjoint_double_layer`]`(Domain::Wall, ..)` (regular on the surface).
///
/// In closed form, as [`double_layer_image`]: with the pole at `y`, `h = y_3`,
/// `X = x - y* = (x_1 - y_1, x_2 - y_2, x_3 + y_3)`, `R = |X|`, `e = (1, 1, -1)`,
/// `xn = X . n_x`, `X_3 = x_3 + y_3`,
/// `K'_ij = (1 / (8 pi)) [c_j X_i + e_j n_i (p X_j) + delta_ij e_i f]` with
/// `c_j = 6 xn X_j / R^5 + e_j (m n_j + w xn X_j) - delta_j3 12 h xn / R^5`,
/// `m = -12 h^2 / R^5 + 12 h X_3 / R^5`, `w = 60 h^2 / R^7 - 60 h X_3 / R^7`,
/// `p = -12 h^2 / R^5`, `f = (-12 h^2 + 12 h X_3) xn / R^5`: the P2P image traction's
/// `t = c_x X + c_fe fe + c_n n` (`leuko_fmm::kernel`) differentiated in `f_j`. Tested
/// against `T^img_ijk(x, y) n_k / (8 pi)` from [`blake_image_stress`].
#[inline]
pub fn adjoint_double_layer_image(x: V3, nx: V3, y: V3) -> [[f64; 3]; 3] {
    let h = y[2];
    let xv = sub(x, mirror(y));
    let ri2 = 1.0 / dot(xv, xv);
    let ri5 = ri2 * ri2 * ri2.sqrt();
    let ri7 = ri5 * ri2;
    let xn = dot(xv, nx);
    let h2 = h * h;
    let m = 12.0 * h * (xv[2] - h) * ri5;
    let w = 60.0 * h * (h - xv[2]) * ri7;
    let p = -12.0 * h2 * ri5;
    let f = m * xn;
    let scale = 1.0 / (8.0 * PI);
    let mut k = [[0.0; 3]; 3];
    for j in 0..3 {
        let e = if j == 2 { -1.0 } else { 1.0 };
        let mut c = 6.0 * xn * xv[j] * ri5 + e * (m * nx[j] + w * xn * xv[j]);
        if j == 2 {
            c -= 12.0 * h * xn * ri5;
        }
        for i in 0..3 {
            let mut v = c * xv[i] + e * p * nx[i] * xv[j];
            if i == j {
                v += e * f;
            }
            k[i][j] = scale * v;
        }
    }
    k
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The closed-form image layers equal the contraction of Blake's image stress (the generic
    /// path through the image's gradient and pressure), and the wall layers that of Blake's
    /// whole stress, at random pairs above the wall and from near the wall to far.
    #[test]
    fn closed_form_image_layers_equal_the_image_stress() {
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(7);
        let point = |rng: &mut rand_xoshiro::Xoshiro256PlusPlus| {
            let h = 10f64.powf(rng.random_range(-2.0..1.0));
            [rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), h]
        };
        let unit = |rng: &mut rand_xoshiro::Xoshiro256PlusPlus| {
            let v: V3 = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ];
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / l, v[1] / l, v[2] / l]
        };
        let rel = |a: [[f64; 3]; 3], b: [[f64; 3]; 3]| {
            let (mut d, mut m) = (0.0f64, 0.0f64);
            for i in 0..3 {
                for j in 0..3 {
                    d = d.max((a[i][j] - b[i][j]).abs());
                    m = m.max(b[i][j].abs());
                }
            }
            d / m
        };
        let mut worst = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..2000 {
            let (x, y) = (point(&mut rng), point(&mut rng));
            let (nx, ny) = (unit(&mut rng), unit(&mut rng));
            let dl = double_layer_of(&blake_image_stress(y, x), ny);
            let adl = adjoint_double_layer_of(&blake_image_stress(x, y), nx);
            worst.0 = worst.0.max(rel(double_layer_image(x, y, ny), dl));
            worst.1 = worst.1.max(rel(adjoint_double_layer_image(x, nx, y), adl));
            // The whole wall layers (free part plus closed-form image) against Blake's stress.
            let dw = double_layer_of(&blake_stress(y, x), ny);
            let aw = adjoint_double_layer_of(&blake_stress(x, y), nx);
            worst.2 = worst.2.max(rel(double_layer(Domain::Wall, x, y, ny), dw));
            worst.2 = worst
                .2
                .max(rel(adjoint_double_layer(Domain::Wall, x, nx, y), aw));
        }
        assert!(
            worst.0 < 1e-12 && worst.1 < 1e-12 && worst.2 < 1e-12,
            "{worst:?}"
        );
    }
}
