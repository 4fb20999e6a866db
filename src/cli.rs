//! The `leuko` command line.
// The doc comments of the commands are their `--help` text (clap), not rustdoc markup.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

use crate::scene::Scene;
use crate::simulation::Simulation;
use clap::{Parser, Subcommand};
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;

/// Exit code for bad input (scene file, arguments).
pub const EXIT_BAD_INPUT: u8 = 2;
/// Exit code for a solve or run that failed (no convergence, non-finite values, unphysical).
pub const EXIT_SOLVE_FAILED: u8 = 3;
/// Exit code for a run stopped by SIGINT/SIGTERM (after closing its files).
pub const EXIT_INTERRUPTED: u8 = 130;

#[derive(Parser, Debug)]
#[command(
    name = "leuko",
    version,
    about = "Deformable white blood cells in shear flow over a wall (CDL-BIEM)"
)]
pub struct Cli {
    /// Worker threads (default: RAYON_NUM_THREADS, else all cores).
    #[arg(long, global = true)]
    pub threads: Option<usize>,
    /// No progress bar and only errors on stderr.
    #[arg(short, long, global = true)]
    pub quiet: bool,
    /// More log output on stderr (-v: info, -vv: debug); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Solve the instantaneous mobility problem of a scene's initial state; prints JSON.
    Solve {
        /// Scene file (TOML).
        scene: PathBuf,
    },
    /// Evaluate an FMM (or the direct sum) on .npy points, for comparison with other
    /// libraries on identical inputs; prints one JSON line.
    Fmm(leuko_fmm::cli::FmmArgs),
    /// Run a scene in time; writes OUT/summary.json, OUT/run.mcap and, with
    /// --checkpoint-every or on SIGINT/SIGTERM, OUT/checkpoint.bin.
    Run {
        /// Scene file (TOML) with a [time] table (with --resume: optional, and it must be the
        /// checkpoint's scene).
        scene: Option<PathBuf>,
        /// Output folder (default: out/<scene file stem>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Do not write OUT/run.mcap.
        #[arg(long)]
        no_log: bool,
        /// Write OUT/checkpoint.bin every N steps (`100`) or simulated seconds (`0.01s`).
        #[arg(long, value_name = "N|Ss")]
        checkpoint_every: Option<String>,
        /// Continue the run saved in DIR/checkpoint.bin (output goes to DIR), bitwise as if
        /// never stopped.
        #[arg(long, value_name = "DIR", conflicts_with = "out")]
        resume: Option<PathBuf>,
    },
    /// Run a batch of stochastic realizations (`leuko batch BATCH.toml --out DIR
    /// [--shard i/n]`), or merge a batch folder (`leuko batch merge DIR`): writes
    /// DIR/results.csv, DIR/summary.json and charts.
    Batch {
        /// The batch file (TOML), or `merge`.
        target: PathBuf,
        /// With `merge`: the batch's output folder.
        dir: Option<PathBuf>,
        /// Output folder (default: out/<batch file stem>); shards may share it.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Run only shard i of n (0-based, `i/n`): realizations with index % n == i.
        #[arg(long)]
        shard: Option<String>,
    },
    /// What this machine does: FMM against N and the direct sum, strong scaling, many-cell
    /// steps against dense, adhesion, the MCAP writer, speed-against-accuracy fronts; writes
    /// OUT/bench.json and charts, prints the table, exits 1 on a gross regression.
    Bench {
        /// The CI subset (a few minutes on 2 cores): N up to 1e5, up to 50 cells.
        #[arg(long)]
        quick: bool,
        /// Output folder (default: out/bench).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Tables and charts of a run from its log: writes OUT/report.json, OUT/cells.csv and
    /// SVG/PNG charts.
    Report {
        /// The run's log (`leuko run` writes OUT/run.mcap).
        mcap: PathBuf,
        /// Output folder (default: the folder of the MCAP file).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Serialize)]
struct CellOut {
    velocity_um_per_s: [f64; 3],
    angular_velocity_rad_per_s: [f64; 3],
}

#[derive(Serialize)]
struct SolverOut {
    iterations: usize,
    residual: f64,
    unknowns: usize,
    seconds: f64,
}

#[derive(Serialize)]
struct SolveOut {
    cells: Vec<CellOut>,
    solver: SolverOut,
}

/// Keep freed memory in the process rather than returning it to the system (glibc).
///
/// A step allocates large temporaries (FMM expansions and spectra, near corrections, GMRES
/// bases) and frees them. Above glibc's mmap threshold (128 KB until it adapts) each one is a
/// fresh mapping, paid in page faults and zeroing at every use. Serving them from the heap
/// (blocks up to 32 MB, the most glibc allows; the heap trimmed only beyond 1 GB free) made the
/// bench's third steps faster and steadier: 50 cells 0.39-0.62 -> 0.36 s, 400 cells 3.61-3.74
/// -> 3.44-3.57 s (three alternated runs each, 2026-12-22). The cost: the resident memory
/// stays at its peak instead of shrinking after it.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::ffi::c_int;
        extern "C" {
            fn mallopt(param: c_int, value: c_int) -> c_int;
        }
        const M_TRIM_THRESHOLD: c_int = -1;
        const M_TOP_PAD: c_int = -2;
        const M_MMAP_THRESHOLD: c_int = -3;
        // SAFETY: `mallopt` only sets allocator parameters (glibc's malloc.h); it is called
        // here before any other thread exists. A value it rejects leaves the default.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20);
            mallopt(M_TRIM_THRESHOLD, 1 << 30);
            mallopt(M_TOP_PAD, 64 << 20);
        }
    }
}

