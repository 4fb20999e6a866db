//! Seed Fig. 7: squeeze and shear lubrication forces against the gap. Prints and charts
//! (docs/figures/fig7_lubrication.{svg,png}) the added lubrication resistance of the model
//! (singular parts of Jeffrey & Onishi 1984 above their value at the cut-off) and the total
//! squeeze resistance of two rigid spheres (mesh + lubrication, `reference::two_sphere_squeeze`)
//! against Jeffrey-Onishi, per mesh level; plus the uniform mesh's own squeeze resistance, which sets the default cut-off.
//! `cargo run --release --example lubrication [-- OUT_DIR]`

use leuko::chart::{line_chart, Axes, Series};
use leuko::forces::lubrication::{default_cutoff, shear, squeeze};
use leuko::reference::{jeffrey_onishi_squeeze, two_sphere_squeeze};
use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "docs/figures".into()),
    );
    std::fs::create_dir_all(&out).expect("create the output folder");
    let gaps: Vec<f64> = (0..=12)
        .map(|k| 10f64.powf(-3.0 + k as f64 * 0.25))
        .collect();
    let mut series = Vec::new();
    // The model's added resistance at level 4 (cut-off 0.2).
    let xc = default_cutoff(4);
    series.push(Series {
        name: format!("added squeeze X(xi) - X(xi_c), level 4 (xi_c = {xc})"),
        points: gaps
            .iter()
            .filter(|&&g| g < xc)
            .map(|&g| (g, squeeze(g) - squeeze(xc)))
            .collect(),
        dashed: false,
    });
    series.push(Series {
        name: "added shear Y(xi) - Y(xi_c), level 4".into(),
        points: gaps
            .iter()
            .filter(|&&g| g < xc)
            .map(|&g| (g, shear(g) - shear(xc)))
            .collect(),
        dashed: false,
    });
    series.push(Series {
        name: "Jeffrey-Onishi squeeze (X11A - X12A)/2".into(),
        points: gaps
            .iter()
            .map(|&g| (g, jeffrey_onishi_squeeze(g)))
            .collect(),
        dashed: true,
    });
    series.push(Series {
        name: "Jeffrey-Onishi shear (Y11A - Y12A)/2".into(),
        points: gaps
            .iter()
            .map(|&g| (g, (1.0 / g).ln() / 6.0 + 0.5 * (0.99832 + 0.27365)))
            .collect(),
        dashed: true,
    });
    println!("| level | gap / a | mesh only | mesh + lubrication | Jeffrey-Onishi | error |");
    println!("|---|---|---|---|---|---|");
    for level in [4, 6] {
        let mut pts = Vec::new();
        for &g in gaps.iter().filter(|&&g| g <= 0.5) {
            let (plain, lub) = two_sphere_squeeze(level, g);
            let jo = jeffrey_onishi_squeeze(g);
            println!(
                "| {level} | {g:.4} | {plain:.3} | {lub:.3} | {jo:.3} | {:+.3} |",
                lub / jo - 1.0
            );
            pts.push((g, lub));
        }
        series.push(Series {
            name: format!("two spheres, mesh + lubrication, level {level}"),
            points: pts,
            dashed: false,
        });
    }
    for ext in ["svg", "png"] {
        line_chart(
            &out.join(format!("fig7_lubrication.{ext}")),
            &Axes {
                title: "Lubrication resistance over 6 pi mu a against the gap",
                x_label: "gap / a",
                y_label: "force / (6 pi mu a V)",
                log_x: true,
                log_y: true,
            },
            &series,
        )
        .unwrap();
    }
    println!("\nchart: {}", out.join("fig7_lubrication.svg").display());
}
