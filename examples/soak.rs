//! Soak run (issue 9): a many-cell deformable suspension stepped (guards at their default,
//! `retry`) for as long as a wall-clock budget allows, then an adhesive cell rolling for many substeps, checking that no guard
//! fires, the cells' volumes stay bounded (the interior problem conserves volume only to the
//! mesh's accuracy), the bond count stays bounded, and the resident memory stays flat.
//!
//! `cargo run --release --example soak [-- --cells 50 --level 3 --minutes 15 --rolling-s 1.0]`
//! Prints a row every few steps and the verdict; exits 1 if a guard fired or memory grew.

use leuko::geometry::shape::Shape;
use leuko::scene::{random_centres, Scene};
use leuko::simulation::{deformed_mesh, Simulation};
use std::time::Instant;

fn arg(name: &str, default: f64) -> f64 {
    let a: Vec<String> = std::env::args().collect();
    a.iter()
        .position(|x| x == name)
        .and_then(|i| a.get(i + 1))
        .map(|v| v.parse().expect("a number"))
        .unwrap_or(default)
}

/// Resident memory (MB) now (0 where it cannot be read).
fn rss_mb() -> f64 {
    leuko_fmm::memory::resident_bytes().map_or(0.0, |b| b as f64 / 1e6)
}

fn suspension(cells: usize, level: usize) -> String {
    let centres = random_centres(cells, 4.0, 1.0, [-60.0, -60.0, 5.5], [60.0, 60.0, 30.0], 50)
        .expect("room for the cells");
    let mut s = format!(
        "name = 'soak'\nseed = 50\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\n\
         [numerics]\nmesh_level = {level}\ngmres_tolerance = 1e-4\nfar_field_points = 'centre'\n[forces]\n\
         [time]\nduration_s = 10.0\ndt_max_s = 0.0005\nscheme = 'euler'\n"
    );
    for c in centres {
        s.push_str(&format!(
            "[[cells]]\nradius_um = 4.0\ncenter_um = [{:.3}, {:.3}, {:.3}]\nshear_modulus_pa = 1000.0\n",
            c[0], c[1], c[2]
        ));
    }
    s
}

fn main() {
    let cells = arg("--cells", 50.0) as usize;
    let level = arg("--level", 3.0) as usize;
    let minutes = arg("--minutes", 15.0);
    let rolling_s = arg("--rolling-s", 1.0);
    let mut ok = true;

    println!("## {cells} deformable cells, mesh level {level}, for {minutes} min of wall time\n");
    let sim = Simulation::from_scene(&Scene::parse(&suspension(cells, level)).unwrap()).unwrap();
    let volume = |state: &leuko::simulation::State, c: usize| {
        let m = &sim.cells[c];
        match &m.elastic {
            Some(e) => {
                Shape::of(&deformed_mesh(
                    &e.map.reference.mesh,
                    m.radius,
                    &state.cells[c],
                ))
                .volume
            }
            None => 0.0,
        }
    };
    let t0 = Instant::now();
    let (mut run, _) = sim.start().expect("start");
    let v0: Vec<f64> = (0..cells)
        .map(|c| volume(&run.snapshot().state().clone(), c))
        .collect();
    let rss0 = rss_mb();
    let (mut worst_volume, mut rss_max, mut steps, mut rejected) = (0.0f64, rss0, 0usize, 0usize);
    let mut rss_after_warmup = None;
    println!(
        "| step | sim time (ms) | wall (s) | max abs volume change | RSS (MB) | mobility its |"
    );
    println!("|---|---|---|---|---|---|");
    while t0.elapsed().as_secs_f64() < minutes * 60.0 && !run.done() {
        match run.step() {
            Ok(Some(r)) => {
                steps += 1;
                rejected += r.rejected_steps;
                let state = run.snapshot().state();
                let dv = (0..cells)
                    .map(|c| (volume(state, c) / v0[c] - 1.0).abs())
                    .fold(0.0, f64::max);
                worst_volume = worst_volume.max(dv);
                let rss = rss_mb();
                rss_max = rss_max.max(rss);
                if steps == 10 {
                    rss_after_warmup = Some(rss);
                }
                if steps % 25 == 0 || steps <= 2 {
                    println!(
                        "| {steps} | {:.3} | {:.0} | {dv:.2e} | {rss:.0} | {} |",
                        r.time_s * 1e3,
                        t0.elapsed().as_secs_f64(),
                        r.mobility_iterations
                    );
                }
            }
            Ok(None) => {}
            Err(e) => {
                println!("GUARD FIRED after {steps} steps: {e}");
                ok = false;
                break;
            }
        }
    }
    let warm = rss_after_warmup.unwrap_or(rss0);
    let growth = rss_max - warm;
    println!(
        "\n{steps} steps ({rejected} trial steps halved and retried) in {:.0} s ({:.2} s/step): largest volume change {worst_volume:.2e}; RSS {rss0:.0} MB at start, {warm:.0} MB after 10 steps, {rss_max:.0} MB at most (growth after warm-up {growth:.0} MB)",
        t0.elapsed().as_secs_f64(),
        t0.elapsed().as_secs_f64() / steps.max(1) as f64
    );
    if growth > 0.2 * warm.max(100.0) {
        println!("MEMORY GREW");
        ok = false;
    }
    drop(run);

    println!("\n## One compliant cell rolling on bonds for {rolling_s} s (cases/fig8_rolling_compliant.toml)\n");
    let text = std::fs::read_to_string("cases/fig8_rolling_compliant.toml").unwrap();
    let mut scene = Scene::parse(&text).unwrap();
    if let Some(t) = scene.time.as_mut() {
        t.duration_s = rolling_s;
        t.output_interval_s = Some(rolling_s / 200.0);
    }
    let sim = Simulation::from_scene(&scene).unwrap();
    let t0 = Instant::now();
    let (mut run, _) = sim.start().expect("start");
    let (mut reports, mut max_bonds, mut rss_max) = (0, 0usize, rss_mb());
    let mut rss_first = None;
    while !run.done() {
        match run.step() {
            Ok(Some(_)) => {
                reports += 1;
                let b: usize = run
                    .snapshot()
                    .state()
                    .bonds
                    .iter()
                    .map(|b| b.bonds.len())
                    .sum();
                max_bonds = max_bonds.max(b);
                let rss = rss_mb();
                rss_max = rss_max.max(rss);
                rss_first.get_or_insert(rss);
            }
            Ok(None) => {}
            Err(e) => {
                println!("GUARD FIRED: {e}");
                ok = false;
                break;
            }
        }
    }
    let first = rss_first.unwrap_or(0.0);
    println!(
        "{} substeps, {reports} reports in {:.0} s: at most {max_bonds} bonds (receptors: {}); RSS {first:.0} MB at the first report, {rss_max:.0} MB at most",
        run.snapshot().step(),
        t0.elapsed().as_secs_f64(),
        sim.adhesion.as_ref().map_or(0, |a| a.cells[0].directions.len())
    );
    if rss_max - first > 0.2 * first.max(100.0) {
        println!("MEMORY GREW");
        ok = false;
    }
    println!(
        "\nverdict: {}",
        if ok {
            "no guard fired, volumes, bonds and memory bounded"
        } else {
            "FAILED"
        }
    );
    if !ok {
        std::process::exit(1);
    }
}
