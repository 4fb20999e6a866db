//! Where the wall FMM's error comes from: the absolute error of the free-space Stokeslet, of
//! the wall Stokeslet and of its image part alone (wall minus free, against the direct sums),
//! per target height band. `cargo run --release -p leuko-fmm --example wall_error -- N
//! ORDERS [LIFT]`: N cube points (z from 0.05 + LIFT), 300 targets; `FMASK=1,1,0` keeps only
//! some force components.
#[path = "../tests/common/mod.rs"]
mod common;
use leuko_fmm::{direct::direct, Fmm, FmmOptions, KernelKind};
fn norm(a: &[f64]) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}
fn diff(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x - y).collect()
}
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let n: usize = a[1].parse().unwrap();
    let orders: Vec<usize> = a[2].split(',').map(|x| x.parse().unwrap()).collect();
    let lift: f64 = a.get(3).map(|s| s.parse().unwrap()).unwrap_or(0.0);
    let (mut p, _) = common::cube(n, 1);
    for q in p.iter_mut() {
        q[2] += lift;
    }
    let mut f = common::random_density(n, 3, 2);
    if let Ok(m) = std::env::var("FMASK") {
        let m: Vec<f64> = m.split(',').map(|x| x.parse().unwrap()).collect();
        for (i, v) in f.iter_mut().enumerate() {
            *v *= m[i % 3];
        }
    }
    let t: Vec<[f64; 3]> = p.iter().step_by(n / 300).cloned().collect();
    let idx: Vec<usize> = (0..n).step_by(n / 300).collect();
    let df = direct(KernelKind::Stokeslet, false, &p, None, Some(&t), &f);
    let dw = direct(KernelKind::Stokeslet, true, &p, None, Some(&t), &f);
    let di = diff(&dw, &df);
    println!(
        "|u_free| {:.3e} |u_wall| {:.3e} |u_image| {:.3e}",
        norm(&df),
        norm(&dw),
        norm(&di)
    );
    for &o in &orders {
        let mk = |wall| {
            let opts = FmmOptions {
                digits: 6,
                order: Some(o),
                max_leaf: None,
                wall,
                ..FmmOptions::default()
            };
            let fm = Fmm::new(KernelKind::Stokeslet, &p, None, None, &opts).unwrap();
            let u = fm.evaluate(&f);
            idx.iter()
                .flat_map(|&i| u[3 * i..3 * i + 3].to_vec())
                .collect::<Vec<f64>>()
        };
        let uf = mk(false);
        let uw = mk(true);
        let ui = diff(&uw, &uf);
        let ef = norm(&diff(&uf, &df));
        let ew = norm(&diff(&uw, &dw));
        let ei = norm(&diff(&ui, &di));
        for (lo, hi) in [(0.0, 0.15), (0.15, 0.4), (0.4, 0.8), (0.8, 9.0)] {
            let sel: Vec<usize> = (0..t.len())
                .filter(|&k| t[k][2] >= lo && t[k][2] < hi)
                .collect();
            let pick = |v: &[f64]| {
                sel.iter()
                    .flat_map(|&k| v[3 * k..3 * k + 3].to_vec())
                    .collect::<Vec<f64>>()
            };
            println!("  z in [{lo},{hi}) n={}: abs err free {:.2e} image {:.2e}, |u_free| {:.2e} |u_img| {:.2e}", sel.len(), norm(&diff(&pick(&uf), &pick(&df))), norm(&diff(&pick(&ui), &pick(&di))), norm(&pick(&df)), norm(&pick(&di)));
        }
        println!("order {o}: abs err free {ef:.3e} wall {ew:.3e} image-only {ei:.3e} | rel free {:.2e} wall {:.2e} image/|image| {:.2e}", ef / norm(&df), ew / norm(&dw), ei / norm(&di));
    }
}
