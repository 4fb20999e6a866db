//! FMM benchmark: `cargo run --release -p leuko-fmm --example bench -- [--kernel stokeslet|traction|..]
//! [--wall] [--geometry cube|spheres|wallspheres|npy:PREFIX] [--n 1e4,1e5] [--digits 3,6,9] [--max-leaf M] [--order P] [--repeat R]`.
//!
//! Prints one JSON line per (N, digits): setup and evaluate seconds, measured relative L2 error
//! on 200 random targets against the direct sum, points per second, the direct-sum time measured
//! on a subset of targets and extrapolated to all, and their ratio. Also the P2P Stokeslet rate.
#[path = "../tests/common/mod.rs"]
mod common;
use leuko_fmm::kernel::{
    Kernel, NormalTargets, Sources, Stokeslet, StokesletTraction, TargetKernel, Targets,
};
use leuko_fmm::{direct::direct_with_target_normals, Fmm, FmmOptions, KernelKind};
use std::time::Instant;

fn arg(a: &[String], k: &str) -> Option<String> {
    a.iter()
        .position(|x| x == k)
        .and_then(|i| a.get(i + 1).cloned())
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let kind = match arg(&a, "--kernel").as_deref().unwrap_or("stokeslet") {
        "laplace" => KernelKind::Laplace,
        "stresslet" => KernelKind::Stresslet,
        "both" | "stokeslet+stresslet" => KernelKind::StokesletStresslet,
        // Traction at the points with their normals as target normals (adjoint double layer).
        "traction" => KernelKind::StokesletTraction,
        _ => KernelKind::Stokeslet,
    };
    let wall = a.iter().any(|x| x == "--wall");
    let geom = arg(&a, "--geometry").unwrap_or("cube".into());
    let ns: Vec<usize> = arg(&a, "--n")
        .unwrap_or("1e4".into())
        .split(',')
        .map(|s| s.parse::<f64>().unwrap() as usize)
        .collect();
    let digits: Vec<u32> = arg(&a, "--digits")
        .unwrap_or("6".into())
        .split(',')
        .map(|s| s.parse().unwrap())
        .collect();
    let max_leaf = arg(&a, "--max-leaf").map(|s| s.parse().unwrap());
    let order = arg(&a, "--order").map(|s| s.parse().unwrap());
    // Evaluations per plan; the least time is reported.
    let repeat: usize = arg(&a, "--repeat").map_or(1, |s| s.parse().unwrap());
    if a.iter().any(|x| x == "--p2p") {
        let (p, _) = common::cube(4096, 3);
        let f = common::random_density(p.len(), 3, 4);
        let mut q = vec![0.0; 3 * p.len()];
        for s in 0..p.len() {
            for c in 0..3 {
                q[c * p.len() + s] = f[3 * s + c];
            }
        }
        let x: [Vec<f64>; 3] = std::array::from_fn(|d| p.iter().map(|v| v[d]).collect());
        let t0 = Instant::now();
        let reps = 20;
        use rayon::prelude::*;
        let tot: f64 = (0..reps * 16)
            .into_par_iter()
            .map(|r| {
                let b = (r % 16) * 256;
                let t = Targets {
                    x: &x[0][b..b + 256],
                    y: &x[1][b..b + 256],
                    z: &x[2][b..b + 256],
                };
                let mut out = vec![0.0; 3 * 256];
                Stokeslet.p2p(
                    &Sources {
                        x: &x[0],
                        y: &x[1],
                        z: &x[2],
                        q: &q,
                    },
                    &t,
                    &mut out,
                );
                out[0]
            })
            .sum();
        let dt = t0.elapsed().as_secs_f64();
        let pairs = (reps * 16 * 256 * 4096) as f64;
        println!(
            "{{\"p2p_stokeslet_pairs_per_second\":{:.3e},\"threads\":{},\"check\":{}}}",
            pairs / dt,
            rayon::current_num_threads(),
            tot.is_finite()
        );
        // The traction kernel (normals at the targets).
        let (_, nrm) = common::cube(4096, 5);
        let nx: [Vec<f64>; 3] = std::array::from_fn(|d| nrm.iter().map(|v| v[d]).collect());
        let t0 = Instant::now();
        let tot: f64 = (0..reps * 16)
            .into_par_iter()
            .map(|r| {
                let b = (r % 16) * 256;
                let t = NormalTargets {
                    t: Targets {
                        x: &x[0][b..b + 256],
                        y: &x[1][b..b + 256],
                        z: &x[2][b..b + 256],
                    },
                    nx: &nx[0][b..b + 256],
                    ny: &nx[1][b..b + 256],
                    nz: &nx[2][b..b + 256],
                };
                let mut out = vec![0.0; 3 * 256];
                StokesletTraction.p2p(
                    &Sources {
                        x: &x[0],
                        y: &x[1],
                        z: &x[2],
                        q: &q,
                    },
                    &t,
                    &mut out,
                );
                out[0]
            })
            .sum();
        let dt = t0.elapsed().as_secs_f64();
        println!(
            "{{\"p2p_traction_pairs_per_second\":{:.3e},\"threads\":{},\"check\":{}}}",
            pairs / dt,
            rayon::current_num_threads(),
            tot.is_finite()
        );
        return;
    }
    for &n in &ns {
        let (p, nn) = if geom == "spheres" {
            common::spheres(n.div_ceil(864), 864, 1)
        } else if geom == "wallspheres" {
            // Radius-1 spheres at heights 1.2 .. 4 (3 per row in x, rows in y).
            common::spheres_above_wall(
                n.div_ceil(864),
                864,
                1.0,
                &[1.2, 4.0, 2.3, 3.4, 1.6, 2.8],
                1,
            )
        } else if let Some(prefix) = geom.strip_prefix("npy:") {
            // A run's points: PREFIX_src.npy and PREFIX_nrm.npy, (n, 3) each (`--n` ignored).
            let read = |s: &str| {
                let a = leuko_fmm::npy::read(std::path::Path::new(&format!("{prefix}_{s}.npy")))
                    .unwrap_or_else(|e| panic!("{e}"));
                a.data
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect::<Vec<_>>()
            };
            (read("src"), read("nrm"))
        } else {
            common::cube(n, 1)
        };
        let dens = common::random_density(p.len(), kind.density_dim(), 2);
        // Direct sum on a subset of targets, extrapolated.
        let m = 200.min(p.len());
        let mut r = common::Rng(5);
        let idx: Vec<usize> = (0..m)
            .map(|_| ((r.uniform() * p.len() as f64) as usize).min(p.len() - 1))
            .collect();
        let sub: Vec<[f64; 3]> = idx.iter().map(|&i| p[i]).collect();
        let sub_n: Vec<[f64; 3]> = idx.iter().map(|&i| nn[i]).collect();
        let t0 = Instant::now();
        let exact =
            direct_with_target_normals(kind, wall, &p, Some(&nn), Some(&sub), Some(&sub_n), &dens);
        let t_direct = t0.elapsed().as_secs_f64() * p.len() as f64 / m as f64;
        for &d in &digits {
            let opts = FmmOptions {
                digits: d,
                order,
                max_leaf,
                wall,
                ..FmmOptions::default()
            };
            let t0 = Instant::now();
            let f = Fmm::with_target_normals(kind, &p, Some(&nn), None, &nn, &opts).unwrap();
            let ts = t0.elapsed().as_secs_f64();
            let mut te = f64::INFINITY;
            let mut u = Vec::new();
            for _ in 0..repeat {
                let t0 = Instant::now();
                u = f.evaluate(&dens);
                te = te.min(t0.elapsed().as_secs_f64());
            }
            let w = f.tree().work();
            let td = kind.target_dim();
            let (mut num, mut den) = (0.0, 0.0);
            for (j, &i) in idx.iter().enumerate() {
                for c in 0..td {
                    num += (u[i * td + c] - exact[j * td + c]).powi(2);
                    den += exact[j * td + c].powi(2);
                }
            }
            println!(
                "{{\"kernel\":\"{}\",\"wall\":{wall},\"geometry\":\"{geom}\",\"n\":{},\"digits\":{d},\"order\":{},\"levels\":{},\"boxes\":{},\"setup_seconds\":{ts:.3},\"evaluate_seconds\":{te:.3},\"rel_err\":{:.2e},\"points_per_second\":{:.3e},\"direct_seconds_extrapolated\":{t_direct:.3},\"speedup_vs_direct\":{:.1},\"threads\":{},\"work\":{{\"p2p_real\":{},\"p2p_image\":{},\"u_entries\":{},\"v_pairs\":{},\"m2p_targets\":{},\"p2l_sources\":{}}},\"model_cost\":{:.4e},\"root_width\":{:.4}}}",
                kind.name(), p.len(), f.order(), f.tree().levels(), f.tree().boxes.len(), (num / den).sqrt(), p.len() as f64 / te, t_direct / te, rayon::current_num_threads(),
                w.p2p_real, w.p2p_image, w.u_entries, w.v_pairs, w.m2p_targets, w.p2l_sources,
                f.cost_model().cost(&w), f.tree().width
            );
        }
    }
}
