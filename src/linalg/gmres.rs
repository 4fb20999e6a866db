//! Restarted GMRES (Saad & Schultz 1986) on a matrix-free [`LinearOperator`].
//!
//! Modified Gram-Schmidt with one re-orthogonalisation pass (the second pass keeps the basis
//! orthogonal to machine precision when the Krylov space becomes nearly dependent, as it does
//! for near-contact geometries), Givens rotations for the small least-squares problem.
//!
//! With exact products the recurrence's residual is the true one to rounding (the basis is
//! orthogonal to machine precision), so a cycle that converges on it returns without another
//! product (PETSc does the same). With relaxed products ([`GmresOptions::relax`]) the true
//! residual is recomputed exactly before returning, and the solve restarts if it is too large.

use crate::bie::LinearOperator;

#[derive(Clone, Copy, Debug)]
pub struct GmresOptions {
    /// Stop when `||b - A x|| <= tolerance * ||b||`.
    pub tolerance: f64,
    /// Krylov vectors kept between restarts.
    pub restart: usize,
    /// Total matrix-vector products allowed.
    pub max_iterations: usize,
    /// Inexact GMRES: the Arnoldi product of an iteration whose residual is `r` need only be
    /// accurate to `tolerance |b| / |r|` (capped at [`MAX_RELAXED_ACCURACY`]; Bouras & Fraysse
    /// 2005), asked of the operator through [`LinearOperator::apply_within`]. Residual
    /// recomputations at a (re)start stay exact.
    pub relax: bool,
}

/// The loosest accuracy a relaxed product is asked for.
pub const MAX_RELAXED_ACCURACY: f64 = 1e-2;

impl Default for GmresOptions {
    fn default() -> Self {
        GmresOptions {
            tolerance: 1e-8,
            restart: 100,
            max_iterations: 1000,
            relax: false,
        }
    }
}

#[derive(Clone, Debug)]
pub struct GmresOutcome {
    pub iterations: usize,
    /// Final relative residual `||b - A x|| / ||b||`: the recurrence's when the products were
    /// exact, recomputed when they were relaxed (see the module docs).
    pub residual: f64,
    pub converged: bool,
}

/// Why a solve failed.
#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    #[error("GMRES did not converge: relative residual {residual:.3e} after {iterations} iterations (tolerance {tolerance:.1e})")]
    NotConverged {
        iterations: usize,
        residual: f64,
        tolerance: f64,
    },
    #[error("the solve produced a non-finite value (NaN or Inf)")]
    NonFinite,
}

impl GmresOutcome {
    /// `Err` unless the solve converged to `tolerance` with finite values in `x`.
    pub fn check(&self, x: &[f64], tolerance: f64) -> Result<(), SolveError> {
        if !self.residual.is_finite() || x.iter().any(|v| !v.is_finite()) {
            return Err(SolveError::NonFinite);
        }
        if !self.converged {
            return Err(SolveError::NotConverged {
                iterations: self.iterations,
                residual: self.residual,
                tolerance,
            });
        }
        Ok(())
    }
}

