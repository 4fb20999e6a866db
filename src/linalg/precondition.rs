//! Right preconditioning for GMRES: a block-diagonal approximate inverse with one block per
//! cell, each the inverse of an isolated reference cell's own operator.
//!
//! The completed double layer and its adjoint are scale invariant (dimensionless kernels and
//! projections), so one unit sphere of the scene's mesh level serves every cell, whatever its
//! radius: its own-cell operator (free space, uniform mesh) is inverted once per run. Elastic
//! cells are the reference mesh rotated into the world, so their block is `R M^-1 R^T` applied
//! per element vector; rigid cells keep the identity frame. With right preconditioning GMRES
//! still minimises the true residual `b - A x`, so the tolerance means what it did.
//!
//! The reference blocks miss the coupling of near-touching cells, which is strong: groups of
//! close cells get their coupled operator factored instead ([`GroupInverse`], chosen by
//! `simulation::PAIR_GAP` and `MAX_GROUP`), so `M^-1` is block-diagonal over cells and
//! groups.

use super::gmres::norm;
use super::{gmres, GmresOptions, GmresOutcome};
use crate::bie::LinearOperator;
use faer::linalg::solvers::Solve;
use rayon::prelude::*;

/// The inverse of one reference cell's operator, row-major (`m x m`, `m = 3 elements`).
#[derive(Clone, Debug)]
pub struct BlockInverse {
    pub m: usize,
    inv: Vec<f64>,
}

impl BlockInverse {
    /// Invert a reference cell's explicit operator matrix (dense LU, once per run).
    pub fn new(matrix: &faer::Mat<f64>) -> BlockInverse {
        let m = matrix.nrows();
        let inv = matrix
            .partial_piv_lu()
            .solve(faer::Mat::<f64>::identity(m, m));
        let mut rows = vec![0.0; m * m];
        for i in 0..m {
            for j in 0..m {
                rows[i * m + j] = inv[(i, j)];
            }
        }
        BlockInverse { m, inv: rows }
    }
}

/// `M^-1`: the reference inverse on every cell, in each cell's frame (body to world rotation,
/// row-major; identity for rigid cells).
pub struct BlockPreconditioner<'a> {
    pub block: &'a BlockInverse,
    pub frames: &'a [[[f64; 3]; 3]],
}

impl LinearOperator for BlockPreconditioner<'_> {
    fn dim(&self) -> usize {
        self.block.m * self.frames.len()
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        let m = self.block.m;
        y.par_chunks_mut(m)
            .zip(x.par_chunks(m))
            .zip(self.frames)
            .for_each(|((yc, xc), r)| {
                yc.copy_from_slice(&crate::bie::operator::apply_turned(&self.block.inv, r, xc));
            });
    }
}

/// The exact inverse on a group of cells (close cells' coupled operator, LU-factored): the
/// group's unknowns are replaced by `A_g^-1 x_g`. Cloning shares the factors.
#[derive(Clone)]
pub struct GroupInverse {
    /// The group's index ranges in the unknowns, in the order of the matrix's rows.
    pub ranges: Vec<std::ops::Range<usize>>,
    lu: std::sync::Arc<faer::linalg::solvers::PartialPivLu<f64>>,
}

impl GroupInverse {
    /// Factor the group's matrix (rows and columns in the order of `ranges`).
    pub fn new(ranges: Vec<std::ops::Range<usize>>, matrix: &faer::Mat<f64>) -> GroupInverse {
        debug_assert_eq!(
            ranges.iter().map(|r| r.len()).sum::<usize>(),
            matrix.nrows()
        );
        GroupInverse {
            ranges,
            lu: std::sync::Arc::new(matrix.partial_piv_lu()),
        }
    }

    /// Whether the two hold the same factors (one was cloned from the other).
    pub fn shares_factors(&self, other: &GroupInverse) -> bool {
        std::sync::Arc::ptr_eq(&self.lu, &other.lu)
    }

    fn apply(&self, x: &[f64]) -> Vec<f64> {
        let xg: Vec<f64> = self
            .ranges
            .iter()
            .flat_map(|r| &x[r.clone()])
            .copied()
            .collect();
        let b = faer::Mat::<f64>::from_fn(xg.len(), 1, |i, _| xg[i]);
        let z = self.lu.solve(&b);
        (0..xg.len()).map(|i| z[(i, 0)]).collect()
    }
}

/// [`BlockPreconditioner`] with [`GroupInverse`]s over some of the cells.
pub struct GroupedPreconditioner<'a> {
    pub base: BlockPreconditioner<'a>,
    pub groups: &'a [GroupInverse],
}

