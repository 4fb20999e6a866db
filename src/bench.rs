//! `leuko bench [--quick] [--out DIR]`: what this machine does, each figure beside a baseline
//! measured in the same run (the direct sum, the dense operator, one thread), written to
//! `DIR/bench.json` with charts. `benches/suite.rs` runs the same suite under `cargo bench`.
//!
//! Parts: FMM evaluate per kernel (free space, wall) against N with the direct sum; strong
//! scaling 1 thread against all; one step evaluation (forces, mobility, traction,
//! deformation) against the number of cells, dense where it fits; the adhesive loop's substeps;
//! the MCAP writer; and the speed-against-accuracy fronts (FMM digits; mesh level against the
//! exact sphere-wall values; far-field points per element). The FMM3D peer runs when a Python
//! with `fmm3dpy` is found (`LEUKO_PEER_PYTHON`, else `/tmp/peers-venv/bin/python`); otherwise
//! the figures of `../shared/peers/README.md` are shown, marked as not measured here.
//!
//! Times are machine- and noise-dependent and never asserted; [`Report::checks`] lists only
//! gross regressions no noise explains (the FMM slower than the direct sum at N = 1e5, two
//! threads slower than one), and `leuko bench` exits 1 if one fails.

use crate::chart::{line_chart, Axes, Series};
use crate::fmm::{direct::direct, Fmm, FmmOptions, KernelKind};
use crate::scene::Scene;
use crate::simulation::Simulation;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One FMM measurement.
#[derive(Serialize, Clone, Debug)]
pub struct FmmRow {
    pub kernel: String,
    pub wall: bool,
    pub n: usize,
    pub digits: u32,
    pub threads: usize,
    pub setup_seconds: f64,
    pub evaluate_seconds: f64,
    /// Relative L2 error on sampled targets against the direct sum.
    pub error: f64,
    pub points_per_second: f64,
    /// The direct sum on the sampled targets, extrapolated to all N.
    pub direct_seconds: f64,
    /// `direct_seconds / evaluate_seconds`.
    pub speedup_vs_direct: f64,
}

/// 1 thread against all of them, same work.
#[derive(Serialize, Clone, Debug)]
pub struct ScalingRow {
    pub what: String,
    pub threads: usize,
    pub one_thread_seconds: f64,
    pub seconds: f64,
    pub speedup: f64,
}

/// One step evaluation of a many-cell scene.
#[derive(Serialize, Clone, Debug)]
pub struct CellsRow {
    pub cells: usize,
    pub operator: String,
    /// The first evaluation (GMRES from zero; translation operators not yet cached included).
    pub first_seconds: f64,
    /// A time step from the third on: forces, mobility, traction, deformation of the next
    /// state (GMRES from densities extrapolated from the previous states: from the third step
    /// on the traction's guess is the quadratic through three), the step limit and the
    /// checks. The median of the third to the `2 + steps`th.
    pub step_seconds: f64,
    /// Steps timed (3 with the FMM, 1 dense).
    pub steps: usize,
    pub mobility_iterations: usize,
    pub traction_iterations: usize,
    /// Trials rejected within the step (the step cost `1 + rejected` evaluations).
    pub rejected: usize,
}

/// A point of a speed-against-accuracy front.
#[derive(Serialize, Clone, Debug)]
pub struct FrontPoint {
    pub knob: String,
    pub value: String,
    pub seconds: f64,
    pub error: f64,
}

#[derive(Serialize, Clone, Debug)]
pub struct Check {
    pub name: String,
    pub passed: bool,
    pub detail: String,
}

impl std::fmt::Display for Check {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mark = if self.passed { "ok  " } else { "FAIL" };
        write!(f, "check {mark}: {} ({})", self.name, self.detail)
    }
}

#[derive(Serialize, Clone, Debug, Default)]
pub struct Report {
    pub quick: bool,
    pub threads: usize,
    /// One-time operator precomputation per kernel (cached for the process): (kernel, wall,
    /// digits, seconds).
    pub fmm_operators: Vec<(String, bool, u32, f64)>,
    pub fmm: Vec<FmmRow>,
    /// FMM3D on the same points (measured here), or the peer README's figures (`measured:
    /// false`).
    pub peer: Vec<serde_json::Value>,
    /// `leuko fmm` run as a child process (its JSON line, with `peak_rss_mb`): the memory of
    /// one plan and evaluation alone.
    pub memory: Vec<serde_json::Value>,
    pub scaling: Vec<ScalingRow>,
    /// The P2P Stokeslet kernel's rate (pairs per second) on one thread and on all.
    pub p2p_pairs_per_second: Option<(f64, f64)>,
    pub cells: Vec<CellsRow>,
    pub fronts: Vec<FrontPoint>,
    pub adhesion: serde_json::Value,
    pub mcap: serde_json::Value,
    pub checks: Vec<Check>,
}

/// Uniform points in the unit cube lifted to z in [0.05, 1.05] (above a wall at z = 0), unit
/// normals and Gaussian densities (6 per point: Stokeslet and double layer), seeded.
fn cube(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<f64>) {
    let mut r = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
    let p = (0..n)
        .map(|_| {
            [
                r.random::<f64>(),
                r.random::<f64>(),
                0.05 + r.random::<f64>(),
            ]
        })
        .collect();
    let nn = (0..n)
        .map(|_| {
            let v: [f64; 3] = std::array::from_fn(|_| r.random::<f64>() - 0.5);
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
            [v[0] / l, v[1] / l, v[2] / l]
        })
        .collect();
    let q = (0..6 * n).map(|_| r.random::<f64>() - 0.5).collect();
    (p, nn, q)
}

