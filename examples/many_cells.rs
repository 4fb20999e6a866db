//! Many cells: time of one full step evaluation (forces, mobility, traction, deformation) with
//! the FMM operators against the number of cells, beside the dense operators where they fit;
//! GMRES iterations and memory. Also writes `cases/suspension_200.toml`.
//!
//! `cargo run --release --example many_cells [-- --quick] [--no-precondition] [--no-dense] [--cells N] [--write-case]`

use leuko::scene::{random_centres, Scene};
use leuko::simulation::Simulation;
use std::time::Instant;

/// A suspension of `n` elastic cells (a = 4 um, G = 1 kPa) at ~6% volume fraction above the
/// wall in shear 100/s, as scene text.
fn suspension(n: usize, operator: &str, seed: u64) -> String {
    let pre = if std::env::args().any(|a| a == "--no-precondition") {
        "preconditioner = \"none\"\n"
    } else {
        ""
    };
    suspension_with(n, operator, seed, pre)
}

fn suspension_with(n: usize, operator: &str, seed: u64, extra: &str) -> String {
    // 200 cells: 750 x 750 x 40 um (volume fraction 0.24%; an earlier comment said 150 um, which
    // the formula never gave). `leuko bench` measures a denser suspension (6.7%).
    let side = (n as f64 * 112_500.0 / 40.0).sqrt();
    let c = random_centres(n, 4.0, 0.5, [0.0, 0.0, 5.0], [side, side, 45.0], seed).unwrap();
    let mut s = format!(
        "name = \"suspension of {n} deformable cells\"\nseed = {seed}\n\n[flow]\nviscosity_pa_s = 1.0e-3\nshear_rate_per_s = 100.0\n\n[numerics]\nmesh_level = 4\ngmres_tolerance = 1e-4\noperator = \"{operator}\"\nfar_field_points = \"centre\"\n{extra}\n[forces]\n\n[time]\nduration_s = 0.01\ndt_max_s = 0.0005\nscheme = \"euler\"\n"
    );
    for x in c {
        s += &format!(
            "\n[[cells]]\nradius_um = 4.0\ncenter_um = [{:.3}, {:.3}, {:.3}]\nshear_modulus_pa = 1000.0\n",
            x[0], x[1], x[2]
        );
    }
    s
}

/// Peak resident memory (MB) so far.
fn rss_mb() -> f64 {
    leuko_fmm::memory::peak_resident_bytes().map_or(f64::NAN, |b| b as f64 / 1e6)
}

fn time_step(text: &str) -> (f64, usize, usize) {
    let scene = Scene::parse(text).expect("valid scene");
    let sim = Simulation::from_scene(&scene).expect("runnable");
    let t0 = Instant::now();
    let r = sim.solve_state(&sim.initial).expect("solve");
    (
        t0.elapsed().as_secs_f64(),
        r.mobility_iterations,
        r.traction_iterations,
    )
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--write-case") {
        let text = suspension(200, "auto", 200);
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/cases/suspension_200.toml");
        let header = "# 200 deformable cells (a = 4 um, G = 1 kPa, nu = 0.33) placed at random (seed 200) in a\n# 750 x 750 x 40 um box above the wall (volume fraction 0.24%), shear 100/s: the many-cell\n# benchmark scene.\n# Written by `cargo run --release --example many_cells -- --write-case`.\n";
        std::fs::write(path, format!("{header}{text}")).expect("write the case");
        println!("wrote {path}");
        return;
    }
    let quick = args.iter().any(|a| a == "--quick");
    let only: Option<usize> = args
        .iter()
        .position(|a| a == "--cells")
        .and_then(|i| args.get(i + 1)?.parse().ok());
    let sizes: Vec<usize> = match only {
        Some(n) => vec![n],
        None if quick => vec![10, 50],
        None => vec![10, 20, 30, 50, 100, 200, 400],
    };
    let sizes = &sizes[..];
    println!("| cells | unknowns | FMM step (s) | per cell (ms) | GMRES mobility / traction | dense step (s) | dense / FMM | peak RSS (MB) |");
    println!("|---|---|---|---|---|---|---|---|");
    let mut first: Option<(usize, f64)> = None;
    // Warm-up: the FMM's translation operators are computed once per process and cached.
    time_step(&suspension(sizes[0], "fmm", sizes[0] as u64));
    for &n in sizes {
        let (t, m, tr) = time_step(&suspension(n, "fmm", n as u64));
        let dense = if n <= 50 && !args.iter().any(|a| a == "--no-dense") {
            let (td, _, _) = time_step(&suspension(n, "dense", n as u64));
            format!("{td:.2} | {:.2}", td / t)
        } else {
            "- | -".into()
        };
        println!(
            "| {n} | {} | {t:.2} | {:.1} | {m} / {tr} | {dense} | {:.0} |",
            3 * 96 * n,
            1e3 * t / n as f64,
            rss_mb()
        );
        if n >= 50 {
            match first {
                None => first = Some((n, t)),
                Some((n0, t0)) => println!(
                    "  growth from {n0} cells: {:.2}x time for {:.1}x cells ({:.2}x linear)",
                    t / t0,
                    n as f64 / n0 as f64,
                    (t / t0) / (n as f64 / n0 as f64)
                ),
            }
        }
    }
}
