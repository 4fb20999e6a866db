//! A small Chang-Tees-Hammer (2000) state diagram: a rigid cell rolling at 100/s on bonds with
//! the seed's parameters except the unstressed off-rate `k_r0` and Bell's reactive compliance
//! `r0`, swept. Each point is classified from the mean x velocity over the second half of the
//! run, `v`, against the cell's free (unbonded) velocity `v_free` at the same height:
//! firm adhesion `v < 0.02 v_free`, no adhesion `v > 0.5 v_free`, rolling between.
//! Prints the table and charts docs/figures/state_diagram.{svg,png}.
//!
//! `cargo run --release --example state_diagram [-- --duration S --out DIR]`

use leuko::chart::{line_chart, Axes, Series};
use leuko::scene::Scene;
use leuko::simulation::Simulation;
use leuko::summary::Summary;
use rayon::prelude::*;
use std::path::PathBuf;

pub const FIRM: f64 = 0.02;
pub const NONE: f64 = 0.5;
const K_R0: [f64; 5] = [0.1, 1.0, 10.0, 100.0, 1000.0];
const R0_NM: [f64; 4] = [0.001, 0.01, 0.039, 0.1];

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    let duration: f64 = arg("--duration")
        .map(|s| s.parse().expect("--duration S"))
        .unwrap_or(0.2);
    let out = PathBuf::from(arg("--out").unwrap_or_else(|| "docs/figures".into()));
    std::fs::create_dir_all(&out).expect("create the output folder");
    let jobs: Vec<(f64, f64)> = R0_NM
        .iter()
        .flat_map(|&r0| K_R0.iter().map(move |&k| (r0, k)))
        .collect();
    let results: Vec<(f64, f64, f64, f64, f64)> = jobs
        .par_iter()
        .map(|&(r0, kr)| {
            let mut scene =
                Scene::load(std::path::Path::new("cases/fig8_rolling_rigid.toml")).expect("case");
            let a = scene.adhesion.as_mut().unwrap();
            a.r0_nm = r0;
            a.k_r0_per_s = kr;
            scene.time.as_mut().unwrap().duration_s = duration;
            let sim = Simulation::from_scene(&scene).expect("simulation");
            let mut summary = Summary::new(&scene.name, scene.seed);
            sim.run(&mut [&mut summary]).expect("run");
            summary.finish();
            let s = &summary.cells[0];
            let free = s.velocity_um_per_s[0][0];
            let half = s.time_s.iter().position(|&t| t >= 0.5 * duration).unwrap();
            let last = s.time_s.len() - 1;
            let v = (s.position_um[last][0] - s.position_um[half][0])
                / (s.time_s[last] - s.time_s[half]);
            let bonds = summary.stats()[0].adhesion.as_ref().unwrap().mean_bonds;
            (r0, kr, v, free, bonds)
        })
        .collect();
    println!("v / v_free over the second half of {duration} s (mean bonds); F firm adhesion, R rolling, N no adhesion");
    print!("| r0 (nm) \\ k_r0 (1/s) |");
    for k in K_R0 {
        print!(" {k} |");
    }
    println!();
    println!("|---|{}", "---|".repeat(K_R0.len()));
    let mut series = Vec::new();
    for r0 in R0_NM {
        print!("| {r0} |");
        let mut pts = Vec::new();
        for k in K_R0 {
            let &(_, _, v, free, bonds) = results.iter().find(|r| r.0 == r0 && r.1 == k).unwrap();
            let x = v / free;
            let regime = if x < FIRM {
                "F"
            } else if x > NONE {
                "N"
            } else {
                "R"
            };
            print!(" {regime} {x:.3} ({bonds:.1}) |");
            pts.push((k, x.max(1e-4)));
        }
        println!();
        series.push(Series {
            name: format!("r0 = {r0} nm"),
            points: pts,
            dashed: false,
        });
    }
    for (y, name) in [(FIRM, "firm adhesion below"), (NONE, "no adhesion above")] {
        series.push(Series {
            name: name.into(),
            points: vec![(K_R0[0], y), (*K_R0.last().unwrap(), y)],
            dashed: true,
        });
    }
    for ext in ["svg", "png"] {
        line_chart(
            &out.join(format!("state_diagram.{ext}")),
            &Axes {
                title: "Rigid cell at 100/s: velocity over free velocity vs k_r0 and r0",
                x_label: "unstressed off-rate k_r0 (1/s)",
                y_label: "v / v_free (second half)",
                log_x: true,
                log_y: true,
            },
            &series,
        )
        .expect("chart");
    }
    println!("wrote {}/state_diagram.svg, .png", out.display());
}