/// An FMM plan at `digits` over `points` (their normals for the double layer), evaluated at
/// the points.
fn plan(
    kind: KernelKind,
    wall: bool,
    digits: u32,
    points: &[[f64; 3]],
    normals: &[[f64; 3]],
) -> Result<Fmm, String> {
    let opts = FmmOptions {
        digits,
        order: None,
        max_leaf: None,
        wall,
        ..FmmOptions::default()
    };
    Fmm::new(kind, points, Some(normals), None, &opts).map_err(|e| e.to_string())
}

/// The one-time cost of an FMM's translation operators for a kernel and digits (cached in the
/// process per kernel and order, then reused by every plan): a small plan built and evaluated.
fn warm_fmm(kind: KernelKind, wall: bool, digits: u32) -> Result<f64, String> {
    let (p, nn, q) = cube(2000, 1);
    let t = Instant::now();
    let _ = plan(kind, wall, digits, &p, &nn)?.evaluate(&q[..kind.density_dim() * 2000]);
    Ok(t.elapsed().as_secs_f64())
}

/// FMM at `n` points (plan, evaluate, error on 200 targets, direct on them extrapolated).
fn fmm_row(kind: KernelKind, wall: bool, n: usize, digits: u32) -> Result<FmmRow, String> {
    fmm_row_with(kind, wall, n, digits, false)
}

/// [`fmm_row`] with the order checked on the points (`CheckedFmm`): setup is the plan and the
/// first evaluation with its check (and any climb), evaluate a second evaluation.
fn checked_row(kind: KernelKind, wall: bool, n: usize, digits: u32) -> Result<FmmRow, String> {
    fmm_row_with(kind, wall, n, digits, true)
}

fn fmm_row_with(
    kind: KernelKind,
    wall: bool,
    n: usize,
    digits: u32,
    checked: bool,
) -> Result<FmmRow, String> {
    let (p, nn, q) = cube(n, 7);
    let dd = kind.density_dim();
    let q = &q[..dd * n];
    let t0 = Instant::now();
    let (u, name, setup, eval) = if checked {
        let opts = FmmOptions {
            digits,
            order: None,
            max_leaf: None,
            wall,
            ..FmmOptions::default()
        };
        let plan = crate::fmm::CheckedFmm::new(kind, &p, Some(&nn), None, None, &opts)
            .map_err(|e| e.to_string())?;
        let _ = plan.evaluate(q);
        let setup = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let u = plan.evaluate(q);
        let name = format!("{} (checked: order {})", kind.name(), plan.order());
        (u, name, setup, t1.elapsed().as_secs_f64())
    } else {
        let plan = plan(kind, wall, digits, &p, &nn)?;
        let setup = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let u = plan.evaluate(q);
        (
            u,
            kind.name().to_string(),
            setup,
            t1.elapsed().as_secs_f64(),
        )
    };
    let m = 200.min(n);
    let stride = n / m;
    let idx: Vec<usize> = (0..m).map(|k| k * stride).collect();
    let targets: Vec<[f64; 3]> = idx.iter().map(|&i| p[i]).collect();
    let t2 = Instant::now();
    let d = direct(kind, wall, &p, Some(&nn), Some(&targets), q);
    let direct_seconds = t2.elapsed().as_secs_f64() * n as f64 / m as f64;
    let td = kind.target_dim();
    let sampled: Vec<f64> = idx
        .iter()
        .flat_map(|&i| u[i * td..(i + 1) * td].iter().copied())
        .collect();
    Ok(FmmRow {
        kernel: name,
        wall,
        n,
        digits,
        threads: rayon::current_num_threads(),
        setup_seconds: setup,
        evaluate_seconds: eval,
        error: rel(&sampled, &d),
        points_per_second: n as f64 / eval,
        direct_seconds,
        speedup_vs_direct: direct_seconds / eval,
    })
}

/// The FMM rows' points ([`cube`] with their seed) and Stokeslet strengths as `.npy` files in
/// `dir` for a child process: `(sources, strengths, output)` paths, named `prefix_*.npy`.
fn cube_npy(n: usize, dir: &Path, prefix: &str) -> Result<(PathBuf, PathBuf, PathBuf), String> {
    let (p, _, q) = cube(n, 7);
    let [ps, fs, out] = ["sources", "f", "u"].map(|s| dir.join(format!("{prefix}_{s}.npy")));
    let pts: Vec<f64> = p.iter().flatten().copied().collect();
    crate::fmm::npy::write(&ps, &[n, 3], &pts)?;
    crate::fmm::npy::write(&fs, &[n, 3], &q[..3 * n])?;
    Ok((ps, fs, out))
}

