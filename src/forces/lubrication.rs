//! Lubrication between near-touching cells (seed eq. 19; Nasseri, Phan-Thien & Fan 2000).
//!
//! Below a cut-off gap the mesh no longer resolves the thin film between two surfaces, so the
//! singular parts of the two-sphere resistance (Jeffrey & Onishi 1984, REFERENCES.md) are
//! added, relative to their value at the cut-off so the correction starts from zero:
//!
//! ```text
//! F_i = -6 pi mu a { [X(xi) - X(xi_c)] n n + [Y(xi) - Y(xi_c)] (I - n n) } . dv,   F_j = -F_i,
//! X(xi) = 1/(4 xi) + (9/40) ln(1/xi)   (squeeze: X11A - X12A, over 2),
//! Y(xi) = (1/6) ln(1/xi)               (shear:   Y11A - Y12A, over 2),
//! ```
//!
//! with `n` from `i` to `j`, `xi = max(gap, film) / a`, `a = 2 a_i a_j / (a_i + a_j)` (the
//! equal-sphere radius with the same reduced radius), and `dv` the relative velocity of the two
//! surface points on the line of centres, `dv = (U_i + Omega_i x a_i n) - (U_j - Omega_j x a_j n)`.
//! The forces act at those points, so the torques are `T_i = a_i n x F_i`, `T_j = a_j n x F_i`.
//! Using the surface velocity for the shear part folds the rotation couplings (`Y^B`) into the
//! sliding velocity: a simplification that keeps the resistance symmetric and dissipative.
//! The minimum film thickness stands for roughness: the film never counts as thinner.
//!
//! The loads are linear in the velocities, `L = -R V` with `R` symmetric positive
//! semi-definite, and enter the mobility problem implicitly (see [`crate::mobility`]).

use super::Contact;
use crate::geometry::vec3::{add, cross, dot, scale, sub, V3};
use std::f64::consts::PI;

/// Cut-off and minimum film (nondimensional).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LubricationModel {
    /// Gap over mean radius `a` below which lubrication is added.
    pub cutoff: f64,
    /// Minimum film thickness (length).
    pub film: f64,
}

/// Default cut-off gap (over the mean radius) for mesh level `L`: `0.8 / L`, where a uniform
/// mesh's squeeze resistance is still within about 10% of Jeffrey-Onishi (0.2 at level 4; the
/// table is printed by `cargo run --release --example lubrication`). Below it the uniform mesh
/// saturates, so the singular part added from there on is the part it misses.
pub fn default_cutoff(level: usize) -> f64 {
    (0.8 / level as f64).clamp(0.02, 0.5)
}

/// Singular squeeze coefficient `X(xi) = 1/(4 xi) + (9/40) ln(1/xi)`.
pub fn squeeze(xi: f64) -> f64 {
    0.25 / xi + 0.225 * (1.0 / xi).ln()
}

/// Singular shear coefficient `Y(xi) = (1/6) ln(1/xi)`.
pub fn shear(xi: f64) -> f64 {
    (1.0 / xi).ln() / 6.0
}

/// Squeeze and shear resistance `6 pi mu a [C(xi) - C(xi_c)]` (force per relative velocity,
/// viscosity 1) of a pair with mean radius `a` at gap `gap`; zero beyond the cut-off.
pub fn resistance(model: &LubricationModel, a: f64, gap: f64) -> (f64, f64) {
    let xi_c = model.cutoff;
    let xi = (gap.max(model.film) / a).min(xi_c);
    let k = 6.0 * PI * a;
    (
        k * (squeeze(xi) - squeeze(xi_c)),
        k * (shear(xi) - shear(xi_c)),
    )
}

/// One lubricating pair.
#[derive(Clone, Copy, Debug)]
pub struct Pair {
    pub contact: Contact,
    /// Squeeze and shear resistances.
    pub squeeze: f64,
    pub shear: f64,
}

/// The lubricating pairs of a state and their linear velocity-to-load map.
#[derive(Clone, Debug, Default)]
pub struct Lubrication {
    pub pairs: Vec<Pair>,
}

impl Lubrication {
    /// Pairs among `contacts` within the cut-off (`radii` of the cells, for the mean radius).
    pub fn new(model: &LubricationModel, contacts: &[Contact], radii: &[f64]) -> Lubrication {
        let pairs = contacts
            .iter()
            .filter_map(|k| {
                let a = 2.0 * radii[k.i] * radii[k.j] / (radii[k.i] + radii[k.j]);
                if k.gap >= model.cutoff * a {
                    return None;
                }
                let (squeeze, shear) = resistance(model, a, k.gap);
                Some(Pair {
                    contact: *k,
                    squeeze,
                    shear,
                })
            })
            .collect();
        Lubrication { pairs }
    }

    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// Forces and torques `L = -R V` on every cell for velocities `u` and angular velocities
    /// `w` (cells not in a pair get zero).
    pub fn loads(&self, u: &[V3], w: &[V3]) -> (Vec<V3>, Vec<V3>) {
        self.loads_of(&self.pair_forces(u, w), u.len())
    }

