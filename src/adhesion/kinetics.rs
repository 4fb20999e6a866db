//! Bond kinetics: the rates of rupture `k_r` and formation `k_f` of one receptor-ligand bond,
//! and the Monte Carlo probabilities of a step.
//!
//! With the bond's deviation from its rest length `Delta = |x_b - lambda|` and its spring
//! force `F = sigma Delta`:
//!
//! - **Bell** (Bell 1978; seed eq. 20-21, as used by Hammer & Apte 1992):
//!   `k_r = k_r0 exp(r0 F / kT)` and `k_f = k_f0 exp(sigma Delta (r0 - Delta/2) / kT)`.
//!   The seed's eq. 21 is typeset without its sign convention; written this way it is
//!   `k_f = k_r(F) (k_f0 / k_r0) exp(-sigma Delta^2 / 2kT)`, so formation is slower the more the
//!   bond must stretch (Dembo et al. 1988) and detailed balance holds.
//! - **Dembo** (Dembo et al. 1988), with transition-state spring constant `sigma_ts`:
//!   `k_r = k_r0 exp(sigma_ts Delta^2 / 2kT)`, `k_f = k_f0 exp(-(sigma - sigma_ts) Delta^2 / 2kT)`.
//!
//! Both satisfy `k_f / k_r = (k_f0 / k_r0) exp(-sigma Delta^2 / 2kT)` (the Boltzmann weight of
//! the spring energy). Units are the caller's, consistently (the simulation passes
//! nondimensional ones).

/// Which rate law.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RateLaw {
    /// Slip bond of Bell (1978): the off-rate grows exponentially with the force.
    Bell,
    /// Dembo et al. (1988) with transition-state spring constant `sigma_ts` (`sigma_ts > 0`:
    /// slip, `< 0`: catch, `0`: ideal bond).
    Dembo { sigma_ts: f64 },
}

/// The kinetic parameters of one bond type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kinetics {
    pub law: RateLaw,
    /// Unstressed off-rate `k_r0`.
    pub k_r0: f64,
    /// Unstressed on-rate `k_f0` of one receptor (ligand in excess, see `scene::AdhesionSpec`).
    pub k_f0: f64,
    /// Bell's reactive compliance `r0` (length).
    pub r0: f64,
    /// Bond spring constant `sigma` (force / length).
    pub sigma: f64,
    /// Thermal energy `kB T`.
    pub kt: f64,
}

impl Kinetics {
    /// Off-rate of a bond stretched (or compressed) by `delta` from its rest length.
    pub fn k_r(&self, delta: f64) -> f64 {
        let d = delta.abs();
        match self.law {
            RateLaw::Bell => self.k_r0 * (self.r0 * self.sigma * d / self.kt).exp(),
            RateLaw::Dembo { sigma_ts } => self.k_r0 * (sigma_ts * d * d / (2.0 * self.kt)).exp(),
        }
    }

    /// On-rate of a receptor whose bond would start `delta` from its rest length.
    pub fn k_f(&self, delta: f64) -> f64 {
        let d = delta.abs();
        match self.law {
            RateLaw::Bell => self.k_f0 * (self.sigma * d * (self.r0 - 0.5 * d) / self.kt).exp(),
            RateLaw::Dembo { sigma_ts } => {
                self.k_f0 * (-(self.sigma - sigma_ts) * d * d / (2.0 * self.kt)).exp()
            }
        }
    }

    /// Width of the binding window: the `delta` at which the Boltzmann weight
    /// `exp(-sigma delta^2 / 2kT)` has fallen to `1/e`, `sqrt(2 kT / sigma)`.
    pub fn window(&self) -> f64 {
        (2.0 * self.kt / self.sigma).sqrt()
    }

    /// Largest `|delta|` at which formation is worth trying: beyond it `k_f < 1e-12 k_f0`.
    pub fn reach(&self) -> f64 {
        // Solve k_f(d) = 1e-12 k_f0 by bisection on [0, 1e3 window] (k_f falls monotonically
        // beyond its maximum).
        let target = self.k_f0 * 1e-12;
        let (mut lo, mut hi) = (0.0, 1e3 * self.window());
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if self.k_f(mid) > target || mid < self.r0 {
                lo = mid
            } else {
                hi = mid
            }
        }
        hi
    }
}

/// Probability that an event of rate `k` happens within `dt`: `1 - exp(-k dt)`.
pub fn probability(k: f64, dt: f64) -> f64 {
    -(-k * dt).exp_m1()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seed_bell() -> Kinetics {
        // The seed's table in pN, nm, s: sigma = 100 dyn/cm = 100 pN/nm, r0 = 0.039 nm,
        // kT at 310 K = 4.28 pN nm.
        Kinetics {
            law: RateLaw::Bell,
            k_r0: 2.4,
            k_f0: 365.0,
            r0: 0.039,
            sigma: 100.0,
            kt: 4.28,
        }
    }

    #[test]
    fn detailed_balance_holds_for_both_laws() {
        for law in [
            RateLaw::Bell,
            RateLaw::Dembo { sigma_ts: 80.0 },
            RateLaw::Dembo { sigma_ts: -20.0 },
        ] {
            let k = Kinetics { law, ..seed_bell() };
            for d in [0.0, 0.05, 0.2, 0.5, 1.0] {
                let lhs = k.k_f(d) / k.k_r(d);
                let rhs = k.k_f0 / k.k_r0 * (-k.sigma * d * d / (2.0 * k.kt)).exp();
                assert!(
                    (lhs / rhs - 1.0).abs() < 1e-12,
                    "{law:?} at {d}: {lhs} vs {rhs}"
                );
            }
        }
    }

    #[test]
    fn bell_off_rate_grows_with_force_and_reach_bounds_formation() {
        let k = seed_bell();
        // F = sigma delta = 100 pN at 1 nm: k_r = 2.4 exp(0.039 * 100 / 4.28).
        assert!((k.k_r(1.0) - 2.4 * (0.039f64 * 100.0 / 4.28).exp()).abs() < 1e-12);
        let r = k.reach();
        assert!((k.k_f(r) / k.k_f0 - 1e-12).abs() < 1e-13, "reach {r}");
        assert!(k.window() > 0.25 && k.window() < 0.35);
    }
}