/// The FMM3D peer's figures: measured with `python` on the same points when it has `fmm3dpy`,
/// else those of the peer's README (not measured in this run).
fn peer(n: usize, digits: &[u32], dir: &Path) -> Vec<serde_json::Value> {
    let python =
        std::env::var("LEUKO_PEER_PYTHON").unwrap_or_else(|_| "/tmp/peers-venv/bin/python".into());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/peers/fmm3d_peer.py");
    let has = std::process::Command::new(&python)
        .args(["-c", "import fmm3dpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has || !script.exists() {
        // ../shared/peers/README.md, FMM3D 2.1.0 with OpenMP, 2 threads, cube Stokeslet.
        // Only the rows at the N of our own digits front: the table sets them side by side.
        return [(1e4, 3, 0.20), (1e4, 6, 0.62), (1e4, 9, 1.05), (1e5, 3, 2.23), (1e5, 6, 10.05), (1e5, 9, 11.59), (1e6, 3, 25.5), (1e6, 6, 87.6)]
            .iter()
            .filter(|(m, _, _)| *m as usize == n)
            .map(|(n, d, s)| serde_json::json!({"peer": "fmm3d", "measured": false, "kernel": "stokeslet", "n": *n as usize, "digits": d, "evaluate_seconds": s,
                "source": "../shared/peers/README.md (2-core machine, 2026-12-13)"}))
            .collect();
    }
    let Ok((ps, fs, out)) = cube_npy(n, dir, "peer") else {
        return Vec::new();
    };
    digits
        .iter()
        .filter_map(|&d| {
            let o = std::process::Command::new(&python)
                .arg(&script)
                .args([
                    "--sources",
                    ps.to_str()?,
                    "--stokeslet",
                    fs.to_str()?,
                    "--eps",
                    &format!("1e-{d}"),
                    "--out",
                    out.to_str()?,
                ])
                .output()
                .ok()?;
            let mut v: serde_json::Value = serde_json::from_slice(o.stdout.trim_ascii()).ok()?;
            v["measured"] = true.into();
            v["digits"] = d.into();
            v["n"] = n.into();
            Some(v)
        })
        .collect()
}

/// Peak memory of one FMM (plan and evaluate) at `n` cube points and `digits`: `leuko fmm` in
/// a child process on the same points, so nothing else in the bench counts.
fn memory(
    kind: &str,
    wall: bool,
    n: usize,
    digits: u32,
    dir: &Path,
) -> Result<serde_json::Value, String> {
    let (ps, fs, out) = cube_npy(n, dir, "mem")?;
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut cmd = std::process::Command::new(exe);
    cmd.args(["fmm", "--kernel", kind, "--digits", &digits.to_string()])
        .arg("--sources")
        .arg(&ps)
        .arg("--strengths")
        .arg(&fs)
        .arg("--out")
        .arg(&out);
    if wall {
        cmd.arg("--wall");
    }
    let o = cmd.output().map_err(|e| e.to_string())?;
    for f in [&ps, &fs, &out] {
        let _ = std::fs::remove_file(f);
    }
    if !o.status.success() {
        return Err(format!(
            "leuko fmm failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        ));
    }
    serde_json::from_slice(o.stdout.trim_ascii()).map_err(|e| e.to_string())
}

/// `threads` workers for `f` (a local pool: the global one is left alone).
fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
        .install(f)
}

/// A suspension of `cells` elastic cells (a = 4 um, G = 1 kPa) at random above the wall, as
/// `cases/suspension_200.toml` (level 4, tolerance 1e-4, centre points).
fn suspension(cells: usize, operator: &str, far: &str, tol: f64) -> Result<String, String> {
    let side = (cells as f64 * 4000.0 / 40.0).sqrt().max(30.0);
    let centres = crate::scene::random_centres(
        cells,
        4.0,
        1.0,
        [0.0, 0.0, 5.0],
        [side, side, 45.0],
        cells as u64,
    )?;
    let mut s = format!(
        "name = 'bench'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\n[numerics]\nmesh_level = 4\n\
         gmres_tolerance = {tol:e}\noperator = '{operator}'\nfar_field_points = '{far}'\n[forces]\n[time]\nduration_s = 0.01\n"
    );
    for c in centres {
        s.push_str(&format!(
            "[[cells]]\nradius_um = 4.0\ncenter_um = [{:.3}, {:.3}, {:.3}]\nshear_modulus_pa = 1000.0\n",
            c[0], c[1], c[2]
        ));
    }
    Ok(s)
}

/// Fill the process-wide caches (FMM operators per kernel and order, the elastic map, the
/// preconditioner's reference blocks) for these settings with a two-cell scene, so that the
/// timings after it measure the work of a step, as in a run after its first step.
fn warm_up(operator: &str, far: &str, tol: f64) -> Result<(), String> {
    step(&suspension(2, operator, far, tol)?).map(|_| ())
}

/// A scene timed as a run does it: the first evaluation (`Simulation::start`: forces,
/// mobility, traction and deformation of the initial state, GMRES from zero, plus any
/// translation operators not cached yet), then time steps (each evaluates the next state with
/// GMRES started from the previous states' densities).
struct Timed {
    first_seconds: f64,
    /// The median of the timed steps (one step alone moves by 10-20% between runs at 50
    /// cells on this shared machine).
    step_seconds: f64,
    /// Steps timed.
    steps: usize,
    /// GMRES products of the median step's accepted state (mobility, traction; with Heun the
    /// corrected state's, which starts from the predictor's densities).
    iterations: (usize, usize),
    /// Trial steps halved and retried before the median step was accepted (each one more
    /// evaluation).
    rejected: usize,
    /// Velocities of the initial state (um/s).
    velocity: Vec<f64>,
}

fn step(text: &str) -> Result<Timed, String> {
    step_after(text, 0, 1)
}

/// [`step`] timing `timed` steps after `before` untimed ones (their median): from the second
/// step on, GMRES starts from densities extrapolated from the last states, as in a run.
fn step_after(text: &str, before: usize, timed: usize) -> Result<Timed, String> {
    let sim = Simulation::from_scene(&Scene::parse(text)?)?;
    let t0 = Instant::now();
    let (mut run, first) = sim.start().map_err(|e| e.to_string())?;
    let first_seconds = t0.elapsed().as_secs_f64();
    for _ in 0..before {
        run.step().map_err(|e| e.to_string())?;
    }
    let mut steps = Vec::new();
    for _ in 0..timed.max(1) {
        let t1 = Instant::now();
        let report = run
            .step()
            .map_err(|e| e.to_string())?
            .ok_or("the run ended before its timed steps")?;
        steps.push((t1.elapsed().as_secs_f64(), report));
    }
    steps.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (step_seconds, report) = &steps[steps.len() / 2];
    Ok(Timed {
        first_seconds,
        step_seconds: *step_seconds,
        steps: steps.len(),
        iterations: (report.mobility_iterations, report.traction_iterations),
        rejected: report.rejected_steps,
        velocity: first
            .cells
            .iter()
            .flat_map(|c| c.velocity_um_per_s)
            .collect(),
    })
}

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den.max(1e-300)).sqrt()
}