/// Run the command line; returns the process exit code.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_BAD_INPUT } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    // `leuko fmm` keeps the allocator's defaults: its peak memory is a measured figure.
    if !matches!(cli.command, Command::Fmm(_)) {
        keep_freed_memory();
    }
    {
        use tracing_subscriber::prelude::*;
        // RUST_LOG as `level` or `target=level,...` (tracing-subscriber's `Targets`: no
        // regex engine in the binary); a value that does not parse falls back to the flags.
        let filter = std::env::var("RUST_LOG")
            .ok()
            .and_then(|s| s.parse::<tracing_subscriber::filter::Targets>().ok())
            .unwrap_or_else(|| {
                let level = match (cli.quiet, cli.verbose) {
                    (true, _) => tracing::Level::ERROR,
                    (_, 0) => tracing::Level::WARN,
                    (_, 1) => tracing::Level::INFO,
                    _ => tracing::Level::DEBUG,
                };
                tracing_subscriber::filter::Targets::new().with_default(level)
            });
        // stderr follows the flags; the MCAP log always keeps info and above.
        tracing_subscriber::registry()
            .with(
                tracing_subscriber::fmt::layer()
                    .with_writer(std::io::stderr)
                    // At -vv and below, closing spans print their busy time: where a step goes.
                    .with_span_events(
                        if cli.verbose >= 2 || std::env::var_os("RUST_LOG").is_some() {
                            tracing_subscriber::fmt::format::FmtSpan::CLOSE
                        } else {
                            tracing_subscriber::fmt::format::FmtSpan::NONE
                        },
                    )
                    .with_filter(filter),
            )
            .with(
                crate::output::mcap_log::TracingLayer
                    .with_filter(tracing_subscriber::filter::LevelFilter::INFO),
            )
            .init();
    }
    if let Some(n) = cli.threads {
        if n == 0 || n > 1024 {
            eprintln!("error: --threads must be between 1 and 1024, got {n}");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
        if let Err(e) = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
        {
            eprintln!("error: cannot start {n} threads: {e}");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    }
    match cli.command {
        Command::Solve { scene } => solve(&scene),
        Command::Run {
            scene,
            out,
            no_log,
            checkpoint_every,
            resume,
        } => run(RunArgs {
            scene,
            out,
            log: !no_log,
            checkpoint_every,
            resume,
            quiet: cli.quiet,
        }),
        Command::Report { mcap, out } => report(&mcap, out, cli.quiet),
        Command::Bench { quick, out } => bench(quick, out, cli.quiet),
        Command::Batch {
            target,
            dir,
            out,
            shard,
        } => batch(&target, dir, out, shard, cli.quiet),
        Command::Fmm(args) => match leuko_fmm::cli::run(&args) {
            Ok(line) => {
                println!("{line}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(EXIT_BAD_INPUT)
            }
        },
    }
}

/// Parse `i/n` with `i < n`.
fn parse_shard(s: &str) -> Option<(usize, usize)> {
    let (i, n) = s.split_once('/')?;
    let (i, n) = (i.trim().parse().ok()?, n.trim().parse().ok()?);
    (n > 0 && i < n).then_some((i, n))
}

fn batch(
    target: &std::path::Path,
    dir: Option<PathBuf>,
    out: Option<PathBuf>,
    shard: Option<String>,
    quiet: bool,
) -> ExitCode {
    use crate::batch::{merge, run, Plan};
    let bad = |msg: String| {
        eprintln!("error: {msg}");
        ExitCode::from(EXIT_BAD_INPUT)
    };
    if target.as_os_str() == "merge" {
        let Some(dir) = dir.or(out) else {
            return bad("leuko batch merge DIR: the batch folder is missing".into());
        };
        let plan: Plan = match std::fs::read_to_string(dir.join("plan.json"))
            .map_err(|e| e.to_string())
            .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
        {
            Ok(p) => p,
            Err(e) => return bad(format!("{}: no readable plan.json: {e}", dir.display())),
        };
        return match merge::merge(&plan, &dir) {
            Ok(()) => {
                if !quiet {
                    println!("merged {} realizations into {}", plan.len(), dir.display());
                }
                ExitCode::SUCCESS
            }
            Err(e) => bad(format!("{}: {e}", dir.display())),
        };
    }
    if dir.is_some() {
        return bad("leuko batch BATCH.toml takes --out DIR, not a second argument".into());
    }
    let plan = match Plan::load(target) {
        Ok(p) => p,
        Err(e) => return bad(e),
    };
    let ranks = crate::batch::Ranks::init();
    let (i, n) = match (shard.as_deref(), ranks.shard()) {
        (Some(s), None) => match parse_shard(s) {
            Some(x) => x,
            None => return bad(format!("--shard must be i/n with 0 <= i < n, got {s:?}")),
        },
        (Some(_), Some(_)) => return bad("--shard and MPI ranks cannot be combined".into()),
        (None, Some(x)) => x,
        (None, None) => (0, 1),
    };
    let dir = out.unwrap_or_else(|| {
        PathBuf::from("out").join(
            target
                .file_stem()
                .map(|s| s.to_os_string())
                .unwrap_or_else(|| "batch".into()),
        )
    });
    if let Err(e) = run::claim(&plan, &dir) {
        return bad(e);
    }
    let t0 = std::time::Instant::now();
    let indices = run::shard(&plan, i, n);
    let ran = match run::run_indices(&plan, &dir, &indices) {
        Ok(k) => k,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(EXIT_SOLVE_FAILED);
        }
    };
    let secs = t0.elapsed().as_secs_f64();
    if !quiet {
        eprintln!(
            "shard {i}/{n}: {ran} realizations run ({} already done) in {secs:.1} s ({:.1} per minute)",
            indices.len() - ran,
            ran as f64 / secs.max(1e-9) * 60.0
        );
    }
    ranks.barrier();
    // Merge when every realization is done: always without shards, else whichever shard
    // finishes last (with MPI: rank 0, after the barrier).
    if ranks.is_root() {
        match merge::records(&plan, &dir) {
            Ok(_) => {
                if let Err(e) = merge::merge(&plan, &dir) {
                    return bad(e);
                }
                if !quiet {
                    println!(
                        "{} realizations: wrote {}/results.csv, summary.json and charts",
                        plan.len(),
                        dir.display()
                    );
                }
            }
            Err(e) if n > 1 => {
                if !quiet {
                    println!("shard {i}/{n} done; not merged yet: {e}");
                }
            }
            Err(e) => return bad(e),
        }
    }
    ExitCode::SUCCESS
}

struct RunArgs {
    scene: Option<PathBuf>,
    out: Option<PathBuf>,
    log: bool,
    checkpoint_every: Option<String>,
    resume: Option<PathBuf>,
    quiet: bool,
}

/// `leuko run`: exit 0, 2 for bad input (scene, arguments, an unreadable checkpoint), 3 for a
/// run that stopped on a guard, 130 on SIGINT/SIGTERM (after a checkpoint).
fn run(args: RunArgs) -> ExitCode {
    use crate::output::checkpoint::{self, Checkpoint, Every};
    let bad = |msg: String| {
        eprintln!("error: {msg}");
        ExitCode::from(EXIT_BAD_INPUT)
    };
    let mut every = match args.checkpoint_every.as_deref().map(Every::parse) {
        None => None,
        Some(Ok(e)) => Some(e),
        Some(Err(e)) => return bad(e),
    };
    // The scene text and output folder: from the scene file, or from the checkpoint.
    let (label, text, dir, saved) = match &args.resume {
        Some(dir) => {
            let c = match checkpoint::load(&checkpoint::path_in(dir)) {
                Ok(c) => c,
                Err(e) => return bad(format!("cannot resume: {e}")),
            };
            if let Some(path) = &args.scene {
                match std::fs::read_to_string(path) {
                    Ok(t) if t == c.scene_text => {}
                    Ok(_) => {
                        return bad(format!(
                            "cannot resume: {} is not the scene of the checkpoint in {} (which ran {}); give no scene to run the checkpoint's own",
                            path.display(),
                            dir.display(),
                            c.scene_path
                        ))
                    }
                    Err(e) => return bad(format!("{}: cannot read the file: {e}", path.display())),
                }
            }
            every = every.or(c.every);
            (
                c.scene_path.clone(),
                c.scene_text.clone(),
                dir.clone(),
                Some(c),
            )
        }
        None => {
            let Some(path) = &args.scene else {
                return bad("leuko run needs a scene file (or --resume DIR)".into());
            };
            let text = match std::fs::read_to_string(path) {
                Ok(t) => t,
                Err(e) => return bad(format!("{}: cannot read the file: {e}", path.display())),
            };
            let dir = args.out.clone().unwrap_or_else(|| {
                PathBuf::from("out").join(
                    path.file_stem()
                        .map(|s| s.to_os_string())
                        .unwrap_or_else(|| "run".into()),
                )
            });
            (path.display().to_string(), text, dir, None)
        }
    };
    let scene = match Scene::parse(&text) {
        Ok(s) => s,
        Err(e) => return bad(format!("{label}: {e}")),
    };
    let sim = match crate::simulation::Simulation::from_scene(&scene) {
        Ok(s) => s,
        Err(e) => return bad(format!("{label}: {e}")),
    };
    if let Err(e) = std::fs::create_dir_all(&dir) {
        return bad(format!("cannot create {}: {e}", dir.display()));
    }
    let log = args.log && saved.as_ref().is_none_or(|c| c.mcap_counts.is_some());
    let triangles = (0..sim.cells.len()).map(|c| sim.triangles(c)).collect();
    // The run: started, or resumed with its summary so far.
    let mcap_counts = saved.as_ref().and_then(|c| c.mcap_counts.clone());
    let (started, mut summary) = match saved {
        Some(c) => match sim.resume(c.run) {
            Ok(r) => (Ok((r, None)), c.summary),
            Err(e) => return bad(format!("cannot resume from {}: {e}", dir.display())),
        },
        None => (
            sim.start().map(|(r, first)| (r, Some(first))),
            crate::summary::Summary::new(&scene.name, scene.seed),
        ),
    };
    let mut mcap = None;
    if log {
        let path = dir.join("run.mcap");
        let opened = match &started {
            Ok((run, None)) => {
                let (step, time) = run.position();
                crate::output::McapLog::resume(
                    &path,
                    &scene.name,
                    &text,
                    triangles,
                    scene.flow.wall,
                    mcap_counts.as_deref().unwrap_or(&[]),
                    time,
                    step,
                )
            }
            _ => crate::output::McapLog::create(
                &path,
                &scene.name,
                &text,
                triangles,
                scene.flow.wall,
            ),
        };
        match opened {
            Ok(m) => mcap = Some(m),
            Err(e) => return bad(e),
        }
    }
    // SIGINT/SIGTERM: finish the current step, checkpoint, close the summary and the log.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed));
    let mut progress = crate::output::Progress::new(
        scene.time.as_ref().map(|t| t.duration_s).unwrap_or(1.0),
        args.quiet,
    );
    tracing::info!(
        scene = scene.name.as_str(),
        cells = sim.cells.len(),
        mesh_level = sim.level,
        resumed = args.resume.is_some(),
        "run started"
    );
    let t0 = std::time::Instant::now();
    let mut observe = |r: &crate::simulation::StepReport,
                       summary: &mut crate::summary::Summary,
                       mcap: &mut Option<crate::output::McapLog>| {
        use crate::simulation::Observer;
        summary.observe(r);
        if let Some(m) = mcap {
            m.observe(r);
        }
        progress.observe(r);
    };
    let save = |run: &crate::simulation::Run,
                summary: &crate::summary::Summary,
                mcap: &mut Option<crate::output::McapLog>|
     -> Result<(), String> {
        let mcap_counts = match mcap {
            Some(m) => Some(m.flush()?),
            None => None,
        };
        let c = Checkpoint {
            written_by: concat!("leuko ", env!("CARGO_PKG_VERSION")).into(),
            scene_path: label.clone(),
            scene_text: text.clone(),
            mcap_counts,
            every,
            run: run.snapshot().clone(),
            summary: summary.clone(),
        };
        checkpoint::save(&checkpoint::path_in(&dir), &c)
    };
    let mut checkpoint_error = None;
    let result = match started {
        Err(e) => Err(e),
        Ok((mut run, first)) => {
            if let Some(first) = first {
                observe(&first, &mut summary, &mut mcap);
            }
            let mut last = run.position();
            loop {
                if stop.load(std::sync::atomic::Ordering::Relaxed) {
                    if let Err(e) = save(&run, &summary, &mut mcap) {
                        checkpoint_error = Some(e);
                    }
                    break Err(run.interrupted());
                }
                if run.done() {
                    break Ok(());
                }
                match run.step() {
                    Ok(Some(r)) => observe(&r, &mut summary, &mut mcap),
                    Ok(None) => {}
                    Err(e) => break Err(e),
                }
                let now = run.position();
                if every.is_some_and(|e| e.due(now.0, now.1, last)) {
                    if let Err(e) = save(&run, &summary, &mut mcap) {
                        checkpoint_error = Some(e);
                        break Ok(());
                    }
                    last = now;
                }
            }
        }
    };
    progress.finish();
    summary.finish();
    if let Some(mut m) = mcap {
        match &result {
            Ok(_) => m.log(
                summary.final_time_s,
                2,
                &format!("run finished: {} steps", summary.steps),
            ),
            Err(e) => m.log(summary.final_time_s, 4, &format!("run stopped {e}")),
        }
        if let Err(e) = m.finish() {
            eprintln!("error: {e}");
            return ExitCode::from(EXIT_SOLVE_FAILED);
        }
    }
    if let Err(e) = summary.write(&dir) {
        eprintln!(
            "error: cannot write {}: {e}",
            dir.join("summary.json").display()
        );
        return ExitCode::from(EXIT_SOLVE_FAILED);
    }
    if let Some(e) = checkpoint_error {
        eprintln!("error: the checkpoint failed, the run stopped there: {e}");
        return ExitCode::from(EXIT_SOLVE_FAILED);
    }
    match result {
        Ok(_) => {
            tracing::info!(
                seconds = t0.elapsed().as_secs_f64(),
                steps = summary.steps,
                "run finished"
            );
            eprintln!(
                "{label}: {} steps to t = {:.4e} s in {:.1} s; wrote {}",
                summary.steps,
                summary.final_time_s,
                t0.elapsed().as_secs_f64(),
                dir.join("summary.json").display()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            let interrupted = matches!(e, crate::simulation::RunError::Interrupted { .. });
            eprintln!(
                "error: {label}: the run stopped {e}; the summary and log up to there are in {}{}",
                dir.display(),
                if interrupted {
                    format!("; continue with `leuko run --resume {}`", dir.display())
                } else {
                    String::new()
                }
            );
            if interrupted {
                ExitCode::from(EXIT_INTERRUPTED)
            } else {
                ExitCode::from(EXIT_SOLVE_FAILED)
            }
        }
    }
}

/// `leuko bench`: exit 0, 1 if a gross-regression check fails, 3 if a measurement failed.
fn bench(quick: bool, out: Option<PathBuf>, quiet: bool) -> ExitCode {
    let dir = out.unwrap_or_else(crate::bench::default_out);
    let mut say = |line: &str| {
        if !quiet {
            println!("{line}");
        }
    };
    match crate::bench::run(quick, &dir, &mut say) {
        Ok(r) => {
            let mut ok = true;
            for c in &r.checks {
                println!("{c}");
                ok &= c.passed;
            }
            println!("wrote {}/bench.json and charts", dir.display());
            if ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("error: leuko bench: {e}");
            ExitCode::from(EXIT_SOLVE_FAILED)
        }
    }
}

/// `leuko report`: exit 0, or 2 for an unusable file; a truncated file gets its report of what
/// could be read, and exit 2.
fn report(path: &std::path::Path, out: Option<PathBuf>, quiet: bool) -> ExitCode {
    use crate::output::report;
    let dir = out.unwrap_or_else(|| report::default_out_dir(path));
    match report::write(path, &dir) {
        Ok(r) => match r.truncated {
            Some(why) => {
                eprintln!(
                    "error: {}: the file is truncated ({why}); wrote the report of the {} samples \
                     before it to {}",
                    path.display(),
                    r.samples,
                    dir.display()
                );
                ExitCode::from(EXIT_BAD_INPUT)
            }
            None => {
                if !quiet {
                    eprintln!(
                        "{}: {} cells, {} samples; wrote report.json, cells.csv and {} charts (SVG, PNG) to {}",
                        path.display(),
                        r.cells,
                        r.samples,
                        r.files.len().saturating_sub(2) / 2,
                        dir.display()
                    );
                }
                ExitCode::SUCCESS
            }
        },
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(EXIT_BAD_INPUT)
        }
    }
}

fn solve(path: &std::path::Path) -> ExitCode {
    let scene = match Scene::load(path) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    let t0 = std::time::Instant::now();
    // The same pipeline as a run's first step: loads ([forces]), operator (dense or FMM),
    // implicit lubrication. `solve` needs no [time] table.
    let mut scene = scene;
    if scene.time.is_none() {
        scene.time = Some(crate::scene::TimeSpec {
            duration_s: 1.0,
            steps: None,
            dt_max_s: None,
            dt_min_s: None,
            scheme: Default::default(),
            deformation: Default::default(),
            output_interval_s: None,
        });
    }
    let sim = match Simulation::from_scene(&scene) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {}: {e}", path.display());
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    let surfaces = sim.surfaces(&sim.initial);
    let sol = match sim.solve_mobility(&sim.initial, &surfaces) {
        Ok(stage) => stage.solution,
        Err(e) => {
            eprintln!("error: {}: mobility solve failed: {e}", path.display());
            return ExitCode::from(EXIT_SOLVE_FAILED);
        }
    };
    let u = sim.units;
    let out = SolveOut {
        cells: sol
            .motions
            .iter()
            .map(|m| CellOut {
                velocity_um_per_s: m.velocity.map(|v| v * u.velocity_um_per_s()),
                angular_velocity_rad_per_s: m.angular_velocity.map(|w| w / u.time_s),
            })
            .collect(),
        solver: SolverOut {
            iterations: sol.gmres.iterations,
            residual: sol.gmres.residual,
            unknowns: sol.density.len(),
            seconds: t0.elapsed().as_secs_f64(),
        },
    };
    println!(
        "{}",
        serde_json::to_string(&out).expect("plain numbers serialise")
    );
    ExitCode::SUCCESS
}
