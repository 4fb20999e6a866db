//! Free-space Stokes singularities (Pozrikidis 1992, section 2.2; Kim & Karrila 1991, ch. 2).

use super::Tensor3;

/// Stokeslet (Oseen tensor) `S_ij(r) = delta_ij / r + r_i r_j / r^3`, `r = x - y`.
///
/// Pozrikidis (1992) eq. (2.2.8). Velocity `u_i = S_ij f_j / (8 pi mu)`.
#[inline]
pub fn stokeslet(r: [f64; 3]) -> [[f64; 3]; 3] {
    let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    let ri = 1.0 / r2.sqrt();
    let ri3 = ri * ri * ri;
    let mut s = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            s[i][j] = r[i] * r[j] * ri3;
        }
        s[i][i] += ri;
    }
    s
}

/// Pressure vector of the Stokeslet, `P_j(r) = 2 r_j / r^3` (pressure `p = P_j f_j / (8 pi)`).
#[inline]
pub fn stokeslet_pressure(r: [f64; 3]) -> [f64; 3] {
    let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    let c = 2.0 / (r2 * r2.sqrt());
    [c * r[0], c * r[1], c * r[2]]
}

/// Gradient of the Stokeslet, `g[k][i][j] = d S_ij / d r_k
/// = (-delta_ij r_k + delta_ik r_j + delta_jk r_i) / r^3 - 3 r_i r_j r_k / r^5`.
#[inline]
pub fn stokeslet_gradient(r: [f64; 3]) -> Tensor3 {
    let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    let ri = 1.0 / r2.sqrt();
    let ri3 = ri * ri * ri;
    let ri5 = ri3 * ri * ri;
    let mut g = [[[0.0; 3]; 3]; 3];
    for k in 0..3 {
        for i in 0..3 {
            for j in 0..3 {
                let mut v = -3.0 * r[i] * r[j] * r[k] * ri5;
                if i == j {
                    v -= r[k] * ri3;
                }
                if i == k {
                    v += r[j] * ri3;
                }
                if j == k {
                    v += r[i] * ri3;
                }
                g[k][i][j] = v;
            }
        }
    }
    g
}

/// Stress of the Stokeslet (the stresslet), `T_ijk(r) = -6 r_i r_j r_k / r^5`, `r = x - y`.
///
/// Pozrikidis (1992) eq. (2.2.9). With `r = x - y` and the pole `y` inside a closed surface
/// with outward normal, `int T_ijk(x - y) n_k(x) dS(x) = -8 pi delta_ij` (eq. 2.2.11 with this
/// orientation); with the pole outside, 0.
#[inline]
pub fn stresslet(r: [f64; 3]) -> Tensor3 {
    let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    let ri = 1.0 / r2.sqrt();
    let c = -6.0 * ri * ri * ri * ri * ri;
    let mut t = [[[0.0; 3]; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let cij = c * r[i] * r[j];
            for k in 0..3 {
                t[i][j][k] = cij * r[k];
            }
        }
    }
    t
}
