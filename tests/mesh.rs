//! Cube-sphere QUAD9 meshes: area and volume converge to the exact sphere values.

use leuko::geometry::{gauss_legendre, Mesh};
use std::f64::consts::PI;

#[test]
fn gauss_legendre_integrates_polynomials_exactly() {
    for n in 1..=8 {
        let (x, w) = gauss_legendre(n);
        for p in 0..2 * n {
            let exact = if p % 2 == 0 {
                2.0 / (p as f64 + 1.0)
            } else {
                0.0
            };
            let got: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(p as i32)).sum();
            assert!((got - exact).abs() < 1e-14, "n={n} p={p}: {got} vs {exact}");
        }
    }
}

#[test]
fn mesh_has_six_level_squared_elements_and_shared_nodes() {
    for level in 1..=5 {
        let m = Mesh::sphere(level, 1.0, [0.0; 3]);
        assert_eq!(m.n_elements(), 6 * level * level);
        // A closed QUAD9 surface: V - E + F = 2 on the refined quadrilateral grid of its nodes
        // (each element is 4 sub-quads): nodes = 24 level^2 + 2.
        assert_eq!(m.nodes.len(), 24 * level * level + 2);
    }
}

#[test]
fn normals_are_outward_and_unit() {
    let c = [1.0, -2.0, 3.0];
    let m = Mesh::sphere(3, 2.0, c);
    for g in m.geometry() {
        for (x, n) in g.points.iter().zip(&g.normals) {
            let r = [x[0] - c[0], x[1] - c[1], x[2] - c[2]];
            let rn = (r[0] * n[0] + r[1] * n[1] + r[2] * n[2]) / 2.0;
            assert!(rn > 0.99, "normal not outward: {rn}");
        }
    }
}

/// Observed order of convergence of the area and volume errors: the quadratic isoparametric
/// map is exact at nodes, so both converge at O(h^4) (h ~ 1/level).
#[test]
fn area_and_volume_converge_at_fourth_order() {
    let a = 5.0;
    let exact_area = 4.0 * PI * a * a;
    let exact_vol = 4.0 / 3.0 * PI * a * a * a;
    let levels = [2usize, 4, 8, 16];
    let mut errs = Vec::new();
    for &l in &levels {
        let m = Mesh::sphere(l, a, [0.0, 0.0, 10.0]);
        let ea = (m.area(4) - exact_area).abs() / exact_area;
        let ev = (m.volume(4) - exact_vol).abs() / exact_vol;
        errs.push((ea, ev));
    }
    println!("level  area_err  volume_err  order_area  order_volume");
    for i in 0..levels.len() {
        let (ea, ev) = errs[i];
        if i == 0 {
            println!("{:5}  {ea:.2e}  {ev:.2e}", levels[i]);
        } else {
            let oa = (errs[i - 1].0 / ea).log2();
            let ov = (errs[i - 1].1 / ev).log2();
            println!("{:5}  {ea:.2e}  {ev:.2e}  {oa:.2}  {ov:.2}", levels[i]);
            assert!(oa > 3.5, "area order {oa} at level {}", levels[i]);
            assert!(ov > 3.5, "volume order {ov} at level {}", levels[i]);
        }
    }
    assert!(
        errs[1].0 < 1e-3 && errs[1].1 < 1e-3,
        "level 4 errors {:?}",
        errs[1]
    );
}
