//! Accuracy per order: `cargo run --release -p leuko-fmm --example calibrate -- KERNEL WALL N GEOM
//! [ORDERS] [all]`; KERNEL laplace|stokeslet|stresslet|both|traction, WALL wall|free, GEOM
//! cube|spheres|wallspheres (radius-1 spheres centred at heights 1.2..4). The traction uses the
//! point normals as target normals and is checked against the direct sum on 200 targets.
#[path = "../tests/common/mod.rs"]
mod common;
use leuko_fmm::{Fmm, FmmOptions, KernelKind};
use std::time::Instant;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let kind = match a.get(1).map(|s| s.as_str()).unwrap_or("stokeslet") {
        "laplace" => KernelKind::Laplace,
        "stresslet" => KernelKind::Stresslet,
        "both" => KernelKind::StokesletStresslet,
        "traction" => KernelKind::StokesletTraction,
        _ => KernelKind::Stokeslet,
    };
    let wall = a.get(2).map(|s| s == "wall").unwrap_or(false);
    let n: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(10000);
    let geom = a.get(4).map(|s| s.as_str()).unwrap_or("cube");
    let orders: Vec<usize> = a
        .get(5)
        .map(|s| s.split(',').map(|x| x.parse().unwrap()).collect())
        .unwrap_or(vec![3, 4, 5, 6, 7, 8]);
    let (p, nn) = if geom == "spheres" {
        common::spheres(n.div_ceil(400), 400, 1)
    } else if geom == "wallspheres" {
        common::spheres_above_wall(
            n.div_ceil(500),
            500,
            1.0,
            &[1.2, 4.0, 2.3, 3.4, 1.6, 2.8],
            17,
        )
    } else {
        common::cube(n, 1)
    };
    let dens = common::random_density(p.len(), kind.density_dim(), 2);
    for &order in &orders {
        for digits in [3u32, 6, 9] {
            if digits != 3 + 3 * ((order as u32).saturating_sub(3) / 3).min(2) && a.get(6).is_none()
            {
                continue;
            }
            let opts = FmmOptions {
                digits,
                order: Some(order),
                max_leaf: std::env::var("MAXLEAF").ok().and_then(|s| s.parse().ok()),
                wall,
                ..FmmOptions::default()
            };
            let t0 = Instant::now();
            let f = Fmm::with_target_normals(kind, &p, Some(&nn), None, &nn, &opts).unwrap();
            let ts = t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let u = f.evaluate(&dens);
            let te = t0.elapsed().as_secs_f64();
            let err = if kind.needs_target_normals() {
                let mut r = common::Rng(3);
                let idx: Vec<usize> = (0..200)
                    .map(|_| ((r.uniform() * p.len() as f64) as usize).min(p.len() - 1))
                    .collect();
                let t: Vec<[f64; 3]> = idx.iter().map(|&i| p[i]).collect();
                let tn: Vec<[f64; 3]> = idx.iter().map(|&i| nn[i]).collect();
                let e = leuko_fmm::direct::direct_with_target_normals(
                    kind,
                    wall,
                    &p,
                    None,
                    Some(&t),
                    Some(&tn),
                    &dens,
                );
                let ui: Vec<f64> = idx
                    .iter()
                    .flat_map(|&i| u[3 * i..3 * i + 3].to_vec())
                    .collect();
                common::rel_l2(&ui, &e)
            } else {
                common::rel_error_sampled(kind, wall, &p, &p, &nn, &dens, &u, 100, 3)
            };
            println!("{:?} wall={wall} n={} order={order} digits={digits} m2l={} levels={} setup={ts:.3}s eval={te:.3}s err={err:.2e}", kind, p.len(), f.m2l_method(), f.tree().levels());
        }
    }
}
#[allow(dead_code)]
fn unused() {}
