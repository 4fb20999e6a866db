//! Seed Figs. 5-6: two elastic cells (G = 8 kPa) colliding in wall shear. Runs
//! `cases/fig5_collision.toml`, prints the lower cell's height drop and recovery, and charts
//! height against x for both cells (docs/figures/fig5_height_vs_x.{svg,png}).
//! `cargo run --release --example fig5 [-- OUT_DIR]`

use leuko::chart::{line_chart, Axes, Series};
use leuko::scene::Scene;
use leuko::simulation::Simulation;
use leuko::summary::Summary;
use std::path::{Path, PathBuf};

fn main() {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "docs/figures".into()),
    );
    std::fs::create_dir_all(&out).expect("create the output folder");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/fig5_collision.toml");
    let scene = Scene::load(&path).expect("case file");
    let sim = Simulation::from_scene(&scene).expect("runnable");
    let t0 = std::time::Instant::now();
    let mut summary = Summary::new(&scene.name, scene.seed);
    sim.run(&mut [&mut summary]).expect("run");
    summary.finish();
    let wall = t0.elapsed().as_secs_f64();
    let (up, low) = (&summary.cells[0], &summary.cells[1]);
    let z = |p: &[[f64; 3]]| p.iter().map(|x| x[2]).collect::<Vec<_>>();
    let (zu, zl) = (z(&up.position_um), z(&low.position_um));
    let (kmin, zmin) =
        zl.iter().enumerate().fold(
            (0, f64::INFINITY),
            |a, (k, &v)| if v < a.1 { (k, v) } else { a },
        );
    let zmax_up = zu.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let gap_min = up
        .position_um
        .iter()
        .zip(&low.position_um)
        .map(|(a, b)| {
            let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
            d - scene.cells[0].radius_um - scene.cells[1].radius_um
        })
        .fold(f64::INFINITY, f64::min);
    let min_ar = summary.stats()[1].min_aspect_ratio;
    println!("| quantity | value |\n|---|---|");
    println!("| steps (wall time) | {} ({wall:.0} s) |", summary.steps);
    println!("| lower cell start height (um) | {:.3} |", zl[0]);
    println!(
        "| lower cell minimum height (um), at x (um) | {zmin:.3} at x = {:.2} |",
        low.position_um[kmin][0]
    );
    println!("| lower cell height drop (um) | {:.3} |", zl[0] - zmin);
    println!(
        "| lower cell final height (um) | {:.3} |",
        zl.last().unwrap()
    );
    println!(
        "| upper cell start / highest / final height (um) | {:.3} / {zmax_up:.3} / {:.3} |",
        zu[0],
        zu.last().unwrap()
    );
    println!("| smallest surface gap between the cells (um) | {gap_min:.3} |");
    println!("| smallest aspect ratio of the lower cell | {min_ar:.4} |");
    let series = |name: &str, s: &leuko::summary::CellSeries| Series {
        name: name.into(),
        points: s.position_um.iter().map(|p| (p[0], p[2])).collect(),
        dashed: false,
    };
    let start = |name: &str, z: f64, x0: f64, x1: f64| Series {
        name: name.into(),
        points: vec![(x0, z), (x1, z)],
        dashed: true,
    };
    let xmax = up.position_um.last().unwrap()[0];
    let all = [
        series("upper cell", up),
        series("lower cell", low),
        start("upper start height", zu[0], -9.0, xmax),
        start("lower start height", zl[0], 0.0, xmax),
    ];
    for ext in ["svg", "png"] {
        line_chart(
            &out.join(format!("fig5_height_vs_x.{ext}")),
            &Axes {
                title: "Two-cell collision in wall shear (G = 8 kPa): centre height vs x",
                x_label: "x (um)",
                y_label: "centre height z (um)",
                log_x: false,
                log_y: false,
            },
            &all,
        )
        .unwrap();
    }
    println!("\nchart: {}", out.join("fig5_height_vs_x.svg").display());
}
