//! Benchmarks with in-run baselines (ratios, not absolute times, are the figures to compare):
//! - mobility solve (dense operator + GMRES) against a direct LU (faer) of the same dense
//!   system, two cells near the wall, mesh levels 4 and 8;
//! - the MCAP log's cost: the same run with and without `run.mcap` (goal: at most 5% slower).
//!
//! `cargo bench --bench solve` (add `-- --quick` for the CI smoke run).

use faer::linalg::solvers::Solve;
use leuko::bie::{LinearOperator, Surface};
use leuko::green::Domain;
use leuko::mobility::{
    assemble_double_layer, rhs, solve_with, FarField, MobilityOperator, MobilityOptions,
};
use leuko::output::McapLog;
use leuko::scene::Scene;
use leuko::simulation::Simulation;
use leuko::summary::Summary;
use std::time::Instant;

fn best_of<T>(n: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..n {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(r);
    }
    (best, out.unwrap())
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    println!("| case | unknowns | assembly (s) | GMRES solve (s) | iterations | LU solve (s) | GMRES / LU |");
    println!("|---|---|---|---|---|---|---|");
    for level in if quick { vec![4] } else { vec![4, 8] } {
        let s = vec![
            Surface::sphere(level, 1.0, [0.0, 0.0, 1.5]),
            Surface::sphere(level, 1.0, [2.5, 0.0, 1.8]),
        ];
        let opts = MobilityOptions::default();
        let (ta, k) = best_of(1, || assemble_double_layer(&s, Domain::Wall, opts.near));
        let (f, t) = ([[1.0, 0.0, -0.5], [0.0, 0.5, 0.0]], [[0.0; 3]; 2]);
        let (tg, sol) = best_of(3, || {
            solve_with(
                &s,
                &k,
                Domain::Wall,
                FarField { shear_rate: 1.0 },
                &f,
                &t,
                &opts,
            )
            .unwrap()
        });
        // Baseline: the same completed operator as an explicit matrix, LU-factored and solved.
        let op = MobilityOperator::new(&s, &k, false);
        let n = op.dim();
        let a = leuko::bie::to_matrix(&op);
        let b = rhs(&s, Domain::Wall, FarField { shear_rate: 1.0 }, &f, &t);
        let bm = faer::Mat::<f64>::from_fn(n, 1, |i, _| b[i]);
        let (tl, _) = best_of(3, || a.partial_piv_lu().solve(&bm));
        println!(
            "| 2 cells, level {level} | {n} | {ta:.3} | {tg:.4} | {} | {tl:.4} | {:.3} |",
            sol.gmres.iterations,
            tg / tl
        );
    }

    // Logging cost: a run of an elastic and a rigid cell with and without the MCAP observer.
    let steps = if quick { 10 } else { 40 };
    let text = format!(
        "name = 'bench'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\n[numerics]\nmesh_level = 4\n\
         [time]\nduration_s = 1.0\ndt_max_s = 0.001\nsteps = {steps}\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 10.0]\nshear_modulus_pa = 2.0\n\
         [[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 15.0, 12.0]\nshear_modulus_pa = 5.0\n"
    );
    let scene = Scene::parse(&text).unwrap();
    let sim = Simulation::from_scene(&scene).unwrap();
    let dir = std::env::temp_dir().join(format!("leuko-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (plain, _) = best_of(2, || {
        let mut s = Summary::new("bench", 0);
        sim.run(&mut [&mut s]).unwrap();
    });
    let (logged, _) = best_of(2, || {
        let mut s = Summary::new("bench", 0);
        let tri = (0..sim.cells.len()).map(|c| sim.triangles(c)).collect();
        let mut m = McapLog::create(&dir.join("run.mcap"), "bench", &text, tri, true).unwrap();
        sim.run(&mut [&mut s, &mut m]).unwrap();
        m.finish().unwrap();
    });
    println!(
        "\n| run ({steps} steps, 2 elastic cells, level 4) | seconds | ratio |\n|---|---|---|"
    );
    println!("| summary only | {plain:.3} | 1 |");
    println!(
        "| summary + run.mcap | {logged:.3} | {:.3} |",
        logged / plain
    );
}
