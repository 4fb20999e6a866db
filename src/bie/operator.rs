//! Linear operators for matrix-free Krylov solvers.

use rayon::prelude::*;

/// A square linear operator `y = A x`. The solvers only ever call [`LinearOperator::apply`],
/// so a dense matrix, an FMM or a sum of parts can stand behind it.
pub trait LinearOperator: Sync {
    fn dim(&self) -> usize;
    /// `y = A x` (overwrites `y`).
    fn apply(&self, x: &[f64], y: &mut [f64]);
    /// `y = A x` with a relative error up to `accuracy` allowed (`|dy| <= accuracy |A| |x|`
    /// roughly), for inexact Krylov solves, whose late products need less accuracy than the
    /// first ones (Bouras & Fraysse 2005; Simoncini & Szyld 2003). An operator that can trade
    /// accuracy for time (the FMM) does; the default is [`LinearOperator::apply`].
    fn apply_within(&self, x: &[f64], y: &mut [f64], accuracy: f64) {
        let _ = accuracy;
        self.apply(x, y)
    }
}

/// The explicit matrix of an operator, column by column (`n` products): for direct solves
/// and checks on small systems.
pub fn to_matrix(op: &dyn LinearOperator) -> faer::Mat<f64> {
    let n = op.dim();
    let mut a = faer::Mat::<f64>::zeros(n, n);
    let mut e = vec![0.0; n];
    let mut col = vec![0.0; n];
    for j in 0..n {
        e[j] = 1.0;
        op.apply(&e, &mut col);
        e[j] = 0.0;
        for (i, v) in col.iter().enumerate() {
            a[(i, j)] = *v;
        }
    }
    a
}

/// A dense row-major matrix. The product is parallel over rows with a fixed-order dot product
/// per row, so it is bitwise independent of the number of threads.
#[derive(Clone, Debug)]
pub struct DenseOperator {
    pub n: usize,
    /// Row-major `n x n` entries.
    pub a: Vec<f64>,
}

impl DenseOperator {
    pub fn zeros(n: usize) -> Self {
        DenseOperator {
            n,
            a: vec![0.0; n * n],
        }
    }
}

/// `R M R^T x` for a row-major `m x m` matrix `M` of 3-vector blocks given in a body frame,
/// `R` the body-to-world rotation (row-major) and `x` in the world: each 3-vector of `x` is
/// turned into the body frame, multiplied, and the result turned back. The cells' own blocks
/// and their preconditioner are kept in the body frame and applied this way.
pub fn apply_turned(matrix: &[f64], frame: &[[f64; 3]; 3], x: &[f64]) -> Vec<f64> {
    let m = x.len();
    let r = frame;
    let z: Vec<f64> = x
        .chunks(3)
        .flat_map(|v| {
            std::array::from_fn::<f64, 3, _>(|i| r[0][i] * v[0] + r[1][i] * v[1] + r[2][i] * v[2])
        })
        .collect();
    let w: Vec<f64> = (0..m)
        .map(|i| dot(&matrix[i * m..(i + 1) * m], &z))
        .collect();
    w.chunks(3)
        .flat_map(|v| {
            std::array::from_fn::<f64, 3, _>(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
        })
        .collect()
}

/// Fixed-order dot product (four accumulators, so it vectorises).
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Four independent accumulators so the loop vectorises; order is fixed.
    let mut s = [0.0; 4];
    let (ca, ra) = a.split_at(a.len() - a.len() % 4);
    let (cb, rb) = b.split_at(ca.len());
    for (x, y) in ca.chunks_exact(4).zip(cb.chunks_exact(4)) {
        for k in 0..4 {
            s[k] += x[k] * y[k];
        }
    }
    let mut t = (s[0] + s[1]) + (s[2] + s[3]);
    for (x, y) in ra.iter().zip(rb) {
        t += x * y;
    }
    t
}

impl LinearOperator for DenseOperator {
    fn dim(&self) -> usize {
        self.n
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut()
            .zip(self.a.par_chunks(self.n))
            .for_each(|(yi, row)| *yi = dot(row, x));
    }
}