pub(super) fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solve `A x = b` starting from the given `x`. Returns the outcome; `x` holds the iterate.
pub fn gmres(
    a: &impl LinearOperator,
    b: &[f64],
    x: &mut [f64],
    opts: GmresOptions,
) -> GmresOutcome {
    let n = a.dim();
    assert_eq!(b.len(), n);
    assert_eq!(x.len(), n);
    let bnorm = norm(b);
    if bnorm == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return GmresOutcome {
            iterations: 0,
            residual: 0.0,
            converged: true,
        };
    }
    let m = opts.restart.max(1);
    let mut iterations = 0;
    let mut r = vec![0.0; n];
    let mut w = vec![0.0; n];
    // From a zero start the residual is `b`: no product needed.
    let mut from_zero = x.iter().all(|v| *v == 0.0);
    loop {
        if from_zero {
            r.copy_from_slice(b);
            from_zero = false;
        } else {
            a.apply(x, &mut r);
            for (ri, bi) in r.iter_mut().zip(b) {
                *ri = bi - *ri;
            }
        }
        let beta = norm(&r);
        if beta <= opts.tolerance * bnorm || iterations >= opts.max_iterations || !beta.is_finite()
        {
            return GmresOutcome {
                iterations,
                residual: beta / bnorm,
                converged: beta <= opts.tolerance * bnorm,
            };
        }
        let mut v: Vec<Vec<f64>> = vec![r.iter().map(|x| x / beta).collect()];
        let mut h = vec![vec![0.0; m]; m + 1];
        let (mut cs, mut sn) = (vec![0.0; m], vec![0.0; m]);
        let mut g = vec![0.0; m + 1];
        g[0] = beta;
        let mut k = 0;
        let mut estimate_converged = false;
        while k < m && iterations < opts.max_iterations {
            if opts.relax {
                let accuracy = (opts.tolerance * bnorm / g[k].abs()).min(MAX_RELAXED_ACCURACY);
                a.apply_within(&v[k], &mut w, accuracy);
            } else {
                a.apply(&v[k], &mut w);
            }
            iterations += 1;
            for _pass in 0..2 {
                for (j, vj) in v.iter().enumerate() {
                    let c = dot(&w, vj);
                    h[j][k] += c;
                    w.iter_mut().zip(vj).for_each(|(wi, vi)| *wi -= c * vi);
                }
            }
            let hn = norm(&w);
            h[k + 1][k] = hn;
            for j in 0..k {
                let t = cs[j] * h[j][k] + sn[j] * h[j + 1][k];
                h[j + 1][k] = -sn[j] * h[j][k] + cs[j] * h[j + 1][k];
                h[j][k] = t;
            }
            let d = (h[k][k] * h[k][k] + h[k + 1][k] * h[k + 1][k]).sqrt();
            (cs[k], sn[k]) = if d == 0.0 {
                (1.0, 0.0)
            } else {
                (h[k][k] / d, h[k + 1][k] / d)
            };
            h[k][k] = d;
            h[k + 1][k] = 0.0;
            g[k + 1] = -sn[k] * g[k];
            g[k] *= cs[k];
            k += 1;
            if g[k].abs() <= opts.tolerance * bnorm || hn == 0.0 {
                estimate_converged = g[k].abs() <= opts.tolerance * bnorm;
                break;
            }
            v.push(w.iter().map(|x| x / hn).collect());
        }
        // Back substitution for the k coefficients, then x += V y.
        let mut y = vec![0.0; k];
        for i in (0..k).rev() {
            let s: f64 = (i + 1..k).map(|j| h[i][j] * y[j]).sum();
            y[i] = (g[i] - s) / h[i][i];
        }
        for (yi, vi) in y.iter().zip(&v) {
            x.iter_mut().zip(vi).for_each(|(xj, vj)| *xj += yi * vj);
        }
        if estimate_converged && !opts.relax {
            return GmresOutcome {
                iterations,
                residual: g[k].abs() / bnorm,
                converged: true,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// `I + 0.5 R / sqrt(n)` (well conditioned, non-symmetric); each product may be perturbed
    /// by a relative error of `accuracy`, as an FMM would, and is counted.
    struct Test {
        n: usize,
        a: Vec<f64>,
        products: AtomicUsize,
        worst_accuracy: std::sync::Mutex<f64>,
    }

    impl Test {
        fn new(n: usize) -> Test {
            let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(7);
            let s = 0.5 / (n as f64).sqrt();
            let a = (0..n * n)
                .map(|k| s * rng.random_range(-1.0..1.0) + if k % (n + 1) == 0 { 1.0 } else { 0.0 })
                .collect();
            Test {
                n,
                a,
                products: AtomicUsize::new(0),
                worst_accuracy: std::sync::Mutex::new(0.0),
            }
        }
        fn exact(&self, x: &[f64]) -> Vec<f64> {
            (0..self.n)
                .map(|i| dot(&self.a[i * self.n..(i + 1) * self.n], x))
                .collect()
        }
        fn residual(&self, b: &[f64], x: &[f64]) -> f64 {
            let ax = self.exact(x);
            let r: Vec<f64> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
            norm(&r) / norm(b)
        }
    }

    impl LinearOperator for Test {
        fn dim(&self) -> usize {
            self.n
        }
        fn apply(&self, x: &[f64], y: &mut [f64]) {
            self.apply_within(x, y, 0.0)
        }
        fn apply_within(&self, x: &[f64], y: &mut [f64], accuracy: f64) {
            self.products.fetch_add(1, Ordering::Relaxed);
            let mut w = self.worst_accuracy.lock().unwrap();
            *w = w.max(accuracy);
            let ax = self.exact(x);
            // A deterministic perturbation of relative size `accuracy`.
            let an = norm(&ax);
            let k = (self.n as f64).sqrt();
            for (i, (yi, v)) in y.iter_mut().zip(&ax).enumerate() {
                let sign = if (i * 7919) % 3 == 0 { 1.0 } else { -1.0 };
                *yi = v + accuracy * an * sign / k;
            }
        }
    }

    fn rhs(n: usize) -> Vec<f64> {
        (0..n).map(|i| (0.37 * i as f64).sin() + 0.1).collect()
    }

    /// Exact products: the returned residual is the recurrence's, which is the true residual
    /// to rounding, and no product beyond the Arnoldi ones is spent.
    #[test]
    fn exact_products_return_the_true_residual_without_an_extra_product() {
        let op = Test::new(200);
        let b = rhs(200);
        let mut x = vec![0.0; 200];
        let opts = GmresOptions {
            tolerance: 1e-10,
            ..GmresOptions::default()
        };
        let out = gmres(&op, &b, &mut x, opts);
        assert!(out.converged);
        let true_res = op.residual(&b, &x);
        assert!(true_res <= 1e-10, "{true_res:e}");
        assert!(
            (true_res - out.residual).abs() <= 1e-3 * true_res,
            "{true_res:e} vs {:e}",
            out.residual
        );
        assert_eq!(op.products.load(Ordering::Relaxed), out.iterations);
    }

    /// Relaxed products of the accuracy GMRES asks for still give a true residual within the
    /// tolerance (it is recomputed exactly before returning), and the late products were
    /// asked for much less accuracy than the tolerance.
    #[test]
    fn relaxed_products_keep_the_true_residual_within_the_tolerance() {
        for tol in [1e-4, 1e-8] {
            let op = Test::new(200);
            let b = rhs(200);
            let mut x = vec![0.0; 200];
            let opts = GmresOptions {
                tolerance: tol,
                relax: true,
                ..GmresOptions::default()
            };
            let out = gmres(&op, &b, &mut x, opts);
            assert!(out.converged);
            let true_res = op.residual(&b, &x);
            assert!(
                true_res <= tol,
                "tolerance {tol:e}: true residual {true_res:e}"
            );
            assert!((true_res - out.residual).abs() <= 1e-6 * tol);
            let worst = *op.worst_accuracy.lock().unwrap();
            assert!(
                worst >= 100.0 * tol || worst == MAX_RELAXED_ACCURACY,
                "{worst:e}"
            );
        }
    }
}
