//! Colloidal (electrostatic) repulsion, seed eq. 13 (King & Hammer 2001a):
//!
//! ```text
//! F(eps) = F0 exp(-tau eps) / (1 - exp(-tau eps))
//! ```
//!
//! with `eps` the surface-to-surface separation, directed along the line of centres (cells)
//! or the wall normal. It diverges like `F0 / (tau eps)` at contact, so surfaces never touch,
//! and is below `1e-10 F0` beyond `24 / tau`.

/// `F0` (force) and `tau` (1/length), nondimensional.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Repulsion {
    pub f0: f64,
    pub tau: f64,
}

impl Repulsion {
    /// Eq. 13 at separation `eps` (a non-positive separation is clamped to `1e-3 / tau`, so an
    /// overlapping trial state gives a large finite push rather than infinity).
    pub fn force(&self, eps: f64) -> f64 {
        let x = (self.tau * eps).max(1e-3);
        let e = (-x).exp();
        self.f0 * e / (-(-x).exp_m1())
    }
    /// `|dF/d eps|`, the stiffness the explicit step must resolve:
    /// `F0 tau e^x / (e^x - 1)^2` with `x = tau eps`.
    pub fn stiffness(&self, eps: f64) -> f64 {
        let x = (self.tau * eps).max(1e-3);
        let em = x.exp_m1();
        self.f0 * self.tau * (em + 1.0) / (em * em)
    }
    /// Separation beyond which the force is below `1e-10 F0` and is skipped.
    pub fn range(&self) -> f64 {
        24.0 / self.tau
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_of_eq_13() {
        let r = Repulsion { f0: 2.0, tau: 10.0 };
        // Near contact F ~ F0 / (tau eps) (1 - tau eps / 2); far away F ~ F0 exp(-tau eps).
        let eps = 1e-4;
        let x = r.tau * eps;
        assert!((r.force(eps) / (r.f0 / x * (1.0 - x / 2.0)) - 1.0).abs() < 1e-7);
        assert!((r.force(3.0) / (r.f0 * (-30.0f64).exp()) - 1.0).abs() < 1e-12);
        assert!(r.force(r.range()) < 1e-10 * r.f0);
    }
}
