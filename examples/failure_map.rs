//! Where the methods fail, and the guard that catches each (issue 9). Prints the tables and
//! charts them into docs/figures/:
//!
//! 1. `failure_gap_error.{svg,png}`: the error of Brenner's wall-normal resistance `lambda`
//!    (exact at any gap) against the gap, down to gap/a = 1e-3, for plain 3x3 Gauss quadrature
//!    and the adaptive near-singular quadrature, uniform and graded meshes (level 8). The
//!    overlap guard stops a run below `resolvable_gap(level)`, marked on the chart.
//! 2. `failure_gap_iterations.{svg,png}`: GMRES iterations of the same solves against the gap.
//!    The solver guard fires when a solve needs more than `numerics.gmres_max_iterations`.
//! 3. `failure_fmm_digits.{svg,png}`: 8 cells on the FMM operator, the velocities' error
//!    against a tight dense solve, against the GMRES tolerance, per FMM digits: the error
//!    stagnates at the FMM's accuracy however tight GMRES is. Scenes whose `fmm_digits` is below
//!    what `gmres_tolerance` asks get a warning at set-up; by default the digits follow the
//!    tolerance.
//! 4. Explicit deformation beyond its stability limit (`stability.rs` charts the limit):
//!    a fixed step of 4 tau diverges, and the strain guard stops it at the step it happens.
//!
//! `cargo run --release --example failure_map [-- --quick] [OUT_DIR]`

use leuko::bie::{NearSingular, Surface};
use leuko::chart::{line_chart, Axes, Series};
use leuko::geometry::Mesh;
use leuko::green::Domain;
use leuko::mobility::{assemble_double_layer, solve_with, FarField, MobilityOptions};
use leuko::reference::brenner_lambda;
use leuko::scene::{grading_factor, Scene};
use leuko::simulation::{resolvable_gap, RunError, Simulation};
use std::f64::consts::PI;
use std::path::PathBuf;

/// `lambda` of a unit sphere at gap `gap` (level, graded or not, quadrature): (value, GMRES
/// iterations), or the solve's error.
fn lambda(
    gap: f64,
    level: usize,
    graded: bool,
    near: NearSingular,
) -> Result<(f64, usize), String> {
    let h = 1.0 + gap;
    let c = [0.0, 0.0, h];
    let s = if graded { grading_factor(gap) } else { 1.0 };
    let surfaces = vec![Surface::new(
        Mesh::sphere_graded(level, 1.0, c, [0.0, 0.0, -1.0], s),
        c,
    )];
    let opts = MobilityOptions {
        near,
        ..MobilityOptions::default()
    };
    let k = assemble_double_layer(&surfaces, Domain::Wall, near);
    let sol = solve_with(
        &surfaces,
        &k,
        Domain::Wall,
        FarField { shear_rate: 0.0 },
        &[[0.0, 0.0, 1.0]],
        &[[0.0; 3]],
        &opts,
    )
    .map_err(|e| e.to_string())?;
    Ok((
        1.0 / (6.0 * PI * sol.motions[0].velocity[2]),
        sol.gmres.iterations,
    ))
}

fn eight_cells(operator: &str, digits: Option<u32>, tol: f64) -> String {
    let digits = digits.map_or(String::new(), |d| format!("fmm_digits = {d}\n"));
    let mut s = format!(
        "name = 'fmm stagnation'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\n\
         [numerics]\nmesh_level = 4\noperator = '{operator}'\nfar_field_points = 'gauss'\n{digits}gmres_tolerance = {tol:e}\n\
         gmres_max_iterations = 400\n[time]\nduration_s = 0.01\n"
    );
    for i in 0..8 {
        let (x, y, z) = (
            (i % 4) as f64 * 11.5 - 17.0,
            (i / 4) as f64 * 12.0 - 6.0,
            6.5 + (i % 3) as f64 * 2.0,
        );
        s.push_str(&format!(
            "[[cells]]\nradius_um = 5.0\ncenter_um = [{x}, {y}, {z}]\n"
        ));
    }
    s
}

/// The cells' velocities (um/s) of a scene's first mobility solve, and its GMRES iterations.
fn velocities(text: &str) -> Result<(Vec<f64>, usize), String> {
    let sim = Simulation::from_scene(&Scene::parse(text)?)?;
    let surfaces = sim.surfaces(&sim.initial);
    let stage = sim
        .solve_mobility(&sim.initial, &surfaces)
        .map_err(|e| e.to_string())?;
    let v = stage
        .solution
        .motions
        .iter()
        .flat_map(|m| m.velocity)
        .collect();
    Ok((v, stage.solution.gmres.iterations))
}

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den).sqrt()
}