    /// Forces and torques on `cells` cells from the force on `i` of each pair
    /// ([`Self::pair_forces`]).
    pub fn loads_of(&self, pair_forces: &[V3], cells: usize) -> (Vec<V3>, Vec<V3>) {
        let mut f = vec![[0.0; 3]; cells];
        let mut t = vec![[0.0; 3]; cells];
        for (p, &fi) in self.pairs.iter().zip(pair_forces) {
            let Contact {
                i, j, normal: n, ..
            } = p.contact;
            let [ai, aj] = p.contact.arms;
            f[i] = add(f[i], fi);
            f[j] = sub(f[j], fi);
            t[i] = add(t[i], cross(scale(n, ai), fi));
            t[j] = add(t[j], cross(scale(n, aj), fi));
        }
        (f, t)
    }

    /// The force on cell `i` of each pair (`-F` acts on `j`).
    pub fn pair_forces(&self, u: &[V3], w: &[V3]) -> Vec<V3> {
        self.pairs
            .iter()
            .map(|p| {
                let Contact {
                    i, j, normal: n, ..
                } = p.contact;
                let [ai, aj] = p.contact.arms;
                let vi = add(u[i], cross(w[i], scale(n, ai)));
                let vj = add(u[j], cross(w[j], scale(n, -aj)));
                let dv = sub(vi, vj);
                let normal = scale(n, dot(dv, n));
                let tangential = sub(dv, normal);
                scale(
                    add(scale(normal, p.squeeze), scale(tangential, p.shear)),
                    -1.0,
                )
            })
            .collect()
    }

    /// Cells in at least one pair, in order.
    pub fn cells(&self) -> Vec<usize> {
        let mut c: Vec<usize> = self
            .pairs
            .iter()
            .flat_map(|p| [p.contact.i, p.contact.j])
            .collect();
        c.sort_unstable();
        c.dedup();
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(gap: f64) -> Lubrication {
        let model = LubricationModel {
            cutoff: 0.2,
            film: 1e-4,
        };
        let k = Contact {
            i: 0,
            j: 1,
            normal: [0.6, 0.0, 0.8],
            gap,
            arms: [1.0, 1.0],
        };
        Lubrication::new(&model, &[k], &[1.0, 1.0])
    }

    #[test]
    fn resistance_is_symmetric_and_dissipative() {
        // Power -V.L = V.R V >= 0 for random velocities, and R is symmetric: V2.(R V1) = V1.(R V2).
        let lub = pair(0.01);
        let v = |s: f64| -> (Vec<V3>, Vec<V3>) {
            (
                vec![[s, 0.3, -0.2 * s], [0.1, -s, 0.5]],
                vec![[0.2, s * s, -0.1], [-0.4, 0.1, s]],
            )
        };
        let dotv = |a: &(Vec<V3>, Vec<V3>), b: &(Vec<V3>, Vec<V3>)| -> f64 {
            (0..2)
                .map(|c| dot(a.0[c], b.0[c]) + dot(a.1[c], b.1[c]))
                .sum()
        };
        let (v1, v2) = (v(0.7), v(-1.3));
        let l1 = lub.loads(&v1.0, &v1.1);
        let l2 = lub.loads(&v2.0, &v2.1);
        assert!(-dotv(&v1, &l1) > 0.0);
        let (a, b) = (dotv(&v2, &l1), dotv(&v1, &l2));
        assert!((a - b).abs() < 1e-12 * a.abs().max(1.0));
        // Rigid motions of the pair (translation, rotation about the midpoint) cost nothing.
        let n = [0.6, 0.0, 0.8];
        let om = [0.3, -0.2, 0.5];
        let u0 = cross(om, scale(n, -1.0));
        let u1 = cross(om, n);
        let l = lub.loads(
            &[add(u0, [1.0, 2.0, 3.0]), add(u1, [1.0, 2.0, 3.0])],
            &[om, om],
        );
        assert!(l.0.iter().chain(&l.1).flatten().all(|x| x.abs() < 1e-12));
    }

    #[test]
    fn squeeze_matches_the_leading_asymptote() {
        // F = 6 pi a V / (4 xi) (REFERENCES.md) to leading order as xi -> 0.
        let xi = 1e-5;
        let (rs, _) = resistance(
            &LubricationModel {
                cutoff: 0.2,
                film: 0.0,
            },
            1.0,
            xi,
        );
        assert!((rs / (6.0 * PI / (4.0 * xi)) - 1.0).abs() < 1e-3);
        // Zero at and beyond the cut-off, continuous there.
        assert_eq!(pair(0.2).pairs.len(), 0);
        assert!(pair(0.2 - 1e-9).pairs[0].squeeze.abs() < 1e-6);
    }
}
