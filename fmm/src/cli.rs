//! The `leuko fmm` command: run the FMM (or the direct sum) on `.npy` inputs and print one
//! JSON line, so it can be measured against other libraries on identical inputs.

use crate::fmm::{Fmm, FmmOptions, KernelKind};
use crate::npy;
use std::path::PathBuf;
use std::time::Instant;

/// Near-field precision on the command line ([`crate::NearPrecision`]).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum CliNear {
    /// `f32` pairs at <= 3 digits, `f64` otherwise.
    Auto,
    /// Always `f64`.
    F64,
    /// Always `f32`.
    F32,
}

/// Kernel choice on the command line.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum CliKernel {
    /// `u = sum (I/r + r r^T/r^3) f / (8 pi)`.
    Stokeslet,
    /// `u_i = sum -(3/(4 pi)) r_i r_j r_k / r^5 q_j n_k` (needs --normals).
    Stresslet,
    /// `u = sum q / (4 pi r)`.
    Laplace,
    /// Traction of the Stokeslet at the targets (adjoint double layer),
    /// `t_i = sum -(3/(4 pi)) r_i (r.f)(r.n) / r^5` with `n` the target normal (needs
    /// --target-normals; with --wall, Blake's stress).
    Traction,
}

/// Arguments of `leuko fmm`.
#[derive(clap::Args, Clone, Debug)]
pub struct FmmArgs {
    /// Kernel to sum.
    #[arg(long, value_enum)]
    pub kernel: CliKernel,
    /// No-slip wall at z = 0 (Blake image system); every point must have z > 0.
    #[arg(long)]
    pub wall: bool,
    /// Source points, float64 .npy of shape (n, 3).
    #[arg(long)]
    pub sources: PathBuf,
    /// Strengths: (n, 3) Stokeslet forces / double-layer densities, or (n,) Laplace charges.
    #[arg(long)]
    pub strengths: PathBuf,
    /// Source normals (n, 3), required by the stresslet.
    #[arg(long)]
    pub normals: Option<PathBuf>,
    /// Target points (m, 3); default: the sources (self pair skipped).
    #[arg(long)]
    pub targets: Option<PathBuf>,
    /// Target normals (m, 3), required by the traction kernel (default targets: one per source).
    #[arg(long)]
    pub target_normals: Option<PathBuf>,
    /// Requested relative accuracy 10^-digits (1..=12).
    #[arg(long, default_value_t = 6)]
    pub digits: u32,
    /// Output velocities (m, 3) or potentials (m,), float64 .npy.
    #[arg(long)]
    pub out: PathBuf,
    /// Direct O(N M) sum instead of the FMM.
    #[arg(long)]
    pub direct: bool,
    /// Override the surface order (points per edge) chosen from --digits.
    #[arg(long)]
    pub order: Option<usize>,
    /// Override the maximum number of points per leaf.
    #[arg(long)]
    pub max_leaf: Option<usize>,
    /// Check the order on these points (`CheckedFmm`): start below the table and climb while
    /// 256 sampled targets differ from the direct sum by more than half of 10^-digits; the
    /// check's time is in evaluate_seconds and the order used is printed.
    #[arg(long, conflicts_with_all = ["order", "direct"])]
    pub check_order: bool,
    /// Precision of the near field's pairs (P2P).
    #[arg(long, value_enum, default_value_t = CliNear::Auto)]
    pub near: CliNear,
}

