//! Shared test helpers: point sets and reference direct sums from `leuko_fmm::green`.
#![allow(dead_code)]

use leuko_fmm::green;
use leuko_fmm::KernelKind;
use std::f64::consts::PI;

/// Deterministic uniform numbers in [0, 1).
pub struct Rng(pub u64);
impl Rng {
    pub fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
    }
    pub fn unit(&mut self) -> [f64; 3] {
        let v = [self.normal(), self.normal(), self.normal()];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / n, v[1] / n, v[2] / n]
    }
}

/// `n` uniform points in the unit cube shifted to z in [0.05, 1.05], and random unit normals.
pub fn cube(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut r = Rng(seed);
    let p = (0..n)
        .map(|_| [r.uniform(), r.uniform(), 0.05 + r.uniform()])
        .collect();
    let nn = (0..n).map(|_| r.unit()).collect();
    (p, nn)
}

/// Points on `k` spheres of radius 0.05 (centres in the unit cube, z >= 0.06), `m` each, with
/// outward normals: clustered like cell surfaces.
pub fn spheres(k: usize, m: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut r = Rng(seed);
    let mut centres: Vec<[f64; 3]> = Vec::new();
    while centres.len() < k {
        let c = [r.uniform(), r.uniform(), 0.06 + 0.9 * r.uniform()];
        if centres.iter().all(|d| {
            let e = [c[0] - d[0], c[1] - d[1], c[2] - d[2]];
            e[0] * e[0] + e[1] * e[1] + e[2] * e[2] > 0.104 * 0.104
        }) {
            centres.push(c);
        }
    }
    let mut p = Vec::new();
    let mut nn = Vec::new();
    for c in &centres {
        for _ in 0..m {
            let u = r.unit();
            p.push([c[0] + 0.05 * u[0], c[1] + 0.05 * u[1], c[2] + 0.05 * u[2]]);
            nn.push(u);
        }
    }
    (p, nn)
}

