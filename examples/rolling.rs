//! Seed Figs. 8-10: rigid, compliant (G = 0.508 kPa) and stiffer (G = 1 kPa) cells rolling on
//! selectin bonds at 100/s, each over several seeds. Prints the table of means with standard
//! errors over the seeds and charts (docs/figures/): contact area vs time (Fig. 9a), contact area
//! vs contact force (Fig. 9b), rolling velocity vs time (Fig. 10).
//!
//! `cargo run --release --example rolling [-- --seeds N --duration S --out DIR]`

use leuko::batch::merge::mean_se;
use leuko::chart::{line_chart_styled, Axes, Series, Style};
use leuko::scene::Scene;
use leuko::simulation::Simulation;
use leuko::summary::Summary;
use rayon::prelude::*;
use std::path::PathBuf;

const CASES: [(&str, &str); 3] = [
    ("rigid", "cases/fig8_rolling_rigid.toml"),
    (
        "compliant, G = 0.508 kPa",
        "cases/fig8_rolling_compliant.toml",
    ),
    ("stiffer, G = 1 kPa", "cases/fig10_rolling_stiff.toml"),
];

struct Run {
    case: usize,
    summary: Summary,
    seconds: f64,
    steps: usize,
}

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    let seeds: u64 = arg("--seeds")
        .map(|s| s.parse().expect("--seeds N"))
        .unwrap_or(4);
    let duration: Option<f64> = arg("--duration").map(|s| s.parse().expect("--duration S"));
    let out = PathBuf::from(arg("--out").unwrap_or_else(|| "docs/figures".into()));
    std::fs::create_dir_all(&out).expect("create the output folder");
    let jobs: Vec<(usize, u64)> = (0..CASES.len())
        .flat_map(|c| (0..seeds).map(move |s| (c, s)))
        .collect();
    let runs: Vec<Run> = jobs
        .par_iter()
        .map(|&(case, seed)| {
            let mut scene = Scene::load(std::path::Path::new(CASES[case].1)).expect("case");
            scene.seed = 1000 + seed;
            if let Some(d) = duration {
                scene.time.as_mut().unwrap().duration_s = d;
            }
            let sim = Simulation::from_scene(&scene).expect("simulation");
            let mut summary = Summary::new(&scene.name, scene.seed);
            let t0 = std::time::Instant::now();
            let stop = std::sync::atomic::AtomicBool::new(false);
            let (_, stats) = sim
                .run_adhesive(&mut [&mut summary], &stop)
                .expect("the rolling run");
            summary.finish();
            Run {
                case,
                summary,
                seconds: t0.elapsed().as_secs_f64(),
                steps: stats.substeps,
            }
        })
        .collect();
    println!("| cell | seeds | rolling velocity (um/s) | bonds | contact area (um^2) | contact force (pN) | pause time | substeps | wall s / run |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut rows = Vec::new();
    for (c, (name, _)) in CASES.iter().enumerate() {
        let rs: Vec<&Run> = runs.iter().filter(|r| r.case == c).collect();
        let get = |f: &dyn Fn(&leuko::summary::AdhesionStats) -> f64| -> (f64, f64) {
            let v: Vec<f64> = rs
                .iter()
                .map(|r| f(r.summary.stats()[0].adhesion.as_ref().unwrap()))
                .collect();
            mean_se(&v)
        };
        let v = get(&|a| a.mean_rolling_velocity_um_per_s);
        let b = get(&|a| a.mean_bonds);
        let area = get(&|a| a.mean_contact_area_um2);
        let f = get(&|a| a.mean_contact_force_pn);
        let p = get(&|a| a.pause_time_fraction);
        let steps = rs.iter().map(|r| r.steps).sum::<usize>() / rs.len();
        let secs = rs.iter().map(|r| r.seconds).sum::<f64>() / rs.len() as f64;
        println!(
            "| {name} | {} | {:.1} +- {:.1} | {:.1} +- {:.1} | {:.2} +- {:.2} | {:.0} +- {:.0} | {:.2} +- {:.2} | {steps} | {secs:.1} |",
            rs.len(), v.0, v.1, b.0, b.1, area.0, area.1, f.0, f.1, p.0, p.1
        );
        rows.push(serde_json::json!({"cell": name, "seeds": rs.len(),
            "rolling_velocity_um_per_s": [v.0, v.1], "bonds": [b.0, b.1],
            "contact_area_um2": [area.0, area.1], "contact_force_pn": [f.0, f.1],
            "pause_time_fraction": [p.0, p.1], "substeps": steps, "wall_seconds": secs}));
    }
    std::fs::write(
        out.join("rolling.json"),
        serde_json::to_string_pretty(&rows).unwrap(),
    )
    .expect("write rolling.json");
    // Charts from each case's first seed.
    let first = |c: usize| runs.iter().find(|r| r.case == c).unwrap();
    let smooth = |v: &[(f64, f64)], k: usize| -> Vec<(f64, f64)> {
        (0..v.len())
            .map(|i| {
                let lo = i.saturating_sub(k / 2);
                let hi = (i + k / 2 + 1).min(v.len());
                let m = v[lo..hi].iter().map(|p| p.1).sum::<f64>() / (hi - lo) as f64;
                (v[i].0, m)
            })
            .collect()
    };
    let style = Style {
        max_marked_points: 60,
    };
    let series_of = |f: &dyn Fn(&leuko::summary::CellSeries, usize) -> (f64, f64),
                     cases: &[usize]| {
        cases
            .iter()
            .map(|&c| {
                let s = &first(c).summary.cells[0];
                Series {
                    name: CASES[c].0.to_string(),
                    points: (1..s.time_s.len()).map(|k| f(s, k)).collect(),
                    dashed: false,
                }
            })
            .collect::<Vec<_>>()
    };
    let area = series_of(&|s, k| (s.time_s[k], s.contact_area_um2[k]), &[1, 2]);
    for ext in ["svg", "png"] {
        line_chart_styled(
            &out.join(format!("fig9a_contact_area.{ext}")),
            &Axes {
                title: "Contact area vs time (seed Fig. 9a)",
                x_label: "time (s)",
                y_label: "Hertz contact area (um^2)",
                log_x: false,
                log_y: false,
            },
            &area,
            &style,
        )
        .expect("chart");
    }
    let mut af = series_of(
        &|s, k| (s.contact_force_pn[k], s.contact_area_um2[k]),
        &[1, 2],
    );
    for s in &mut af {
        s.points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    // Hertz: area = pi (3 F R / 4 E*)^(2/3), dashed, for both moduli.
    for (g, name) in [
        (508.0, "Hertz, G = 0.508 kPa"),
        (1000.0, "Hertz, G = 1 kPa"),
    ] {
        let e = 2.0 * g * 1.33 / (1.0 - 0.33f64 * 0.33);
        let fmax = af
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0))
            .fold(1.0, f64::max);
        af.push(Series {
            name: name.into(),
            points: (0..=40)
                .map(|k| {
                    let f = fmax * k as f64 / 40.0;
                    let a = (3.0 * f * 1e-12 * 5.175e-6 / (4.0 * e)).cbrt() * 1e6;
                    (f, std::f64::consts::PI * a * a)
                })
                .collect(),
            dashed: true,
        });
    }
    let velocity = series_of(&|s, k| (s.time_s[k], s.velocity_um_per_s[k][0]), &[0, 1, 2])
        .into_iter()
        .map(|s| Series {
            points: smooth(&s.points, 20),
            ..s
        })
        .collect::<Vec<_>>();
    for ext in ["svg", "png"] {
        line_chart_styled(
            &out.join(format!("fig9b_area_vs_force.{ext}")),
            &Axes {
                title: "Contact area vs contact force (seed Fig. 9b)",
                x_label: "contact force (pN)",
                y_label: "contact area (um^2)",
                log_x: false,
                log_y: false,
            },
            &af,
            &style,
        )
        .expect("chart");
        line_chart_styled(
            &out.join(format!("fig10_rolling_velocity.{ext}")),
            &Axes {
                title: "Rolling velocity vs time, 10 ms means (seed Fig. 10)",
                x_label: "time (s)",
                y_label: "x velocity (um/s)",
                log_x: false,
                log_y: false,
            },
            &velocity,
            &style,
        )
        .expect("chart");
    }
    println!("wrote {}/fig9a_contact_area, fig9b_area_vs_force, fig10_rolling_velocity (.svg, .png) and rolling.json", out.display());
}
