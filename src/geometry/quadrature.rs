//! Gauss-Legendre rules on [-1, 1] and their tensor products on the reference square.

/// Nodes and weights of the `n`-point Gauss-Legendre rule on [-1, 1] (Newton on P_n, exact to
/// machine precision for the small `n` used here; Golub-Welsch is not needed).
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    assert!(n >= 1, "a Gauss rule needs at least one point");
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    for i in 0..n.div_ceil(2) {
        let mut z = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut dp = 0.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, z);
            for k in 2..=n {
                let p2 = ((2 * k - 1) as f64 * z * p1 - (k - 1) as f64 * p0) / k as f64;
                p0 = p1;
                p1 = p2;
            }
            // p1 = P_n(z), p0 = P_{n-1}(z).
            dp = n as f64 * (z * p1 - p0) / (z * z - 1.0);
            let dz = p1 / dp;
            z -= dz;
            if dz.abs() < 1e-16 {
                break;
            }
        }
        x[i] = -z;
        x[n - 1 - i] = z;
        w[i] = 2.0 / ((1.0 - z * z) * dp * dp);
        w[n - 1 - i] = w[i];
    }
    if n % 2 == 1 {
        x[n / 2] = 0.0;
    }
    (x, w)
}

/// A tensor-product Gauss rule on the reference square [-1, 1]^2.
#[derive(Clone, Debug)]
pub struct GaussRule {
    /// `(xi, eta)` of each point.
    pub points: Vec<[f64; 2]>,
    /// Weights, summing to 4.
    pub weights: Vec<f64>,
}

impl GaussRule {
    /// `n x n` points.
    pub fn square(n: usize) -> Self {
        let (x, w) = gauss_legendre(n);
        let mut points = Vec::with_capacity(n * n);
        let mut weights = Vec::with_capacity(n * n);
        for b in 0..n {
            for a in 0..n {
                points.push([x[a], x[b]]);
                weights.push(w[a] * w[b]);
            }
        }
        GaussRule { points, weights }
    }
}
