//! The interior problem: linear elastic sphere under surface traction (REFERENCES.md, "Elastic
//! sphere").

use leuko::bie::Surface;
use leuko::deformation::ElasticMap;
use leuko::geometry::{GaussRule, Mesh};
use leuko::green::kelvinlet_traction;

/// `int P dS = -I` with the pole inside, 0 outside (Kelvinlet traction kernel).
#[test]
fn kelvinlet_traction_closed_surface_identity() {
    let mesh = Mesh::sphere(8, 1.0, [0.0; 3]);
    let rule = GaussRule::square(8);
    for nu in [0.0, 0.33, 0.49] {
        for (y, inside) in [([0.2, -0.1, 0.3], true), ([0.0, 0.0, 2.5], false)] {
            let mut s = [[0.0; 3]; 3];
            for e in 0..mesh.n_elements() {
                for (&[xi, eta], &w) in rule.points.iter().zip(&rule.weights) {
                    let sp = mesh.eval(e, xi, eta);
                    let p = kelvinlet_traction(sp.x, sp.normal, y, nu);
                    for l in 0..3 {
                        for k in 0..3 {
                            s[l][k] += w * sp.jacobian * p[l][k];
                        }
                    }
                }
            }
            for l in 0..3 {
                for k in 0..3 {
                    let e = if l == k && inside { -1.0 } else { 0.0 };
                    assert!((s[l][k] - e).abs() < 1e-6, "nu {nu} {y:?}: {s:?}");
                }
            }
        }
    }
}

/// Relative max error of the displacement of traction `S n` against the exact `u = E x` with
/// `E = [S - nu/(1+nu) tr(S) I] / (2 G)`, both without their rigid part.
fn constant_stress_error(level: usize, nu: f64, stress: [[f64; 3]; 3]) -> f64 {
    let map = ElasticMap::assemble(level, nu);
    let s: &Surface = &map.reference;
    let t: Vec<f64> = s
        .elements
        .iter()
        .flat_map(|g| (0..3).map(move |i| (0..3).map(|j| stress[i][j] * g.normal[j]).sum::<f64>()))
        .collect();
    let mut u = map.displacement(&t);
    let (a, w) = s.rigid_fit(&u);
    for (x, r) in u.iter_mut().zip(s.rigid_field(a, w)) {
        *x -= r;
    }
    let tr = stress[0][0] + stress[1][1] + stress[2][2];
    let strain =
        |i: usize, j: usize| (stress[i][j] - if i == j { nu / (1.0 + nu) * tr } else { 0.0 }) / 2.0;
    let mut exact: Vec<f64> = s
        .elements
        .iter()
        .flat_map(|g| (0..3).map(move |i| (0..3).map(|j| strain(i, j) * g.centre[j]).sum::<f64>()))
        .collect();
    let (a, w) = s.rigid_fit(&exact);
    for (x, r) in exact.iter_mut().zip(s.rigid_field(a, w)) {
        *x -= r;
    }
    let scale = exact.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    u.iter()
        .zip(&exact)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
        / scale
}

#[test]
fn constant_stress_gives_the_exact_linear_displacement() {
    let stress = [[1.0, 0.3, -0.2], [0.3, -0.5, 0.4], [-0.2, 0.4, 0.8]];
    for nu in [0.0, 0.33, 0.49] {
        let mut prev = f64::INFINITY;
        for level in [2, 4, 8] {
            let err = constant_stress_error(level, nu, stress);
            println!("nu {nu} level {level}: max relative displacement error {err:.2e}");
            assert!(err < prev, "error must fall with level: {err} after {prev}");
            if level == 8 {
                assert!(err < 5e-3, "nu {nu}: {err}");
            }
            prev = err;
        }
    }
}

/// Uniform pressure `p`: `u_r = -p (1 - 2 nu) r / E_Y`, `E_Y = 2 G (1 + nu)`.
#[test]
fn uniform_pressure_compresses_radially() {
    for nu in [0.2, 0.33] {
        let map = ElasticMap::assemble(4, nu);
        let s = &map.reference;
        let t: Vec<f64> = s
            .elements
            .iter()
            .flat_map(|g| g.normal.map(|v| -v))
            .collect();
        let u = map.displacement(&t);
        let exact = -(1.0 - 2.0 * nu) / (2.0 * (1.0 + nu));
        for (e, g) in s.elements.iter().enumerate() {
            let ur: f64 = (0..3).map(|i| u[3 * e + i] * g.centre[i]).sum::<f64>() / 1.0;
            assert!(
                (ur - exact).abs() < 1e-2 * exact.abs(),
                "nu {nu}: u_r = {ur}, exact {exact}"
            );
        }
    }
}

#[test]
fn cached_map_equals_a_fresh_one() {
    let t: Vec<f64> = (0..3 * 6 * 9)
        .map(|i| ((i * 7919) % 13) as f64 - 6.0)
        .collect();
    let fresh = ElasticMap::assemble(3, 0.33).displacement(&t);
    let cached = ElasticMap::cached(3, 0.33);
    assert_eq!(cached.displacement(&t), fresh);
    assert!(std::sync::Arc::ptr_eq(
        &cached,
        &ElasticMap::cached(3, 0.33)
    ));
}
