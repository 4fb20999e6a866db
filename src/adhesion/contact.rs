//! Hertz contact of a cell with the wall (seed V, eq. 14-18; Johnson 1985, section 4.2).
//!
//! The cell's microvillus tips (radius `R = a + e_s`) rest on the wall's asperities (height
//! `e_w`). An elastic sphere on a rigid plane pressed by a normal force `F` flattens over a
//! disc of radius
//!
//! `a_s = (3 F R / (4 E*))^(1/3)`, `E* = E / (1 - nu^2)`, `E = 2 G (1 + nu)`,
//!
//! with indentation `delta = a_s^2 / R`, so `F = (4/3) E* sqrt(R) delta^(3/2)`. The seed's eq. 17,
//! `a_s = (3 F a / E_correct)^(1/3)`, drops the 4: it gives a contact radius 4^(1/3) = 1.59 times
//! ours for the same force (2.5 times the area). Outside the disc the gap to the plane is
//! Johnson's eq. 4.25 profile `gap`. A rigid cell is the limit `E* -> infinity`: no flattening,
//! a contact point, and the sphere's own gap `r^2 / 2R`.

/// Hertz contact of one sphere on the rigid plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hertz {
    /// Contact modulus `E* = 2 G (1 + nu) / (1 - nu^2)`; infinite for a rigid cell.
    pub modulus: f64,
    /// Radius of the contacting surface, `a + e_s`.
    pub radius: f64,
}

impl Hertz {
    pub fn new(shear_modulus: f64, poisson_ratio: f64, radius: f64) -> Hertz {
        let e = 2.0 * shear_modulus * (1.0 + poisson_ratio);
        Hertz {
            modulus: e / (1.0 - poisson_ratio * poisson_ratio),
            radius,
        }
    }

    pub fn rigid(radius: f64) -> Hertz {
        Hertz {
            modulus: f64::INFINITY,
            radius,
        }
    }

    /// Normal force at indentation `delta` (0 when not touching).
    pub fn force(&self, delta: f64) -> f64 {
        if delta <= 0.0 {
            return 0.0;
        }
        4.0 / 3.0 * self.modulus * self.radius.sqrt() * delta.powf(1.5)
    }

    /// `dF / d delta = 2 E* a_s`.
    pub fn stiffness(&self, delta: f64) -> f64 {
        if delta <= 0.0 {
            return 0.0;
        }
        2.0 * self.modulus * (self.radius * delta).sqrt()
    }

    /// Contact radius `a_s` under normal force `f` (0 for a rigid cell or no force).
    pub fn contact_radius(&self, f: f64) -> f64 {
        if f <= 0.0 || !self.modulus.is_finite() {
            return 0.0;
        }
        (3.0 * f * self.radius / (4.0 * self.modulus)).cbrt()
    }

    /// Gap between the deformed surface and the plane at distance `r` from the contact axis,
    /// for contact radius `a_s` (Johnson 1985, eq. 4.25 integrated):
    /// `h = (a_s^2 / (pi R)) [ sqrt(rho^2 - 1) - (2 - rho^2) acos(1 / rho) ]`, `rho = r / a_s`,
    /// 0 inside the disc, and `R (1 - cos)`-like `r^2 / 2R` far away or when `a_s = 0`.
    pub fn gap(&self, r: f64, a_s: f64) -> f64 {
        if a_s <= 0.0 {
            return r * r / (2.0 * self.radius);
        }
        if r <= a_s {
            return 0.0;
        }
        let rho = r / a_s;
        a_s * a_s / (std::f64::consts::PI * self.radius)
            * ((rho * rho - 1.0).sqrt() - (2.0 - rho * rho) * (1.0 / rho).acos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_and_radius_are_inverse_and_match_johnson() {
        let h = Hertz::new(508.0, 0.33, 5.175e-6);
        for f in [1e-12, 1e-10, 1e-9] {
            let a = h.contact_radius(f);
            let delta = a * a / h.radius;
            assert!((h.force(delta) / f - 1.0).abs() < 1e-12);
            // Stiffness is the derivative of the force.
            let d = 1e-6 * delta;
            let num = (h.force(delta + d) - h.force(delta - d)) / (2.0 * d);
            assert!((h.stiffness(delta) / num - 1.0).abs() < 1e-6);
        }
        assert_eq!(Hertz::rigid(1.0).contact_radius(1.0), 0.0);
    }

    #[test]
    fn gap_profile_is_continuous_and_tends_to_the_sphere() {
        let h = Hertz::new(1.0, 0.33, 1.0);
        let a = 0.1;
        assert!(h.gap(a * (1.0 + 1e-9), a) < 1e-12);
        // Far from the disc the deformed surface is the indented sphere: r^2/2R - delta.
        let r = 30.0 * a;
        let sphere = r * r / 2.0 - a * a;
        assert!((h.gap(r, a) - sphere).abs() < 1e-3 * sphere);
        // The gap lies above the indented sphere everywhere (the surface was pushed up).
        for k in 1..50 {
            let r = a * (1.0 + 0.1 * k as f64);
            assert!(h.gap(r, a) >= r * r / 2.0 - a * a - 1e-15);
        }
    }
}
