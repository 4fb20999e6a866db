//! Largest stable explicit step against the shear modulus: the elastic relaxation
//! `du/dt = (u_eq - u)/tau`, `tau = mu/G`, advanced explicitly (Euler, Heun) is stable only for
//! `dt < 2 tau`. Bisects the fixed step at which a free elastic sphere in shear stops settling,
//! prints it against `2 tau` and the adaptive step (capped at `tau/2`), and charts it.
//! `cargo run --release --example stability [-- OUT_DIR]` (default docs/figures).

use leuko::chart::{line_chart, Axes, Series};
use leuko::scene::Scene;
use leuko::simulation::{Observer, Simulation, StepReport};
use std::path::PathBuf;

struct Aspect(Vec<f64>);
impl Observer for Aspect {
    fn observe(&mut self, r: &StepReport) {
        self.0.push(r.cells[0].aspect_ratio);
    }
}

fn scene(g: f64, dt: f64, scheme: &str, update: &str, steps: f64) -> Simulation {
    let text = format!(
        "name = 'stability'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\nwall = false\n[numerics]\nmesh_level = 3\n\
         [time]\nduration_s = {}\ndt_max_s = {dt}\ndt_min_s = {dt}\nscheme = '{scheme}'\ndeformation = '{update}'\n\
         [[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 0.0]\nshear_modulus_pa = {g}\n",
        steps * dt
    );
    Simulation::from_scene(&Scene::parse(&text).unwrap()).unwrap()
}

/// Stable with a fixed step `dt`: bounded, and no growing step-to-step oscillation. (A slow
/// drift of ~1e-4 per step remains as the mesh turns with the cell; that is not instability.)
fn stable(g: f64, dt: f64, scheme: &str) -> bool {
    let mut s = scene(g, dt, scheme, "explicit", 40.0);
    s.stepping.deformation_cfl = 1e9; // hold the step fixed
    let mut a = Aspect(Vec::new());
    if s.run(&mut [&mut a]).is_err() {
        return false;
    }
    let d: Vec<f64> = a.0.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    let n = d.len();
    let late = d[n - 8..].iter().sum::<f64>() / 8.0;
    let early = d[n - 24..n - 16].iter().sum::<f64>() / 8.0;
    a.0.iter()
        .all(|v| v.is_finite() && *v > 0.2 && *v <= 1.0 + 1e-9)
        && !(late > 2e-3 && late > early)
}

fn main() {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "docs/figures".into()),
    );
    std::fs::create_dir_all(&out).unwrap();
    let moduli = [0.5, 2.0, 8.0, 32.0, 128.0, 512.0];
    let mut rows = Vec::new();
    println!("| G (Pa) | tau = mu/G (s) | largest stable dt, Euler (s) | / tau | Heun (s) | / tau | adaptive dt (s) |");
    println!("|---|---|---|---|---|---|---|");
    for &g in &moduli {
        let tau = 1e-3 / g;
        let crit = |scheme: &str| {
            let (mut lo, mut hi): (f64, f64) = (0.5 * tau, 4.0 * tau);
            for _ in 0..10 {
                let mid = (lo * hi).sqrt();
                if stable(g, mid, scheme) {
                    lo = mid
                } else {
                    hi = mid
                }
            }
            lo
        };
        let (e, h) = (crit("euler"), crit("heun"));
        // The adaptive step an explicit run actually takes (capped at tau/2 by default).
        let s = scene(g, 1e-3, "heun", "explicit", 1.0);
        let adaptive = (s.stepping.deformation_cfl / s.cells[0].elastic.as_ref().unwrap().modulus)
            .min(s.stepping.dt_max)
            * s.units.time_s;
        println!(
            "| {g} | {tau:.3e} | {e:.3e} | {:.2} | {h:.3e} | {:.2} | {adaptive:.3e} |",
            e / tau,
            h / tau
        );
        rows.push((g, tau, e, h, adaptive));
    }
    let series = vec![
        Series {
            name: "largest stable dt, Euler".into(),
            points: rows.iter().map(|r| (r.0, r.2)).collect(),
            dashed: false,
        },
        Series {
            name: "largest stable dt, Heun".into(),
            points: rows.iter().map(|r| (r.0, r.3)).collect(),
            dashed: false,
        },
        Series {
            name: "2 mu / G".into(),
            points: rows.iter().map(|r| (r.0, 2.0 * r.1)).collect(),
            dashed: true,
        },
        Series {
            name: "adaptive step (tau/2)".into(),
            points: rows.iter().map(|r| (r.0, r.4)).collect(),
            dashed: false,
        },
    ];
    for ext in ["svg", "png"] {
        line_chart(
            &out.join(format!("stability_dt_vs_modulus.{ext}")),
            &Axes {
                title: "Explicit deformation: largest stable step",
                x_label: "shear modulus G (Pa)",
                y_label: "time step (s)",
                log_x: true,
                log_y: true,
            },
            &series,
        )
        .unwrap();
    }
    println!(
        "\nchart: {}",
        out.join("stability_dt_vs_modulus.svg").display()
    );
}