impl LinearOperator for GroupedPreconditioner<'_> {
    fn dim(&self) -> usize {
        self.base.dim()
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.base.apply(x, y);
        let ys: Vec<Vec<f64>> = self.groups.par_iter().map(|g| g.apply(x)).collect();
        for (g, yg) in self.groups.iter().zip(ys) {
            let mut k = 0;
            for r in &g.ranges {
                y[r.clone()].copy_from_slice(&yg[k..k + r.len()]);
                k += r.len();
            }
        }
    }
}

/// `A M^-1`.
struct RightPreconditioned<'a> {
    op: &'a dyn LinearOperator,
    pre: &'a dyn LinearOperator,
}

impl LinearOperator for RightPreconditioned<'_> {
    fn dim(&self) -> usize {
        self.op.dim()
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.apply_within(x, y, 0.0)
    }
    fn apply_within(&self, x: &[f64], y: &mut [f64], accuracy: f64) {
        let mut t = vec![0.0; x.len()];
        self.pre.apply(x, &mut t);
        self.op.apply_within(&t, y, accuracy);
    }
}

struct Plain<'a>(&'a dyn LinearOperator);

impl LinearOperator for Plain<'_> {
    fn dim(&self) -> usize {
        self.0.dim()
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.0.apply(x, y)
    }
    fn apply_within(&self, x: &[f64], y: &mut [f64], accuracy: f64) {
        self.0.apply_within(x, y, accuracy)
    }
}

/// The starting iterate of a solve of dimension `n`: the guess if it has that length, else
/// zero.
pub fn initial_guess(guess: Option<&[f64]>, n: usize) -> Vec<f64> {
    match guess {
        Some(g) if g.len() == n => g.to_vec(),
        _ => vec![0.0; n],
    }
}

/// GMRES on `A x = b`, right-preconditioned by `pre` (an approximate inverse) if given,
/// starting from the given `x` (a previous step's solution saves iterations; zero costs none).
///
/// With `pre`, a non-zero start solves for the correction: `A M z = b - A x0`, to the
/// tolerance scaled by `|b| / |b - A x0|`, then `x = x0 + M z`.
pub fn gmres_preconditioned(
    op: &dyn LinearOperator,
    pre: Option<&dyn LinearOperator>,
    b: &[f64],
    x: &mut [f64],
    opts: GmresOptions,
) -> GmresOutcome {
    let out = solve_from(op, pre, b, x, opts);
    // The products a solve took (with the guess's residual): what a better guess or
    // preconditioner saves.
    tracing::debug!(
        n = x.len(),
        iterations = out.iterations,
        residual = out.residual,
        "gmres done"
    );
    out
}

fn solve_from(
    op: &dyn LinearOperator,
    pre: Option<&dyn LinearOperator>,
    b: &[f64],
    x: &mut [f64],
    opts: GmresOptions,
) -> GmresOutcome {
    match pre {
        None => gmres(&Plain(op), b, x, opts),
        Some(pre) => {
            let a = RightPreconditioned { op, pre };
            let mut z = vec![0.0; x.len()];
            if x.iter().all(|v| *v == 0.0) {
                let out = gmres(&a, b, &mut z, opts);
                pre.apply(&z, x);
                return out;
            }
            let bn = norm(b);
            if bn == 0.0 {
                x.iter_mut().for_each(|v| *v = 0.0);
                return GmresOutcome {
                    iterations: 0,
                    residual: 0.0,
                    converged: true,
                };
            }
            let mut r = vec![0.0; x.len()];
            op.apply(x, &mut r);
            r.iter_mut().zip(b).for_each(|(ri, bi)| *ri = bi - *ri);
            // Already converged, the inner solve returns at once (its tolerance is then >= 1).
            let rn = norm(&r);
            // How good the guess was: the iterations it leaves.
            tracing::debug!(n = x.len(), guess_residual = rn / bn, "gmres from a guess");
            let inner = GmresOptions {
                tolerance: opts.tolerance * bn / rn,
                max_iterations: opts.max_iterations.saturating_sub(1),
                ..opts
            };
            let out = gmres(&a, &r, &mut z, inner);
            let mut dx = vec![0.0; x.len()];
            pre.apply(&z, &mut dx);
            x.iter_mut().zip(&dx).for_each(|(xi, d)| *xi += d);
            GmresOutcome {
                iterations: out.iterations + 1,
                residual: out.residual * rn / bn,
                converged: out.converged,
            }
        }
    }
}