/// Run the suite; `progress` gets a line per measurement.
pub fn run(quick: bool, out: &Path, progress: &mut dyn FnMut(&str)) -> Result<Report, String> {
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let threads = rayon::current_num_threads();
    let mut r = Report {
        quick,
        threads,
        ..Report::default()
    };
    // FMM against N, per kernel, at 6 digits.
    let ns: &[usize] = if quick {
        &[10_000, 100_000]
    } else {
        &[10_000, 100_000, 1_000_000]
    };
    for (kind, wall) in [
        (KernelKind::Stokeslet, false),
        (KernelKind::Stokeslet, true),
        (KernelKind::StokesletStresslet, true),
    ] {
        let t = warm_fmm(kind, wall, 6)?;
        r.fmm_operators.push((kind.name().into(), wall, 6, t));
        // Quick runs: the wall double layer at 1e4 only (at 1e5 it is the run's longest row).
        let quick_skip = quick && kind == KernelKind::StokesletStresslet;
        for &n in ns.iter().filter(|&&n| !quick_skip || n <= 10_000) {
            let row = fmm_row(kind, wall, n, 6)?;
            progress(&format!(
                "fmm {} {} N={n}: evaluate {:.3} s (setup {:.3} s), error {:.1e}, {:.2e} points/s, {:.1}x the direct sum",
                row.kernel,
                if wall { "wall" } else { "free" },
                row.evaluate_seconds,
                row.setup_seconds,
                row.error,
                row.points_per_second,
                row.speedup_vs_direct
            ));
            r.fmm.push(row);
        }
    }
    // The same with the order checked on the points (as the many-cell operators use it).
    for (kind, wall) in [
        (KernelKind::Stokeslet, false),
        (KernelKind::Stokeslet, true),
        (KernelKind::StokesletStresslet, true),
    ] {
        // Full runs only: a climb builds the operators of each order it tries.
        for &n in ns.iter().filter(|&&n| n <= 100_000 && !quick) {
            let row = checked_row(kind, wall, n, 6)?;
            progress(&format!(
                "fmm {} {} N={n}: evaluate {:.3} s (plan and first, checked, evaluation {:.3} s), error {:.1e}",
                row.kernel,
                if wall { "wall" } else { "free" },
                row.evaluate_seconds,
                row.setup_seconds,
                row.error,
            ));
            r.fmm.push(row);
        }
    }
    // The digits front (wall Stokeslet).
    let nf = if quick { 50_000 } else { 100_000 };
    for d in [3, 6, 9] {
        let t = warm_fmm(KernelKind::Stokeslet, true, d)?;
        r.fmm_operators.push(("stokeslet".into(), true, d, t));
        let row = fmm_row(KernelKind::Stokeslet, true, nf, d)?;
        progress(&format!(
            "fmm digits {d} N={nf}: evaluate {:.3} s, error {:.1e}",
            row.evaluate_seconds, row.error
        ));
        r.fronts.push(FrontPoint {
            knob: "fmm_digits".into(),
            value: d.to_string(),
            seconds: row.evaluate_seconds,
            error: row.error,
        });
        if d == 6 {
            r.fronts.push(FrontPoint {
                knob: "fmm_digits".into(),
                value: "direct".into(),
                seconds: row.direct_seconds,
                error: 1e-15,
            });
        }
    }
    // The same digits on the peer's points and kernel (free-space Stokeslet).
    for d in [3, 6, 9] {
        let row = fmm_row(KernelKind::Stokeslet, false, nf, d)?;
        progress(&format!(
            "fmm free digits {d} N={nf}: evaluate {:.3} s, error {:.1e}",
            row.evaluate_seconds, row.error
        ));
        r.fronts.push(FrontPoint {
            knob: "fmm_digits_free".into(),
            value: d.to_string(),
            seconds: row.evaluate_seconds,
            error: row.error,
        });
    }
    r.peer = peer(nf, &[3, 6, 9], &std::env::temp_dir());
    // Memory of one FMM at 6 digits and N = 1e6, in a child process (full runs only: the
    // child builds its operators again).
    let nm = 1_000_000;
    for wall in [false, true].into_iter().filter(|_| !quick) {
        let v = memory("stokeslet", wall, nm, 6, &std::env::temp_dir())?;
        progress(&format!(
            "fmm memory stokeslet{} N={nm}: peak resident {} MB (evaluate {} s)",
            if wall { " wall" } else { "" },
            v["peak_rss_mb"],
            v["evaluate_seconds"]
        ));
        r.memory.push(v);
    }
    // Strong scaling: one thread against all.
    if threads > 1 {
        let n = if quick { 50_000 } else { 200_000 };
        let (p, nn, q) = cube(n, 9);
        let plan = plan(KernelKind::Stokeslet, true, 6, &p, &nn)?;
        let q = &q[..3 * n];
        let time = |k: usize| {
            with_threads(k, || {
                let t = Instant::now();
                let _ = plan.evaluate(q);
                t.elapsed().as_secs_f64()
            })
        };
        let (t1, tn) = (time(1), time(threads));
        r.scaling.push(ScalingRow {
            what: format!("FMM evaluate, wall Stokeslet, N = {n}"),
            threads,
            one_thread_seconds: t1,
            seconds: tn,
            speedup: t1 / tn,
        });
        // The P2P kernel at its peak: the free Stokeslet direct sum, 4096 sources on 16384
        // targets (6.7e7 pairs), the FMM's near-field loop.
        let (p, _, q) = cube(16_384, 11);
        let src = &p[..4096];
        let fq = &q[..3 * 4096];
        let pairs = (4096 * p.len()) as f64;
        let direct_time = |k: usize| {
            with_threads(k, || {
                let t = Instant::now();
                let u = direct(KernelKind::Stokeslet, false, src, None, Some(&p), fq);
                std::hint::black_box(u);
                t.elapsed().as_secs_f64()
            })
        };
        let (t1, tn) = (direct_time(1), direct_time(threads));
        r.p2p_pairs_per_second = Some((pairs / t1, pairs / tn));
        r.scaling.push(ScalingRow {
            what: "direct sum (P2P Stokeslet), 4096 x 16384 pairs".into(),
            threads,
            one_thread_seconds: t1,
            seconds: tn,
            speedup: t1 / tn,
        });
        let text = suspension(if quick { 10 } else { 50 }, "fmm", "centre", 1e-4)?;
        warm_up("fmm", "centre", 1e-4)?;
        let ts = |k: usize| with_threads(k, || step(&text).map(|s| s.step_seconds));
        // One untimed run first: the suspension's checked orders may need translation
        // operators the two-cell warm-up did not (computed once per process).
        ts(threads)?;
        let (s1, sn) = (ts(1)?, ts(threads)?);
        r.scaling.push(ScalingRow {
            what: format!(
                "step evaluation, {} cells, FMM",
                if quick { 10 } else { 50 }
            ),
            threads,
            one_thread_seconds: s1,
            seconds: sn,
            speedup: s1 / sn,
        });
        for s in &r.scaling {
            progress(&format!(
                "scaling {}: 1 thread {:.3} s, {threads} threads {:.3} s, {:.2}x",
                s.what, s.one_thread_seconds, s.seconds, s.speedup
            ));
        }
    }
    // Many cells: a step evaluation against the number of cells, dense where it fits.
    let counts: &[usize] = if quick {
        &[10, 50]
    } else {
        &[10, 50, 100, 200, 400]
    };
    for op in ["fmm", "dense"] {
        warm_up(op, "centre", 1e-4)?;
    }
    for &n in counts {
        for op in ["fmm", "dense"] {
            if op == "dense" && n > if quick { 10 } else { 50 } {
                continue;
            }
            // From the third step on (the first whose guesses have their full history, as in a
            // run): the median of three with the FMM, the third alone dense (34 s at 50 cells).
            let timed = if op == "dense" { 1 } else { 3 };
            let t = step_after(&suspension(n, op, "centre", 1e-4)?, 2, timed)?;
            let (mi, ti) = t.iterations;
            progress(&format!(
                "cells {n} {op}: step {:.2} s ({} trial(s); first evaluation {:.2} s), GMRES {mi} / {ti}",
                t.step_seconds,
                1 + t.rejected,
                t.first_seconds
            ));
            r.cells.push(CellsRow {
                cells: n,
                operator: op.into(),
                first_seconds: t.first_seconds,
                step_seconds: t.step_seconds,
                steps: t.steps,
                mobility_iterations: mi,
                traction_iterations: ti,
                rejected: t.rejected,
            });
        }
    }
    // Far-field points per element: error against a tight dense solve, 12 cells (quick runs
    // leave out the Gauss points, the slowest row: 9x the sources).
    let reference = step(&suspension(12, "dense", "centre", 1e-10)?)?.velocity;
    let far_fields: &[(&str, &str)] = if quick {
        &[("fmm", "centre"), ("dense", "centre")]
    } else {
        &[("fmm", "centre"), ("fmm", "gauss"), ("dense", "centre")]
    };
    for &(op, far) in far_fields {
        warm_up(op, far, 1e-6)?;
        let t = step(&suspension(12, op, far, 1e-6)?)?;
        // Per evaluation: a rejected trial would count twice.
        let (st, v) = (t.step_seconds / (1 + t.rejected) as f64, t.velocity);
        let value = if op == "dense" {
            "dense".to_string()
        } else {
            far.to_string()
        };
        progress(&format!(
            "far field {value}: step {st:.2} s, error {:.1e}",
            rel(&v, &reference)
        ));
        r.fronts.push(FrontPoint {
            knob: "far_field_points".into(),
            value,
            seconds: st,
            error: rel(&v, &reference),
        });
    }
    // Mesh level against the exact sphere-wall resistances (h/a = 1.5431).
    let levels: &[usize] = if quick {
        &[2, 4, 8]
    } else {
        &[2, 4, 6, 8, 12, 16]
    };
    let row = crate::reference::WALL_TABLE[1];
    for &level in levels {
        let g = crate::reference::sphere_wall(row.h, level, true, &Default::default());
        let e = [
            (g.row.ft / row.ft - 1.0).abs(),
            (g.row.tr / row.tr - 1.0).abs(),
            (g.row.lambda / row.lambda - 1.0).abs(),
        ]
        .into_iter()
        .fold(0.0, f64::max);
        progress(&format!(
            "mesh level {level}: {:.2} s, error {e:.1e}",
            g.seconds
        ));
        r.fronts.push(FrontPoint {
            knob: "mesh_level".into(),
            value: level.to_string(),
            seconds: g.seconds,
            error: e,
        });
    }
    // The adhesive loop (the compliant rolling cell of seed Fig. 8: bonds, Hertz contact, the
    // traction map).
    {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/fig8_rolling_compliant.toml"),
        )
        .map_err(|e| e.to_string())?;
        let sim = Simulation::from_scene(&Scene::parse(&text)?)?;
        let stop = std::sync::atomic::AtomicBool::new(false);
        let (_, s) = sim
            .run_adhesive(&mut [], &stop)
            .map_err(|e| e.to_string())?;
        progress(&format!(
            "adhesion: {} substeps in {:.2} s ({:.0} per second; bonds and Monte Carlo {:.2} s, maps {:.2} s)",
            s.substeps,
            s.total_seconds,
            s.substeps as f64 / s.total_seconds,
            s.adhesion_seconds,
            s.map_seconds
        ));
        r.adhesion = serde_json::json!({"case": "fig8_rolling_compliant", "substeps": s.substeps, "seconds": s.total_seconds,
            "substeps_per_second": s.substeps as f64 / s.total_seconds, "adhesion_seconds": s.adhesion_seconds,
            "map_seconds": s.map_seconds, "maps": s.maps, "motion_seconds": s.motion_seconds});
    }
    // The MCAP writer: reports of 50 cells, against building them in memory (the summary).
    {
        let report = crate::simulation::StepReport {
            step: 0,
            time_s: 0.0,
            dt_s: 1e-4,
            cells: (0..50)
                .map(|i| crate::simulation::CellReport {
                    position_um: [i as f64, 0.0, 6.0],
                    velocity_um_per_s: [100.0, 0.0, 0.0],
                    angular_velocity_rad_per_s: [0.0, 10.0, 0.0],
                    aspect_ratio: 0.9,
                    orientation_deg: 20.0,
                    wall_gap_um: 1.0,
                    radius_um: 4.0,
                    orientation: [0.0, 0.0, 0.0, 1.0],
                    mesh_nodes_um: None,
                    adhesion: None,
                })
                .collect(),
            mobility_iterations: 5,
            traction_iterations: 5,
            rejected_steps: 0,
        };
        let reports = if quick { 2000 } else { 10_000 };
        use crate::simulation::Observer;
        let path = out.join("bench_writer.mcap");
        let feed = |o: &mut dyn Observer| {
            let t = Instant::now();
            for k in 0..reports {
                let mut r = report.clone();
                r.step = k;
                r.time_s = k as f64 * 1e-4;
                o.observe(&r);
            }
            t.elapsed().as_secs_f64()
        };
        let t0 = Instant::now();
        let mut log = crate::output::McapLog::create(&path, "bench", "", vec![None; 50], true)?;
        feed(&mut log);
        log.finish()?;
        let write = t0.elapsed().as_secs_f64();
        let memory = feed(&mut crate::summary::Summary::new("bench", 0));
        let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        let _ = std::fs::remove_file(&path);
        progress(&format!(
            "mcap: {reports} reports of 50 cells in {write:.3} s ({:.0} per second, {:.1} MB), summary alone {memory:.3} s",
            reports as f64 / write,
            bytes as f64 / 1e6
        ));
        r.mcap = serde_json::json!({"reports": reports, "cells": 50, "seconds": write, "reports_per_second": reports as f64 / write,
            "bytes": bytes, "summary_seconds": memory, "ratio_to_summary": write / memory.max(1e-9)});
    }
    // Gross regressions only.
    if let Some(f) = r
        .fmm
        .iter()
        .find(|f| f.n == 100_000 && f.wall && f.kernel == "stokeslet")
    {
        r.checks.push(Check {
            name: "FMM faster than the direct sum at N = 1e5".into(),
            passed: f.speedup_vs_direct > 1.0,
            detail: format!("{:.1}x", f.speedup_vs_direct),
        });
    }
    for s in &r.scaling {
        r.checks.push(Check {
            name: format!("{} threads not slower than 1: {}", s.threads, s.what),
            passed: s.seconds <= 1.1 * s.one_thread_seconds,
            detail: format!("{:.2}x", s.speedup),
        });
    }
    charts(&r, out)?;
    crate::batch::write_atomic(&out.join("bench.md"), &markdown(&r))
        .map_err(|e| format!("cannot write {}: {e}", out.join("bench.md").display()))?;
    let json = serde_json::to_string_pretty(&r).map_err(|e| e.to_string())?;
    crate::batch::write_atomic(&out.join("bench.json"), &json)
        .map_err(|e| format!("cannot write {}: {e}", out.join("bench.json").display()))?;
    Ok(r)
}