fn save(out: &std::path::Path, name: &str, axes: &Axes, series: &[Series]) {
    for ext in ["svg", "png"] {
        let p = out.join(format!("{name}.{ext}"));
        line_chart(&p, axes, series).expect("chart");
        println!("wrote {}", p.display());
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
    let out = PathBuf::from(
        args.iter()
            .find(|a| !a.starts_with("--"))
            .cloned()
            .unwrap_or_else(|| "docs/figures".into()),
    );
    std::fs::create_dir_all(&out).unwrap();

    // 1-2. Gap sweep.
    let level = if quick { 4 } else { 8 };
    let gaps: Vec<f64> = if quick {
        vec![1.0, 0.1, 0.01, 0.001]
    } else {
        vec![1.0, 0.5, 0.2, 0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001]
    };
    let plain = NearSingular {
        max_depth: 0,
        ..NearSingular::default()
    };
    let variants = [
        ("plain, uniform", plain, false),
        ("adaptive, uniform", NearSingular::default(), false),
        ("plain, graded", plain, true),
        ("adaptive, graded", NearSingular::default(), true),
    ];
    println!(
        "## lambda against Brenner (level {level}; the overlap guard stops runs below gap/a = {:.4})\n",
        resolvable_gap(level)
    );
    println!(
        "| gap/a | exact lambda | {} |",
        variants.map(|v| v.0).join(" | ")
    );
    println!("|---|---|---|---|---|---|");
    let mut err_series: Vec<Series> = variants
        .iter()
        .map(|v| Series {
            name: v.0.into(),
            points: Vec::new(),
            dashed: v.0.starts_with("plain"),
        })
        .collect();
    let mut its_series = err_series.clone();
    for &gap in &gaps {
        let exact = brenner_lambda(1.0 + gap);
        let mut cells = Vec::new();
        for (k, (_, near, graded)) in variants.iter().enumerate() {
            match lambda(gap, level, *graded, *near) {
                Ok((l, its)) => {
                    let e = (l / exact - 1.0).abs();
                    err_series[k].points.push((gap, e.max(1e-12)));
                    its_series[k].points.push((gap, its as f64));
                    cells.push(format!("{e:.1e} ({its} its)"));
                }
                Err(e) => cells.push(format!("failed: {e}")),
            }
        }
        println!("| {gap} | {exact:.4} | {} |", cells.join(" | "));
    }
    let g = resolvable_gap(level);
    err_series.push(Series {
        name: format!("overlap guard: resolvable gap {g:.3} (level {level})"),
        points: vec![(g, 1e-6), (g, 10.0)],
        dashed: true,
    });
    save(
        &out,
        "failure_gap_error",
        &Axes {
            title: "Wall-normal resistance error vs gap (sphere, wall)",
            x_label: "gap / a",
            y_label: "|lambda / lambda_Brenner - 1|",
            log_x: true,
            log_y: true,
        },
        &err_series,
    );
    save(
        &out,
        "failure_gap_iterations",
        &Axes {
            title: "GMRES iterations vs gap (sphere, wall)",
            x_label: "gap / a",
            y_label: "GMRES iterations (tolerance 1e-8)",
            log_x: true,
            log_y: false,
        },
        &its_series,
    );

    // 3. FMM digits against the GMRES tolerance.
    let (reference, _) = velocities(&eight_cells("dense", None, 1e-11)).expect("dense reference");
    let tols: Vec<f64> = if quick {
        vec![1e-2, 1e-4, 1e-6]
    } else {
        vec![1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8]
    };
    let digits: &[u32] = if quick { &[2, 4] } else { &[2, 3, 4, 6, 8] };
    println!("\n## 8 cells, FMM operator: velocity error vs dense (tol 1e-11) against the GMRES tolerance\n");
    println!(
        "| GMRES tol | {} | dense |",
        digits
            .iter()
            .map(|d| format!("{d} digits"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    println!("|---|{}---|", "---|".repeat(digits.len()));
    let mut fmm_series: Vec<Series> = digits
        .iter()
        .map(|d| Series {
            name: format!("FMM, {d} digits"),
            points: Vec::new(),
            dashed: false,
        })
        .collect();
    fmm_series.push(Series {
        name: "dense".into(),
        points: Vec::new(),
        dashed: true,
    });
    for &tol in &tols {
        let mut row = Vec::new();
        for (k, &d) in digits.iter().enumerate() {
            match velocities(&eight_cells("fmm", Some(d), tol)) {
                Ok((v, its)) => {
                    let e = rel(&v, &reference);
                    fmm_series[k].points.push((tol, e.max(1e-14)));
                    row.push(format!("{e:.1e} ({its} its)"));
                }
                Err(e) => row.push(format!("failed: {e}")),
            }
        }
        let (v, its) = velocities(&eight_cells("dense", None, tol)).expect("dense");
        let e = rel(&v, &reference);
        fmm_series[digits.len()].points.push((tol, e.max(1e-14)));
        row.push(format!("{e:.1e} ({its} its)"));
        println!("| {tol:.0e} | {} |", row.join(" | "));
    }
    save(
        &out,
        "failure_fmm_digits",
        &Axes {
            title: "FMM digits too low for the GMRES tolerance: the error stagnates",
            x_label: "GMRES tolerance",
            y_label: "velocity error vs tight dense solve",
            log_x: true,
            log_y: true,
        },
        &fmm_series,
    );

    // 4. Explicit deformation beyond its stability limit, caught by the strain guard.
    println!("\n## Explicit deformation with a fixed step of 4 tau (limit 2 tau): the guard that stops it\n");
    for g_pa in [8.0, 32.0] {
        let tau = 1e-3 / g_pa;
        let dt = 4.0 * tau;
        let text = format!(
            "name = 'explicit'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\nwall = false\n[numerics]\nmesh_level = 3\n\
             [time]\nduration_s = {}\ndt_max_s = {dt}\ndt_min_s = {dt}\nscheme = 'euler'\ndeformation = 'explicit'\n\
             [guards]\non_failure = 'stop'\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 0.0]\nshear_modulus_pa = {g_pa}\n",
            200.0 * dt
        );
        let mut sim = Simulation::from_scene(&Scene::parse(&text).unwrap()).unwrap();
        sim.stepping.deformation_cfl = 1e9; // hold the step at 4 tau
        match sim.run(&mut []) {
            Err(e @ RunError::Guard { .. }) => println!("- G = {g_pa} Pa, dt = {dt:.2e} s: {e}"),
            Err(e) => println!("- G = {g_pa} Pa, dt = {dt:.2e} s: stopped otherwise: {e}"),
            Ok(_) => println!("- G = {g_pa} Pa, dt = {dt:.2e} s: NOT caught (ran 200 steps)"),
        }
    }
}