fn points(a: npy::Array, what: &str, path: &std::path::Path) -> Result<Vec<[f64; 3]>, String> {
    if a.shape.len() != 2 || a.shape[1] != 3 {
        return Err(format!(
            "{}: {what} must have shape (n, 3), got {:?}",
            path.display(),
            a.shape
        ));
    }
    Ok(a.data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Run the command; `Ok` is the JSON line to print, `Err` a message naming the file/problem.
pub fn run(args: &FmmArgs) -> Result<String, String> {
    let kind = match args.kernel {
        CliKernel::Stokeslet => KernelKind::Stokeslet,
        CliKernel::Stresslet => KernelKind::Stresslet,
        CliKernel::Laplace => KernelKind::Laplace,
        CliKernel::Traction => KernelKind::StokesletTraction,
    };
    if args.wall && kind == KernelKind::Laplace {
        return Err("--wall is not available for the Laplace kernel".into());
    }
    if !(1..=12).contains(&args.digits) {
        return Err(format!("--digits must be in 1..=12, got {}", args.digits));
    }
    let sources = points(npy::read(&args.sources)?, "sources", &args.sources)?;
    let n = sources.len();
    let st = npy::read(&args.strengths)?;
    let ok_shape = match kind {
        KernelKind::Laplace => st.shape == vec![n] || st.shape == vec![n, 1],
        _ => st.shape == vec![n, 3],
    };
    if !ok_shape {
        let want = if kind == KernelKind::Laplace {
            format!("({n},)")
        } else {
            format!("({n}, 3)")
        };
        return Err(format!(
            "{}: strengths must have shape {want} to match {n} sources, got {:?}",
            args.strengths.display(),
            st.shape
        ));
    }
    if let Some(i) = st.data.iter().position(|v| !v.is_finite()) {
        return Err(format!(
            "{}: strengths entry {i} is not finite",
            args.strengths.display()
        ));
    }
    let normals = match (&args.normals, kind) {
        (Some(p), KernelKind::Stresslet) => {
            let nn = points(npy::read(p)?, "normals", p)?;
            if nn.len() != n {
                return Err(format!(
                    "{}: {} normals for {n} sources",
                    p.display(),
                    nn.len()
                ));
            }
            Some(nn)
        }
        (None, KernelKind::Stresslet) => {
            return Err("--kernel stresslet needs --normals N.npy".into())
        }
        _ => None,
    };
    let targets = match &args.targets {
        Some(p) => Some(points(npy::read(p)?, "targets", p)?),
        None => None,
    };
    let check = |pts: &[[f64; 3]], path: &std::path::Path| -> Result<(), String> {
        for (i, q) in pts.iter().enumerate() {
            if !q.iter().all(|v| v.is_finite()) {
                return Err(format!("{}: row {i} is not finite", path.display()));
            }
            if args.wall && q[2] <= 0.0 {
                return Err(format!(
                    "{}: row {i} has z = {} <= 0, but with --wall every point must be above the wall (z > 0)",
                    path.display(),
                    q[2]
                ));
            }
        }
        Ok(())
    };
    check(&sources, &args.sources)?;
    if let (Some(t), Some(p)) = (&targets, &args.targets) {
        check(t, p)?;
    }
    let m = targets.as_ref().map_or(n, |t| t.len());
    let target_normals = match (&args.target_normals, kind.needs_target_normals()) {
        (Some(p), true) => {
            let nn = points(npy::read(p)?, "target normals", p)?;
            if nn.len() != m {
                return Err(format!(
                    "{}: {} target normals for {m} targets",
                    p.display(),
                    nn.len()
                ));
            }
            if let Some(i) = nn.iter().position(|q| !q.iter().all(|v| v.is_finite())) {
                return Err(format!("{}: row {i} is not finite", p.display()));
            }
            Some(nn)
        }
        (None, true) => {
            return Err(format!(
                "--kernel {} needs --target-normals N.npy",
                kind.name()
            ))
        }
        _ => None,
    };
    let mut checked_order = None;
    let (u, setup, eval) = if args.direct {
        let t0 = Instant::now();
        let u = crate::direct::direct_with_target_normals(
            kind,
            args.wall,
            &sources,
            normals.as_deref(),
            targets.as_deref(),
            target_normals.as_deref(),
            &st.data,
        );
        (u, 0.0, t0.elapsed().as_secs_f64())
    } else {
        let opts = FmmOptions {
            digits: args.digits,
            order: args.order,
            max_leaf: args.max_leaf,
            wall: args.wall,
            near: match args.near {
                CliNear::Auto => crate::NearPrecision::Auto,
                CliNear::F64 => crate::NearPrecision::Double,
                CliNear::F32 => crate::NearPrecision::Single,
            },
        };
        if args.check_order {
            let t0 = Instant::now();
            let f = crate::CheckedFmm::new(
                kind,
                &sources,
                normals.as_deref(),
                targets.as_deref(),
                target_normals.as_deref(),
                &opts,
            )
            .map_err(|e| e.to_string())?;
            let setup = t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let u = f.evaluate(&st.data);
            checked_order = Some(f.order());
            (u, setup, t0.elapsed().as_secs_f64())
        } else {
            let t0 = Instant::now();
            let f = Fmm::build(
                kind,
                &sources,
                normals.as_deref(),
                targets.as_deref(),
                target_normals.as_deref(),
                &opts,
            )
            .map_err(|e| e.to_string())?;
            let setup = t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let u = f.evaluate(&st.data);
            (u, setup, t0.elapsed().as_secs_f64())
        }
    };
    let shape = if kind == KernelKind::Laplace {
        vec![m]
    } else {
        vec![m, 3]
    };
    npy::write(&args.out, &shape, &u)?;
    let j = serde_json::json!({
        "kernel": match args.kernel { CliKernel::Stokeslet => "stokeslet", CliKernel::Stresslet => "stresslet", CliKernel::Laplace => "laplace", CliKernel::Traction => "traction" },
        "wall": args.wall,
        "direct": args.direct,
        "n_sources": n,
        "n_targets": m,
        "digits": args.digits,
        "setup_seconds": setup,
        "evaluate_seconds": eval,
        "threads": rayon::current_num_threads(),
        "peak_rss_mb": crate::memory::peak_resident_bytes().map(|b| b as f64 / 1e6),
        "order": checked_order,
    });
    Ok(j.to_string())
}
