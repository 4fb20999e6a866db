//! Seed Fig. 4: soft (G = 0.5 Pa) and stiff (G = 23 Pa) elastic cells in wall shear.
//! Runs `cases/fig4_tumbling_{soft,stiff}.toml`, prints the steady aspect ratio and orientation
//! against the small-deformation estimate, and charts aspect ratio against time.
//! `cargo run --release --example fig4 [-- OUT_DIR]` (default docs/figures).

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
    let mut aspect = Vec::new();
    let mut angle = Vec::new();
    println!("| case | G (Pa) | Ca = mu shear / G | steady aspect ratio | D = (L-B)/(L+B) | (5/4) Ca | lag-corrected (5/4) Ca / sqrt(1+Ca^2) | orientation (deg) | 45 - atan(Ca)/2 | height change (um) |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for case in ["soft", "stiff"] {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("cases/fig4_tumbling_{case}.toml"));
        let scene = Scene::load(&path).expect("case file");
        let sim = Simulation::from_scene(&scene).expect("runnable");
        let mut summary = Summary::new(&scene.name, scene.seed);
        sim.run(&mut [&mut summary]).expect("run");
        summary.finish();
        let s = &summary.cells[0];
        let stats = &summary.stats()[0];
        let g = scene.cells[0].shear_modulus_pa.unwrap();
        let ca = scene.flow.viscosity_pa_s * scene.flow.shear_rate_per_s / g;
        let ar = stats.final_aspect_ratio;
        println!(
            "| {case} | {g} | {ca:.4} | {ar:.4} | {:.4} | {:.4} | {:.4} | {:.1} | {:.1} | {:+.3} |",
            (1.0 - ar) / (1.0 + ar),
            1.25 * ca,
            1.25 * ca / (1.0 + ca * ca).sqrt(),
            stats.final_orientation_deg,
            45.0 - 0.5 * ca.atan().to_degrees(),
            s.position_um.last().unwrap()[2] - s.position_um[0][2]
        );
        let shear_t = |t: f64| t * scene.flow.shear_rate_per_s;
        aspect.push(Series {
            name: format!("{case}, G = {g} Pa"),
            points: s
                .time_s
                .iter()
                .zip(&s.aspect_ratio)
                .map(|(t, a)| (shear_t(*t), *a))
                .collect(),
            dashed: false,
        });
        angle.push(Series {
            name: format!("{case}, G = {g} Pa"),
            points: s
                .time_s
                .iter()
                .zip(&s.orientation_deg)
                .skip(1)
                .map(|(t, a)| (shear_t(*t), *a))
                .collect(),
            dashed: false,
        });
    }
    aspect.push(Series {
        name: "seed Fig. 4 (soft): 0.69".into(),
        points: vec![(0.0, 0.69), (10.0, 0.69)],
        dashed: true,
    });
    for ext in ["svg", "png"] {
        line_chart(
            &out.join(format!("fig4_aspect_ratio.{ext}")),
            &Axes {
                title: "Elastic sphere in wall shear (h = 2a): aspect ratio",
                x_label: "shear_rate * t",
                y_label: "aspect ratio B/L",
                log_x: false,
                log_y: false,
            },
            &aspect,
        )
        .unwrap();
        line_chart(
            &out.join(format!("fig4_orientation.{ext}")),
            &Axes {
                title: "Orientation of the long axis",
                x_label: "shear_rate * t",
                y_label: "angle from flow (deg)",
                log_x: false,
                log_y: false,
            },
            &angle,
        )
        .unwrap();
    }
    println!("\ncharts: {}", out.join("fig4_aspect_ratio.svg").display());
}