fn save(out: &Path, name: &str, axes: &Axes, series: &[Series]) -> Result<(), String> {
    for ext in ["svg", "png"] {
        line_chart(&out.join(format!("{name}.{ext}")), axes, series)?;
    }
    Ok(())
}

/// The report's charts: time against N, strong scaling, the fronts, the cells.
fn charts(r: &Report, out: &Path) -> Result<(), String> {
    let mut s = Vec::new();
    for (kernel, wall) in [
        ("stokeslet", false),
        ("stokeslet", true),
        ("stokeslet+stresslet", true),
    ] {
        let rows: Vec<&FmmRow> = r
            .fmm
            .iter()
            .filter(|f| f.kernel == kernel && f.wall == wall)
            .collect();
        let name = format!("{kernel}{}", if wall { ", wall" } else { "" });
        s.push(Series {
            name: format!("FMM {name}"),
            points: rows
                .iter()
                .map(|f| (f.n as f64, f.evaluate_seconds))
                .collect(),
            dashed: false,
        });
        s.push(Series {
            name: format!("direct {name} (extrapolated)"),
            points: rows
                .iter()
                .map(|f| (f.n as f64, f.direct_seconds))
                .collect(),
            dashed: true,
        });
    }
    let peer: Vec<(f64, f64)> = r
        .peer
        .iter()
        .filter(|p| p["digits"] == 6)
        .filter_map(|p| Some((p["n"].as_f64()?, p["evaluate_seconds"].as_f64()?)))
        .collect();
    if !peer.is_empty() {
        let measured = r.peer.iter().any(|p| p["measured"] == true);
        s.push(Series {
            name: format!(
                "FMM3D Stokeslet{}",
                if measured {
                    ""
                } else {
                    " (peer README, not this run)"
                }
            ),
            points: peer,
            dashed: false,
        });
    }
    if let Some(f) = r.fmm.first() {
        let (n0, t0) = (f.n as f64, f.evaluate_seconds);
        let top = r.fmm.iter().map(|f| f.n as f64).fold(n0, f64::max).max(1e6);
        s.push(Series {
            name: "O(N)".into(),
            points: vec![(n0, t0), (top, t0 * top / n0)],
            dashed: true,
        });
        s.push(Series {
            name: "O(N^2)".into(),
            points: vec![(n0, t0), (top, t0 * (top / n0).powi(2))],
            dashed: true,
        });
    }
    save(
        out,
        "bench_time_vs_n",
        &Axes {
            title: "FMM evaluate (6 digits) vs N",
            x_label: "N",
            y_label: "seconds",
            log_x: true,
            log_y: true,
        },
        &s,
    )?;
    if !r.scaling.is_empty() {
        let s: Vec<Series> = r
            .scaling
            .iter()
            .map(|x| Series {
                name: x.what.clone(),
                points: vec![(1.0, 1.0), (x.threads as f64, x.speedup)],
                dashed: false,
            })
            .chain(std::iter::once(Series {
                name: "ideal".into(),
                points: vec![(1.0, 1.0), (r.threads as f64, r.threads as f64)],
                dashed: true,
            }))
            .collect();
        save(
            out,
            "bench_scaling",
            &Axes {
                title: "Strong scaling",
                x_label: "threads",
                y_label: "speedup over 1 thread",
                log_x: false,
                log_y: false,
            },
            &s,
        )?;
    }
    for (knob, title) in [
        ("fmm_digits", "FMM digits: error vs evaluate time"),
        ("mesh_level", "Mesh level: sphere-wall error vs solve time"),
        (
            "far_field_points",
            "Far-field points: velocity error vs step time (12 cells)",
        ),
    ] {
        let series = |k: &str, name: &str, direct: bool| Series {
            name: name.into(),
            points: r
                .fronts
                .iter()
                .filter(|f| f.knob == k && (f.value == "direct") == direct)
                .map(|f| (f.seconds, f.error.max(1e-16)))
                .collect(),
            dashed: direct,
        };
        let mut s = vec![series(knob, knob, false)];
        if knob == "fmm_digits" {
            s[0].name = "ours, wall Stokeslet (3, 6, 9 digits)".into();
            s.push(series(
                "fmm_digits_free",
                "ours, free Stokeslet (3, 6, 9 digits)",
                false,
            ));
            s.push(series(
                "fmm_digits",
                "direct sum, wall (extrapolated)",
                true,
            ));
            let peer: Vec<(f64, f64)> = r
                .peer
                .iter()
                .filter_map(|p| Some((p["evaluate_seconds"].as_f64()?, p["rel_err"].as_f64()?)))
                .collect();
            if !peer.is_empty() {
                s.push(Series {
                    name: "FMM3D, free Stokeslet, same points".into(),
                    points: peer,
                    dashed: false,
                });
            }
        }
        save(
            out,
            &format!("bench_front_{knob}"),
            &Axes {
                title,
                x_label: "seconds",
                y_label: "relative error",
                log_x: true,
                log_y: true,
            },
            &s,
        )?;
    }
    let mut s = Vec::new();
    for op in ["fmm", "dense"] {
        let pts: Vec<(f64, f64)> = r
            .cells
            .iter()
            .filter(|c| c.operator == op)
            .map(|c| (c.cells as f64, c.step_seconds))
            .collect();
        s.push(Series {
            name: op.into(),
            points: pts,
            dashed: false,
        });
    }
    if let Some(c) = r.cells.iter().find(|c| c.operator == "fmm") {
        let top = r.cells.iter().map(|c| c.cells as f64).fold(1.0, f64::max);
        s.push(Series {
            name: "O(N)".into(),
            points: vec![
                (c.cells as f64, c.step_seconds),
                (top, c.step_seconds * top / c.cells as f64),
            ],
            dashed: true,
        });
    }
    save(
        out,
        "bench_cells",
        &Axes {
            title: "Step evaluation vs cells (level 4)",
            x_label: "cells",
            y_label: "seconds",
            log_x: true,
            log_y: true,
        },
        &s,
    )
}

