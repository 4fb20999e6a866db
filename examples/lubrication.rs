//! Seed Fig. 7: squeeze and shear lubrication forces against the gap. Prints and charts
//! (docs/figures/fig7_lubrication.{svg,png}) the added lubrication resistance of the model
//! (singular parts of Jeffrey & Onishi 1984 above their value at the cut-off) and the total
//! squeeze resistance of two rigid spheres (mesh + lubrication) against Jeffrey-Onishi, per
//! mesh level; plus the uniform mesh's own squeeze resistance, which sets the default cut-off.
//! `cargo run --release --example lubrication [-- OUT_DIR]`

use leuko::bie::Surface;
use leuko::chart::{line_chart, Axes, Series};
use leuko::forces::lubrication::{default_cutoff, shear, squeeze, LubricationModel};
use leuko::forces::{contacts, Body, Lubrication};
use leuko::green::Domain;
use leuko::mobility::{self, assemble_double_layer, FarField, MobilityOptions};
use leuko::scene::{sphere_mesh, Grading};
use std::f64::consts::PI;
use std::path::PathBuf;

/// `(X11A - X12A) / 2` (Jeffrey & Onishi 1984, REFERENCES.md), over `6 pi mu a`.
fn jeffrey_onishi(xi: f64) -> f64 {
    0.25 / xi + 0.225 * (1.0 / xi).ln() + 0.5 * (0.99542 + 0.35015)
}

/// Squeeze resistance over `6 pi mu a` of two unit spheres at gap `xi`: the mesh's own and
/// with lubrication.
fn resistance(level: usize, xi: f64) -> (f64, f64) {
    let c = [[-1.0 - xi / 2.0, 0.0, 0.0], [1.0 + xi / 2.0, 0.0, 0.0]];
    let s: Vec<Surface> = (0..2)
        .map(|i| {
            let m = sphere_mesh(i, &c, &[1.0, 1.0], Domain::FreeSpace, level, Grading::Wall);
            Surface::new(m, c[i])
        })
        .collect();
    let model = LubricationModel {
        cutoff: default_cutoff(level),
        film: 1e-6,
    };
    let bodies: Vec<Body> = c
        .iter()
        .map(|&centre| Body {
            centre,
            radius: 1.0,
            nodes: None,
        })
        .collect();
    let o = MobilityOptions {
        deflate: false,
        ..Default::default()
    };
    let k = assemble_double_layer(&s, Domain::FreeSpace, o.near);
    let mut out = [0.0; 2];
    for (i, lub) in [
        Lubrication::default(),
        Lubrication::new(&model, &contacts(&bodies, 1.0), &[1.0, 1.0]),
    ]
    .iter()
    .enumerate()
    {
        let sol = mobility::solve_lubricated(
            &s,
            &k,
            Domain::FreeSpace,
            FarField { shear_rate: 0.0 },
            &[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
            &[[0.0; 3]; 2],
            lub,
            &o,
        )
        .unwrap();
        let v = sol.motions[0].velocity[0] - sol.motions[1].velocity[0];
        out[i] = 1.0 / (6.0 * PI * v);
    }
    (out[0], out[1])
}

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
        points: gaps.iter().map(|&g| (g, jeffrey_onishi(g))).collect(),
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
            let (plain, lub) = resistance(level, g);
            let jo = jeffrey_onishi(g);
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
