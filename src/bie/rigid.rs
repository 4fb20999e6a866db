//! Rigid-body modes `U + Omega x r` of a field sampled at weighted points, and the L2
//! projection onto them (`<a, b> = sum_i w_i a_i . b_i`). The surfaces use element centres and
//! areas; the elastic map uses mesh nodes and lumped nodal areas.

use crate::geometry::vec3::{add, cross, scale, V3};
use nalgebra::{Matrix6, Vector6};

#[derive(Clone, Debug)]
pub struct RigidModes {
    /// Points relative to the reference point of the rotation.
    points: Vec<V3>,
    weights: Vec<f64>,
    gram_inverse: Matrix6<f64>,
}

impl RigidModes {
    /// `None` if the modes are degenerate (fewer than three non-collinear points, or weights
    /// so small that the Gram matrix underflows).
    pub fn new(points: Vec<V3>, weights: Vec<f64>) -> Option<RigidModes> {
        let mut g = Matrix6::zeros();
        for (r, &w) in points.iter().zip(&weights) {
            let e = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            let basis = [
                e[0],
                e[1],
                e[2],
                cross(e[0], *r),
                cross(e[1], *r),
                cross(e[2], *r),
            ];
            for a in 0..6 {
                for b in 0..6 {
                    g[(a, b)] += w * crate::geometry::vec3::dot(basis[a], basis[b]);
                }
            }
        }
        let gram_inverse: Matrix6<f64> = g.try_inverse()?;
        if !gram_inverse.iter().all(|v: &f64| v.is_finite()) {
            return None;
        }
        Some(RigidModes {
            points,
            weights,
            gram_inverse,
        })
    }

    /// `(sum w q, sum w r x q)`: force and torque of a traction, or the rigid moments of a field.
    pub fn moments(&self, q: &[f64]) -> (V3, V3) {
        let mut f = [0.0; 3];
        let mut t = [0.0; 3];
        for (i, (r, &w)) in self.points.iter().zip(&self.weights).enumerate() {
            let qi = [q[3 * i], q[3 * i + 1], q[3 * i + 2]];
            f = add(f, scale(qi, w));
            t = add(t, scale(cross(*r, qi), w));
        }
        (f, t)
    }

    /// The rigid motion whose moments are `(force, torque)`.
    pub fn from_moments(&self, force: V3, torque: V3) -> (V3, V3) {
        let b = Vector6::new(
            force[0], force[1], force[2], torque[0], torque[1], torque[2],
        );
        let x = self.gram_inverse * b;
        ([x[0], x[1], x[2]], [x[3], x[4], x[5]])
    }

    /// Least-squares rigid motion `(U, Omega)` of a sampled field.
    pub fn fit(&self, q: &[f64]) -> (V3, V3) {
        let (f, t) = self.moments(q);
        self.from_moments(f, t)
    }

    /// `U + Omega x r` at every point.
    pub fn field(&self, u: V3, w: V3) -> Vec<f64> {
        self.points
            .iter()
            .flat_map(|r| add(u, cross(w, *r)))
            .collect()
    }

    /// `P q`, the projection onto the rigid modes.
    pub fn project(&self, q: &[f64]) -> Vec<f64> {
        let (u, w) = self.fit(q);
        self.field(u, w)
    }
}