/// The report's tables (Markdown, as the README shows them).
pub fn markdown(r: &Report) -> String {
    use std::fmt::Write;
    let mut m = String::new();
    let _ = writeln!(m, "Machine: {} threads. FMM at 6 digits, uniform points in a unit cube (z >= 0.05), error on 200 targets against the direct sum on them; the direct time is theirs extrapolated to N.\n", r.threads);
    let ops: Vec<String> = r
        .fmm_operators
        .iter()
        .map(|(k, w, d, t)| format!("{k}{} {d} digits {t:.1} s", if *w { " wall" } else { "" }))
        .collect();
    let _ = writeln!(m, "One-time translation operators (cached per kernel and order for the process, not in the setup column): {}.\n", ops.join(", "));
    let _ = writeln!(
        m,
        "| kernel | N | setup (s) | evaluate (s) | error | points/s | direct (s) | FMM speedup |"
    );
    let _ = writeln!(m, "|---|---|---|---|---|---|---|---|");
    for f in &r.fmm {
        let _ = writeln!(
            m,
            "| {}{} | {:.0e} | {:.2} | {:.2} | {:.1e} | {:.2e} | {:.1} | {:.1}x |",
            f.kernel,
            if f.wall { ", wall" } else { "" },
            f.n as f64,
            f.setup_seconds,
            f.evaluate_seconds,
            f.error,
            f.points_per_second,
            f.direct_seconds,
            f.speedup_vs_direct
        );
    }
    if !r.memory.is_empty() {
        let _ = writeln!(
            m,
            "\nPeak resident memory of one plan and evaluation (`leuko fmm` as a child process, cube points, 6 digits):\n"
        );
        let _ = writeln!(m, "| kernel | N | peak resident (MB) | evaluate (s) |");
        let _ = writeln!(m, "|---|---|---|---|");
        for v in &r.memory {
            let _ = writeln!(
                m,
                "| {}{} | {:.0e} | {:.0} | {:.2} |",
                v["kernel"].as_str().unwrap_or("?"),
                if v["wall"] == true { ", wall" } else { "" },
                v["n_sources"].as_f64().unwrap_or(f64::NAN),
                v["peak_rss_mb"].as_f64().unwrap_or(f64::NAN),
                v["evaluate_seconds"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    if !r.peer.is_empty() {
        let _ = writeln!(
            m,
            "\nFMM3D (`fmm3dpy`), cube Stokeslet, free space{}:\n",
            if r.peer.iter().any(|p| p["measured"] == true) {
                ", measured in this run on the same points"
            } else {
                ", figures of ../shared/peers/README.md (not measured in this run: no Python with fmm3dpy)"
            }
        );
        let _ = writeln!(m, "| N | digits | FMM3D evaluate (s) | FMM3D error | FMM3D OpenMP | ours, same points (s) | ours error | ours / FMM3D |");
        let _ = writeln!(m, "|---|---|---|---|---|---|---|---|");
        for p in &r.peer {
            let ours = r.fronts.iter().find(|f| {
                f.knob == "fmm_digits_free" && p["digits"] == f.value.parse::<u32>().unwrap_or(0)
            });
            let t = p["evaluate_seconds"].as_f64().unwrap_or(f64::NAN);
            let _ = writeln!(
                m,
                "| {:.0e} | {} | {t:.2} | {} | {} | {} | {} | {} |",
                p["n"].as_f64().unwrap_or(0.0),
                p["digits"],
                p["rel_err"]
                    .as_f64()
                    .map_or("-".to_string(), |e| format!("{e:.1e}")),
                p["omp"].as_bool().map_or("-".to_string(), |o| if o {
                    "yes".into()
                } else {
                    "no (1 thread)".into()
                }),
                ours.map_or("-".to_string(), |f| format!("{:.2}", f.seconds)),
                ours.map_or("-".to_string(), |f| format!("{:.1e}", f.error)),
                ours.map_or("-".to_string(), |f| format!("{:.2}x", f.seconds / t)),
            );
        }
    }
    if !r.scaling.is_empty() {
        let _ = writeln!(
            m,
            "\n| strong scaling | 1 thread (s) | {} threads (s) | speedup |",
            r.threads
        );
        let _ = writeln!(m, "|---|---|---|---|");
        for s in &r.scaling {
            let _ = writeln!(
                m,
                "| {} | {:.3} | {:.3} | {:.2}x |",
                s.what, s.one_thread_seconds, s.seconds, s.speedup
            );
        }
    }
    if let Some((one, all)) = r.p2p_pairs_per_second {
        let _ = writeln!(
            m,
            "\nP2P Stokeslet kernel: {one:.2e} pairs/s on 1 thread, {all:.2e} on {} (the direct-sum row above).",
            r.threads
        );
    }
    let _ = writeln!(m, "\nA time step from the third on (forces, mobility, traction, deformation; GMRES started from densities extrapolated from the previous states, the traction's through three; with the FMM the median of the third, fourth and fifth steps, dense the third alone) of elastic cells (level 4, tolerance 1e-4, centre far-field points) at random above the wall (the default Heun scheme: two evaluations a step); the first evaluation is the run's start (GMRES from zero, with any operators not cached yet):\n");
    let _ = writeln!(m, "| cells | operator | first evaluation (s) | step (s) | trials in the step | GMRES products of the accepted state (mobility / traction) | dense / FMM |");
    let _ = writeln!(m, "|---|---|---|---|---|---|---|");
    for c in &r.cells {
        let ratio = r
            .cells
            .iter()
            .find(|d| d.cells == c.cells && d.operator == "dense")
            .filter(|_| c.operator == "fmm")
            .map_or("-".to_string(), |d| {
                format!("{:.2}", d.step_seconds / c.step_seconds)
            });
        let _ = writeln!(
            m,
            "| {} | {} | {:.2} | {:.2} | {} | {} / {} | {ratio} |",
            c.cells,
            c.operator,
            c.first_seconds,
            c.step_seconds,
            1 + c.rejected,
            c.mobility_iterations,
            c.traction_iterations
        );
    }
    let _ = writeln!(m, "\n| front | setting | seconds | error |");
    let _ = writeln!(m, "|---|---|---|---|");
    for f in &r.fronts {
        let _ = writeln!(
            m,
            "| {} | {} | {:.3} | {:.1e} |",
            f.knob, f.value, f.seconds, f.error
        );
    }
    let a = &r.adhesion;
    let _ = writeln!(m, "\nAdhesion ({}): {} substeps in {:.2} s, {:.0} per second (bonds and Monte Carlo {:.2} s, {} maps {:.2} s).", a["case"].as_str().unwrap_or(""), a["substeps"], a["seconds"].as_f64().unwrap_or(0.0), a["substeps_per_second"].as_f64().unwrap_or(0.0), a["adhesion_seconds"].as_f64().unwrap_or(0.0), a["maps"], a["map_seconds"].as_f64().unwrap_or(0.0));
    let w = &r.mcap;
    let _ = writeln!(m, "MCAP writer: {} reports of {} cells in {:.3} s ({:.0} per second, {:.1} MB); {:.1}x the summary observer alone.", w["reports"], w["cells"], w["seconds"].as_f64().unwrap_or(0.0), w["reports_per_second"].as_f64().unwrap_or(0.0), w["bytes"].as_f64().unwrap_or(0.0) / 1e6, w["ratio_to_summary"].as_f64().unwrap_or(0.0));
    let _ = writeln!(m, "\n| check | result |");
    let _ = writeln!(m, "|---|---|");
    for c in &r.checks {
        let _ = writeln!(
            m,
            "| {} | {} ({}) |",
            c.name,
            if c.passed { "ok" } else { "FAIL" },
            c.detail
        );
    }
    m
}

/// The default output folder.
pub fn default_out() -> PathBuf {
    PathBuf::from("out/bench")
}