pub fn random_density(n: usize, dim: usize, seed: u64) -> Vec<f64> {
    let mut r = Rng(seed);
    (0..n * dim).map(|_| r.normal()).collect()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Reference potential at target `x` from the green module (scalar, exact formulas).
pub fn reference_at(
    kind: KernelKind,
    wall: bool,
    x: [f64; 3],
    src: &[[f64; 3]],
    normals: &[[f64; 3]],
    dens: &[f64],
) -> Vec<f64> {
    let dd = kind.density_dim();
    let mut u = vec![0.0; kind.target_dim()];
    for (s, &y) in src.iter().enumerate() {
        if x == y {
            continue;
        }
        let q = &dens[s * dd..(s + 1) * dd];
        match kind {
            KernelKind::Laplace => {
                let r = sub(x, y);
                u[0] += q[0] / (4.0 * PI * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt());
            }
            _ => {
                let (f, dl) = match kind {
                    KernelKind::Stokeslet => (Some(&q[0..3]), None),
                    KernelKind::Stresslet => (None, Some(&q[0..3])),
                    _ => (Some(&q[0..3]), Some(&q[3..6])),
                };
                if let Some(f) = f {
                    let g = if wall {
                        green::blake(x, y)
                    } else {
                        green::stokeslet(sub(x, y))
                    };
                    for i in 0..3 {
                        for j in 0..3 {
                            u[i] += g[i][j] * f[j] / (8.0 * PI);
                        }
                    }
                }
                if let Some(qd) = dl {
                    let n = normals[s];
                    if wall {
                        // u_j(x) = -(1/(8 pi)) T^W_ijk(y; pole x) n_k q_i
                        let t = green::blake_stress(y, x);
                        for j in 0..3 {
                            for i in 0..3 {
                                for k in 0..3 {
                                    u[j] -= t[i][j][k] * n[k] * qd[i] / (8.0 * PI);
                                }
                            }
                        }
                    } else {
                        // u_i = -(3/(4 pi)) r_i r_j r_k / r^5 q_j n_k (issue normalisation)
                        let r = sub(x, y);
                        let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
                        let rq = r[0] * qd[0] + r[1] * qd[1] + r[2] * qd[2];
                        let rn = r[0] * n[0] + r[1] * n[1] + r[2] * n[2];
                        for i in 0..3 {
                            u[i] -= 3.0 / (4.0 * PI) * r[i] * rq * rn / (r2 * r2 * r2.sqrt());
                        }
                    }
                }
            }
        }
    }
    u
}

/// Relative L2 error of `u` (n_targets x td) against the reference on `m` random targets.
#[allow(clippy::too_many_arguments)]
pub fn rel_error_sampled(
    kind: KernelKind,
    wall: bool,
    targets: &[[f64; 3]],
    src: &[[f64; 3]],
    normals: &[[f64; 3]],
    dens: &[f64],
    u: &[f64],
    m: usize,
    seed: u64,
) -> f64 {
    let td = kind.target_dim();
    let mut r = Rng(seed);
    let (mut num, mut den) = (0.0, 0.0);
    for _ in 0..m {
        let t = ((r.uniform() * targets.len() as f64) as usize).min(targets.len() - 1);
        let e = reference_at(kind, wall, targets[t], src, normals, dens);
        for i in 0..td {
            num += (u[t * td + i] - e[i]).powi(2);
            den += e[i] * e[i];
        }
    }
    (num / den).sqrt()
}

/// Reference traction at target `x` with normal `n` (the adjoint double layer,
/// `t_i = sum T_ijk(x, y) n_k f_j / (8 pi)`, `T` = `green::stresslet(x - y)` or
/// `green::blake_stress(x, y)`), self pair skipped.
pub fn reference_traction_at(
    wall: bool,
    x: [f64; 3],
    n: [f64; 3],
    src: &[[f64; 3]],
    dens: &[f64],
) -> [f64; 3] {
    let mut u = [0.0; 3];
    for (s, &y) in src.iter().enumerate() {
        if x == y {
            continue;
        }
        let t = if wall {
            green::blake_stress(x, y)
        } else {
            green::stresslet(sub(x, y))
        };
        let f = &dens[3 * s..3 * s + 3];
        for i in 0..3 {
            for j in 0..3 {
                for k in 0..3 {
                    u[i] += t[i][j][k] * n[k] * f[j] / (8.0 * PI);
                }
            }
        }
    }
    u
}

/// `k` spheres of radius `radius` with `m` random points each and outward normals, centres on
/// a square grid in (x, y) spaced `2.5 radius` (`ceil(sqrt(k))` per row), heights `z` (one per
/// sphere, cycled).
pub fn spheres_above_wall(
    k: usize,
    m: usize,
    radius: f64,
    heights: &[f64],
    seed: u64,
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut r = Rng(seed);
    let mut p = Vec::new();
    let mut nn = Vec::new();
    let cols = ((k as f64).sqrt().ceil() as usize).max(1);
    for s in 0..k {
        let c = [
            2.5 * radius * (s % cols) as f64,
            2.5 * radius * (s / cols) as f64,
            heights[s % heights.len()],
        ];
        for _ in 0..m {
            let u = r.unit();
            p.push([
                c[0] + radius * u[0],
                c[1] + radius * u[1],
                c[2] + radius * u[2],
            ]);
            nn.push(u);
        }
    }
    (p, nn)
}

/// Relative L2 error of `u` against `e` (both row-major, same length).
pub fn rel_l2(u: &[f64], e: &[f64]) -> f64 {
    let num: f64 = u.iter().zip(e).map(|(a, b)| (a - b).powi(2)).sum();
    let den: f64 = e.iter().map(|b| b * b).sum();
    (num / den).sqrt()
}

/// Print a relative error and assert it meets the requested digits, `e <= 10^-digits`.
pub fn assert_digits(e: f64, digits: u32, what: &str) {
    eprintln!("{what} digits={digits}: rel err {e:.2e}");
    assert!(
        e <= 10f64.powi(-(digits as i32)),
        "{what} digits={digits}: {e:.2e}"
    );
}

/// A map of points to another height above the wall.
pub type Height = fn([f64; 3]) -> [f64; 3];

/// Heights the calibration did not use, for the [`cube`] points: a layer hugging the wall (z
/// in 1e-3..1e-2, where the image nearly cancels the free field), a flat sheet half way up,
/// and the cube lifted 50 above the wall (the image field a smooth far field).
pub fn other_heights() -> [(&'static str, Height); 3] {
    [
        ("layer on the wall", |p| [p[0], p[1], 1e-3 + 9e-3 * p[2]]),
        ("sheet at 0.5", |p| [p[0], p[1], 0.5 + 1e-3 * p[2]]),
        ("cube at 50", |p| [p[0], p[1], 50.0 + p[2]]),
    ]
}
