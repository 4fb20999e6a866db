//! Speed against accuracy of the many-cell step: error of the cells' velocities against a fine
//! dense reference (mesh level 6) against the time of one step evaluation (forces, mobility,
//! traction, deformation), for the three knobs: mesh level (dense), FMM digits (level 4) and
//! far-field quadrature (Gauss 3x3 or one centre point per element), and the GMRES tolerance;
//! and over 10 steps, the own-block reuse threshold (FMM, against no reuse).
//! 12 elastic cells near the wall. Writes docs/figures/accuracy_vs_cost.{svg,png}.
//! `cargo run --release --example accuracy [-- OUT_DIR]`

use leuko::chart::{line_chart, Axes, Series};
use leuko::geometry::vec3::{norm, sub};
use leuko::scene::{random_centres, Scene};
use leuko::simulation::{Observer, Simulation, StateSolution, StepReport};
use std::path::PathBuf;
use std::time::Instant;

fn scene(level: usize, numerics: &str) -> String {
    scene_tol(level, numerics, 1e-7)
}

/// The lubrication cut-off is fixed (not the level-dependent default) so that the mesh-level
/// front compares one model.
fn scene_tol(level: usize, numerics: &str, tol: f64) -> String {
    let c = random_centres(12, 4.0, 0.5, [0.0, 0.0, 5.0], [40.0, 30.0, 20.0], 12).unwrap();
    let mut s = format!(
        "name = \"accuracy\"\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\n[numerics]\nmesh_level = {level}\ngmres_tolerance = {tol:e}\n{numerics}\n[forces]\nlubrication_cutoff = 0.2\n[time]\nduration_s = 0.01\n"
    );
    for x in c {
        s += &format!(
            "[[cells]]\nradius_um = 4.0\ncenter_um = [{:.3}, {:.3}, {:.3}]\nshear_modulus_pa = 1000.0\n",
            x[0], x[1], x[2]
        );
    }
    s
}

/// Time of the second evaluation (the first pays for one-off FMM precomputation) and result.
fn run(text: &str) -> (f64, StateSolution) {
    let sc = Scene::parse(text).unwrap();
    let sim = Simulation::from_scene(&sc).unwrap();
    sim.solve_state(&sim.initial).unwrap();
    let t0 = Instant::now();
    let r = sim.solve_state(&sim.initial).unwrap();
    (t0.elapsed().as_secs_f64(), r)
}

/// Each step's velocities and its end time, as the run reports them.
#[derive(Default)]
struct Steps(Vec<(Instant, Vec<[f64; 3]>)>);
impl Observer for Steps {
    fn observe(&mut self, r: &StepReport) {
        let v = r.cells.iter().map(|c| c.velocity_um_per_s).collect();
        self.0.push((Instant::now(), v));
    }
}

/// Mean time of a step after the first, and every step's velocities.
fn run_steps(text: &str) -> (f64, Vec<Vec<[f64; 3]>>) {
    let sim = Simulation::from_scene(&Scene::parse(text).unwrap()).unwrap();
    let mut steps = Steps::default();
    sim.run(&mut [&mut steps]).unwrap();
    let t = &steps.0;
    let mean = (t[t.len() - 1].0 - t[1].0).as_secs_f64() / (t.len() - 2) as f64;
    (mean, t.iter().map(|s| s.1.clone()).collect())
}

fn error(a: &StateSolution, b: &StateSolution) -> f64 {
    let scale = b.velocity.iter().map(|v| norm(*v)).fold(0.0, f64::max);
    a.velocity
        .iter()
        .zip(&b.velocity)
        .map(|(x, y)| norm(sub(*x, *y)))
        .fold(0.0, f64::max)
        / scale
}

