//! Accuracy per order: `cargo run --release -p leuko-fmm --example calibrate -- KERNEL WALL N GEOM`.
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
            };
            let t0 = Instant::now();
            let f = Fmm::new(kind, &p, Some(&nn), None, &opts).unwrap();
            let ts = t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let u = f.evaluate(&dens);
            let te = t0.elapsed().as_secs_f64();
            let err = common::rel_error_sampled(kind, wall, &p, &p, &nn, &dens, &u, 100, 3);
            println!("{:?} wall={wall} n={} order={order} digits={digits} m2l={} levels={} setup={ts:.3}s eval={te:.3}s err={err:.2e}", kind, p.len(), f.m2l_method(), f.tree().levels());
        }
    }
}
#[allow(dead_code)]
fn unused() {}
