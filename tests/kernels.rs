//! Green's functions: no-slip on the wall, incompressibility, reciprocity, stress against finite
//! differences, momentum balance, and the closed-surface identity (REFERENCES.md, Kernels).

use leuko::geometry::{GaussRule, Mesh};
use leuko::green::*;
use std::f64::consts::PI;

/// Deterministic pseudo-random points (SplitMix64), so the tests need no RNG crate.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn point_above_wall(&mut self) -> [f64; 3] {
        [
            4.0 * self.next() - 2.0,
            4.0 * self.next() - 2.0,
            0.2 + 2.0 * self.next(),
        ]
    }
}

fn max_abs(m: &[[f64; 3]; 3]) -> f64 {
    m.iter().flatten().fold(0.0, |a: f64, &b| a.max(b.abs()))
}

#[test]
fn blake_velocity_and_rotlet_vanish_on_the_wall() {
    let mut rng = Rng(1);
    for _ in 0..200 {
        let y = rng.point_above_wall();
        let x = [4.0 * rng.next() - 2.0, 4.0 * rng.next() - 2.0, 0.0];
        let scale = max_abs(&stokeslet([x[0] - y[0], x[1] - y[1], x[2] - y[2]]));
        assert!(
            max_abs(&blake(x, y)) < 1e-13 * scale,
            "G^W on wall: {:?}",
            blake(x, y)
        );
        let r = rotlet(Domain::Wall, x, y);
        assert!(
            max_abs(&r) < 1e-12 * scale / y[2].min(1.0),
            "rotlet on wall: {r:?}"
        );
    }
}

#[test]
fn blake_gradient_matches_finite_differences_and_is_divergence_free() {
    let mut rng = Rng(2);
    let h = 1e-5;
    for _ in 0..50 {
        let (x, y) = (rng.point_above_wall(), rng.point_above_wall());
        let b = blake_gradient(x, y);
        for k in 0..3 {
            let (mut xp, mut xm) = (x, x);
            xp[k] += h;
            xm[k] -= h;
            let (gp, gm) = (blake(xp, y), blake(xm, y));
            for i in 0..3 {
                for j in 0..3 {
                    let fd = (gp[i][j] - gm[i][j]) / (2.0 * h);
                    let tol = 1e-6 * (1.0 + fd.abs());
                    assert!(
                        (fd - b.grad[k][i][j]).abs() < tol,
                        "d{k} G{i}{j}: {fd} vs {}",
                        b.grad[k][i][j]
                    );
                }
            }
        }
        for j in 0..3 {
            let div = b.grad[0][0][j] + b.grad[1][1][j] + b.grad[2][2][j];
            assert!(div.abs() < 1e-10 * (1.0 + max_abs(&b.g)), "div G^W = {div}");
        }
    }
}

#[test]
fn blake_is_reciprocal() {
    let mut rng = Rng(3);
    for _ in 0..200 {
        let (x, y) = (rng.point_above_wall(), rng.point_above_wall());
        let (a, b) = (blake(x, y), blake(y, x));
        for i in 0..3 {
            for j in 0..3 {
                assert!((a[i][j] - b[j][i]).abs() < 1e-12 * (1.0 + a[i][j].abs()));
            }
        }
    }
}

/// The stress must satisfy the Stokes momentum equation `d_k T_ijk = 0` away from the pole; this
/// checks the pressure (the velocity gradient is checked above).
#[test]
fn stress_is_in_equilibrium_for_free_space_and_wall() {
    let mut rng = Rng(4);
    let h = 1e-4;
    for domain in [Domain::FreeSpace, Domain::Wall] {
        for _ in 0..50 {
            let (x, y) = (rng.point_above_wall(), rng.point_above_wall());
            let t0 = stress_tensor(domain, x, y);
            let scale = t0
                .iter()
                .flatten()
                .flatten()
                .fold(0.0, |a: f64, &b| a.max(b.abs()));
            for i in 0..3 {
                for j in 0..3 {
                    let mut div = 0.0;
                    for k in 0..3 {
                        let (mut xp, mut xm) = (x, x);
                        xp[k] += h;
                        xm[k] -= h;
                        div += (stress_tensor(domain, xp, y)[i][j][k]
                            - stress_tensor(domain, xm, y)[i][j][k])
                            / (2.0 * h);
                    }
                    let r = ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2))
                        .sqrt();
                    assert!(
                        div.abs() < 1e-5 * scale / r.min(1.0),
                        "{domain:?} d_k T_{i}{j}k = {div}"
                    );
                }
            }
        }
    }
}

#[test]
fn stresslet_is_the_stress_of_the_stokeslet() {
    let mut rng = Rng(5);
    for _ in 0..50 {
        let r = rng.point_above_wall();
        let t = stresslet(r);
        let t2 = stress_from_gradient(&stokeslet_gradient(r), &stokeslet_pressure(r));
        for i in 0..3 {
            for j in 0..3 {
                for k in 0..3 {
                    assert!((t[i][j][k] - t2[i][j][k]).abs() < 1e-12 * (1.0 + t[i][j][k].abs()));
                }
            }
        }
    }
}

