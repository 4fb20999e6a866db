//! Restarted GMRES (Saad & Schultz 1986) on a matrix-free [`LinearOperator`].
//!
//! Modified Gram-Schmidt with one re-orthogonalisation pass (the second pass keeps the basis
//! orthogonal to machine precision when the Krylov space becomes nearly dependent, as it does
//! for near-contact geometries), Givens rotations for the small least-squares problem.

use crate::bie::LinearOperator;

#[derive(Clone, Copy, Debug)]
pub struct GmresOptions {
    /// Stop when `||b - A x|| <= tolerance * ||b||`.
    pub tolerance: f64,
    /// Krylov vectors kept between restarts.
    pub restart: usize,
    /// Total matrix-vector products allowed.
    pub max_iterations: usize,
}

impl Default for GmresOptions {
    fn default() -> Self {
        GmresOptions {
            tolerance: 1e-8,
            restart: 100,
            max_iterations: 1000,
        }
    }
}

#[derive(Clone, Debug)]
pub struct GmresOutcome {
    pub iterations: usize,
    /// Final relative residual `||b - A x|| / ||b||` (recomputed, not the recurrence's).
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
        while k < m && iterations < opts.max_iterations {
            a.apply(&v[k], &mut w);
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
    }
}
