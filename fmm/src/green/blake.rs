//! Blake's (1971) Green's function for Stokes flow above a no-slip plane wall at `x_3 = 0`.
//!
//! Pozrikidis (1992), *Boundary Integral and Singularity Methods*, section 2.5 (p. 84):
//!
//! ```text
//! G^W_ij(x, y) = S_ij(x^) - S_ij(X^) + 2 h^2 e_j PD_ij(X^) - 2 h e_j SD_ij(X^)
//! ```
//!
//! with `x^ = x - y`, `X^ = x - y*`, `y* = (y1, y2, -y3)` the image of the pole, `h = y3` its
//! height, `e = (1, 1, -1)`, `S` the Stokeslet, `PD_ij = delta_ij / R^3 - 3 X_i X_j / R^5` the
//! potential dipole and `SD_ij = d S_i3 / d X_j = X_3 PD_ij + (delta_j3 X_i - delta_i3 X_j) / R^3`
//! the Stokeslet doublet. Every image term is a Stokes flow regular above the wall, and the sum
//! vanishes on `x_3 = 0`. The pressure is
//! `P^W_j = 2 x^_j / r^3 - 2 X^_j / R^3 - 2 h e_j (2 delta_j3 / R^3 - 6 X_3 X_j / R^5)`.

use super::free::{stokeslet, stokeslet_gradient, stokeslet_pressure, stresslet};
use super::Tensor3;

const EPS: [f64; 3] = [1.0, 1.0, -1.0];

/// Velocity tensor, its field gradient and pressure of the Blake Green's function.
#[derive(Clone, Copy, Debug)]
pub struct BlakeGradient {
    /// `g[i][j] = G^W_ij(x, y)`.
    pub g: [[f64; 3]; 3],
    /// `grad[k][i][j] = d G^W_ij / d x_k` (derivative in the field point `x`).
    pub grad: Tensor3,
    /// `p[j] = P^W_j(x, y)`.
    pub p: [f64; 3],
}

#[inline]
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Blake's Green's function `G^W_ij(x, y)`: velocity at field point `x` (`x_3 >= 0`) of a point
/// force at pole `y` (`y_3 > 0`); `u_i = G^W_ij f_j / (8 pi mu)`.
pub fn blake(x: [f64; 3], y: [f64; 3]) -> [[f64; 3]; 3] {
    let mut g = stokeslet(sub(x, y));
    let (img, _, _) = image(x, y, false);
    for i in 0..3 {
        for j in 0..3 {
            g[i][j] += img[i][j];
        }
    }
    g
}

/// Blake's Green's function with its field gradient and pressure (see [`BlakeGradient`]).
pub fn blake_gradient(x: [f64; 3], y: [f64; 3]) -> BlakeGradient {
    let r = sub(x, y);
    let mut g = stokeslet(r);
    let mut grad = stokeslet_gradient(r);
    let mut p = stokeslet_pressure(r);
    let (ig, igrad, ip) = image(x, y, true);
    for i in 0..3 {
        p[i] += ip[i];
        for j in 0..3 {
            g[i][j] += ig[i][j];
            for k in 0..3 {
                grad[k][i][j] += igrad[k][i][j];
            }
        }
    }
    BlakeGradient { g, grad, p }
}

/// Stress of Blake's Green's function, `T^W_ijk(x, y) = -delta_ik P^W_j + d_k G^W_ij + d_i G^W_kj`
/// at field point `x` for a point force at pole `y` (`sigma_ik = T^W_ijk f_j / (8 pi)`).
///
/// The image part is regular above the wall, so the closed-surface identity of the free-space
/// stresslet holds unchanged: `int T^W_ijk(x, y) n_k(x) dS(x) = -8 pi delta_ij` for `y` inside
/// (outward `n`), 0 outside.
pub fn blake_stress(x: [f64; 3], y: [f64; 3]) -> Tensor3 {
    // The free part in closed form (the stresslet), the image part from its gradient.
    let mut t = stresslet(sub(x, y));
    let ti = image_stress(x, y);
    for i in 0..3 {
        for j in 0..3 {
            for k in 0..3 {
                t[i][j][k] += ti[i][j][k];
            }
        }
    }
    t
}

/// The image part of [`blake_stress`]: the stress at `x` of the image system of a point force
/// at `y` (regular above the wall).
pub fn image_stress(x: [f64; 3], y: [f64; 3]) -> Tensor3 {
    let (_, grad, p) = image(x, y, true);
    super::stress_from_gradient(&grad, &p)
}

/// The image part of Blake's system (everything but the free-space Stokeslet at `y`):
/// velocity, and when `with_gradient`, its field gradient `[k][i][j]` and pressure.
pub fn image(x: [f64; 3], y: [f64; 3], with_gradient: bool) -> ([[f64; 3]; 3], Tensor3, [f64; 3]) {
    let h = y[2];
    let xi = [x[0] - y[0], x[1] - y[1], x[2] + y[2]];
    let r2 = xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2];
    let ri = 1.0 / r2.sqrt();
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let ri7 = ri5 * ri2;
    let s = stokeslet(xi);
    let delta = |a: usize, b: usize| if a == b { 1.0 } else { 0.0 };
    let pd = |i: usize, j: usize| delta(i, j) * ri3 - 3.0 * xi[i] * xi[j] * ri5;
    let sd =
        |i: usize, j: usize| xi[2] * pd(i, j) + (delta(j, 2) * xi[i] - delta(i, 2) * xi[j]) * ri3;
    let mut g = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            g[i][j] = -s[i][j] + 2.0 * h * h * EPS[j] * pd(i, j) - 2.0 * h * EPS[j] * sd(i, j);
        }
    }
    let mut grad = [[[0.0; 3]; 3]; 3];
    let mut p = [0.0; 3];
    if with_gradient {
        let gs = stokeslet_gradient(xi);
        let dpd = |k: usize, i: usize, j: usize| {
            -3.0 * delta(i, j) * xi[k] * ri5
                - 3.0 * (delta(i, k) * xi[j] + delta(j, k) * xi[i]) * ri5
                + 15.0 * xi[i] * xi[j] * xi[k] * ri7
        };
        for k in 0..3 {
            for i in 0..3 {
                for j in 0..3 {
                    let dsd = delta(k, 2) * pd(i, j)
                        + xi[2] * dpd(k, i, j)
                        + (delta(j, 2) * delta(i, k) - delta(i, 2) * delta(j, k)) * ri3
                        - 3.0 * (delta(j, 2) * xi[i] - delta(i, 2) * xi[j]) * xi[k] * ri5;
                    grad[k][i][j] =
                        -gs[k][i][j] + 2.0 * h * h * EPS[j] * dpd(k, i, j) - 2.0 * h * EPS[j] * dsd;
                }
            }
        }
        for j in 0..3 {
            let dp3 = 2.0 * delta(j, 2) * ri3 - 6.0 * xi[2] * xi[j] * ri5;
            p[j] = -2.0 * xi[j] * ri3 - 2.0 * h * EPS[j] * dp3;
        }
    }
    (g, grad, p)
}