fn main() {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "docs/figures".into()),
    );
    std::fs::create_dir_all(&out).unwrap();
    let (t_ref, reference) = run(&scene(6, "operator = \"dense\""));
    println!("reference: dense, mesh level 6, {t_ref:.2} s\n");
    println!(
        "| knob | setting | step evaluation (s) | velocity error vs level 6 | vs dense level 4 |"
    );
    println!("|---|---|---|---|---|");
    let (_, dense4) = run(&scene(4, "operator = \"dense\""));
    let mut level = Vec::new();
    for l in [2, 3, 4, 5] {
        let (t, r) = run(&scene(l, "operator = \"dense\""));
        let e = error(&r, &reference);
        println!("| mesh level (dense) | {l} | {t:.2} | {e:.2e} | - |");
        level.push((t, e));
    }
    let (_, tight) = run(&scene_tol(4, "operator = \"dense\"", 1e-10));
    let mut gmres = Vec::new();
    for tol in [1e-2, 1e-3, 1e-4, 1e-5, 1e-6] {
        let (t, r) = run(&scene_tol(4, "operator = \"dense\"", tol));
        let e = error(&r, &tight);
        println!(
            "| GMRES tolerance (dense level 4), error vs tolerance 1e-10 | {tol:e} | {t:.2} | - | {e:.2e} |"
        );
        gmres.push((t, e.max(1e-12)));
    }
    let mut fronts = Vec::new();
    for points in ["gauss", "centre"] {
        let mut pts = Vec::new();
        for d in [2, 3, 4, 5, 6] {
            let (t, r) = run(&scene(
                4,
                &format!("operator = \"fmm\"\nfmm_digits = {d}\nfar_field_points = \"{points}\""),
            ));
            let e = error(&r, &reference);
            println!(
                "| FMM digits, {points} points (level 4) | {d} | {t:.2} | {e:.2e} | {:.2e} |",
                error(&r, &dense4)
            );
            pts.push((t, error(&r, &dense4).max(1e-12)));
        }
        fronts.push((points, pts));
    }
    // Own-block reuse: 10 steps of the FMM operator (level 4, centre points, GMRES 1e-4),
    // each threshold against no reuse (the default is the GMRES tolerance).
    let stepped = |reuse: f64| {
        scene_tol(
            4,
            &format!("operator = \"fmm\"\nown_block_reuse = {reuse:e}"),
            1e-4,
        )
        .replace(
            "duration_s = 0.01\n",
            "duration_s = 0.005\ndt_max_s = 0.0005\nscheme = \"euler\"\n",
        )
    };
    let (t_off, off) = run_steps(&stepped(0.0));
    println!("| own-block reuse (FMM level 4, 10 steps), mean step | 0 | {t_off:.2} | - | - |");
    let mut reuse = Vec::new();
    for r in [1e-5, 1e-4, 1e-3, 1e-2] {
        let (t, on) = run_steps(&stepped(r));
        let scale = off.iter().flatten().map(|v| norm(*v)).fold(0.0, f64::max);
        let e = on
            .iter()
            .flatten()
            .zip(off.iter().flatten())
            .map(|(a, b)| norm(sub(*a, *b)))
            .fold(0.0, f64::max)
            / scale;
        println!(
            "| own-block reuse (FMM level 4, 10 steps), mean step; error vs no reuse | {r:e} | {t:.2} | - | {e:.2e} |"
        );
        reuse.push((t, e.max(1e-12)));
    }
    let mut series = vec![Series {
        name: "mesh level 2-5 (dense), error vs level 6".into(),
        points: level,
        dashed: false,
    }];
    series.push(Series {
        name: "GMRES tolerance 1e-2..1e-6 (dense level 4), error vs 1e-10".into(),
        points: gmres,
        dashed: false,
    });
    for (p, pts) in fronts {
        series.push(Series {
            name: format!("FMM digits 2-6, {p} points (level 4), error vs dense level 4"),
            points: pts,
            dashed: false,
        });
    }
    series.push(Series {
        name: "own-block reuse 1e-5..1e-2 (FMM level 4, mean of 10 steps), error vs none".into(),
        points: reuse,
        dashed: true,
    });
    for ext in ["svg", "png"] {
        line_chart(
            &out.join(format!("accuracy_vs_cost.{ext}")),
            &Axes {
                title: "12 elastic cells: velocity error against time per step evaluation",
                x_label: "time of one step evaluation (s, 2 cores)",
                y_label: "max velocity error / max velocity",
                log_x: true,
                log_y: true,
            },
            &series,
        )
        .unwrap();
    }
    println!("\nchart: {}", out.join("accuracy_vs_cost.svg").display());
}