/// `int T_ijk(x, y) n_k(x) dS(x) = -8 pi delta_ij` with the pole `y` inside, 0 outside, for
/// both the free-space and the Blake stress (the image part is regular inside the surface).
#[test]
fn closed_surface_identity() {
    let c = [0.3, -0.2, 1.6];
    let mesh = Mesh::sphere(8, 1.0, c);
    let rule = GaussRule::square(8);
    let poles = [
        ([0.3, -0.2, 1.6], -8.0 * PI),
        ([0.6, 0.1, 1.3], -8.0 * PI),
        ([0.3, -0.2, 3.4], 0.0),
        ([2.0, 0.5, 0.7], 0.0),
    ];
    for domain in [Domain::FreeSpace, Domain::Wall] {
        for (y, expect) in poles {
            let mut s = [[0.0; 3]; 3];
            for e in 0..mesh.n_elements() {
                for (&[xi, eta], &w) in rule.points.iter().zip(&rule.weights) {
                    let sp = mesh.eval(e, xi, eta);
                    let t = stress_tensor(domain, sp.x, y);
                    for i in 0..3 {
                        for j in 0..3 {
                            s[i][j] += w
                                * sp.jacobian
                                * (0..3).map(|k| t[i][j][k] * sp.normal[k]).sum::<f64>();
                        }
                    }
                }
            }
            for i in 0..3 {
                for j in 0..3 {
                    let e = if i == j { expect } else { 0.0 };
                    assert!(
                        (s[i][j] - e).abs() < 1e-6 * 8.0 * PI,
                        "{domain:?} pole {y:?}: {s:?}"
                    );
                }
            }
        }
    }
}

/// The double-layer kernel of a constant density: `D[c] = c` inside, `0` outside.
#[test]
fn double_layer_of_a_constant_density() {
    let mesh = Mesh::sphere(8, 1.0, [0.0, 0.0, 1.5]);
    let rule = GaussRule::square(8);
    for domain in [Domain::FreeSpace, Domain::Wall] {
        for (x, inside) in [([0.2, 0.1, 1.4], true), ([0.0, 0.0, 3.0], false)] {
            let mut s = [[0.0; 3]; 3];
            for e in 0..mesh.n_elements() {
                for (&[xi, eta], &w) in rule.points.iter().zip(&rule.weights) {
                    let sp = mesh.eval(e, xi, eta);
                    let k = double_layer(domain, x, sp.x, sp.normal);
                    for i in 0..3 {
                        for j in 0..3 {
                            s[i][j] += w * sp.jacobian * k[i][j];
                        }
                    }
                }
            }
            for i in 0..3 {
                for j in 0..3 {
                    let e = if i == j && inside { 1.0 } else { 0.0 };
                    assert!((s[i][j] - e).abs() < 1e-6, "{domain:?} {x:?}: {s:?}");
                }
            }
        }
    }
}

#[test]
fn rotlet_free_space_and_wall_source_derivative() {
    let mut rng = Rng(6);
    for _ in 0..50 {
        let (x, y) = (rng.point_above_wall(), rng.point_above_wall());
        let r = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
        let r3 = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).powf(1.5);
        let rf = rotlet(Domain::FreeSpace, x, y);
        for m in 0..3 {
            let mut l = [0.0; 3];
            l[m] = 1.0;
            let lxr = [
                l[1] * r[2] - l[2] * r[1],
                l[2] * r[0] - l[0] * r[2],
                l[0] * r[1] - l[1] * r[0],
            ];
            for i in 0..3 {
                assert!((rf[i][m] - lxr[i] / r3).abs() < 1e-12 * (1.0 + 1.0 / r3));
            }
        }
        // Wall: (1/2) eps_klm d G^W_il / d y_k by central differences in the source position.
        let rw = rotlet(Domain::Wall, x, y);
        let h = 1e-5;
        let dgy = |k: usize| {
            let (mut yp, mut ym) = (y, y);
            yp[k] += h;
            ym[k] -= h;
            let (a, b) = (blake(x, yp), blake(x, ym));
            let mut d = [[0.0; 3]; 3];
            for i in 0..3 {
                for l in 0..3 {
                    d[i][l] = (a[i][l] - b[i][l]) / (2.0 * h);
                }
            }
            d
        };
        let d = [dgy(0), dgy(1), dgy(2)];
        for i in 0..3 {
            let fd = [
                0.5 * (d[1][i][2] - d[2][i][1]),
                0.5 * (d[2][i][0] - d[0][i][2]),
                0.5 * (d[0][i][1] - d[1][i][0]),
            ];
            for m in 0..3 {
                assert!(
                    (fd[m] - rw[i][m]).abs() < 1e-6 * (1.0 + fd[m].abs()),
                    "R{i}{m}: {} vs {}",
                    fd[m],
                    rw[i][m]
                );
            }
        }
    }
}
