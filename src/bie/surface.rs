//! A cell's surface as the boundary integrals see it: mesh, per-element quadrature and the
//! rigid-body moments used by the range completion.

use crate::geometry::mesh::ElementGeometry;
use crate::geometry::vec3::{add, cross, dot, scale, sub, V3};
use crate::geometry::Mesh;
use nalgebra::{Matrix6, Vector6};

/// One closed cell surface with its rigid-body reference point.
#[derive(Clone, Debug)]
pub struct Surface {
    pub mesh: Mesh,
    pub elements: Vec<ElementGeometry>,
    /// Reference point of the rigid motion (the cell centre).
    pub centre: V3,
    /// Per element: `A_e (x_e - centre)`, and `int_e n dS` (vector area).
    first_moments: Vec<V3>,
    vector_areas: Vec<V3>,
    /// Inverse of the 6x6 Gram matrix of the rigid modes in L2(S).
    gram_inverse: Matrix6<f64>,
}

impl Surface {
    pub fn new(mesh: Mesh, centre: V3) -> Surface {
        let elements = mesh.geometry();
        let mut first_moments = Vec::with_capacity(elements.len());
        let mut vector_areas = Vec::with_capacity(elements.len());
        let mut gram = Matrix6::zeros();
        for g in &elements {
            // The inner product is the collocation one, <a, b> = sum_e A_e a(x_e) . b(x_e), so
            // that the projection returns a sampled rigid motion exactly (with the exact
            // moments int_e r dS instead, a rotating sphere is off by 0.5% at level 4).
            let r = sub(g.centre, centre);
            let m = scale(r, g.area);
            let mut nu = [0.0; 3];
            for q in 0..9 {
                nu = add(nu, scale(g.normals[q], g.weights[q]));
            }
            // Rotational block: sum A_e (r^2 I - r r^T).
            let r2 = dot(r, r);
            for i in 0..3 {
                for j in 0..3 {
                    let d = if i == j { r2 } else { 0.0 };
                    gram[(3 + i, 3 + j)] += g.area * (d - r[i] * r[j]);
                }
            }
            for i in 0..3 {
                gram[(i, i)] += g.area;
            }
            // Coupling: U . (Omega x M) = U^T (-[M]x) Omega.
            let skew = [[0.0, -m[2], m[1]], [m[2], 0.0, -m[0]], [-m[1], m[0], 0.0]];
            for i in 0..3 {
                for j in 0..3 {
                    gram[(i, 3 + j)] -= skew[i][j];
                    gram[(3 + j, i)] -= skew[i][j];
                }
            }
            first_moments.push(m);
            vector_areas.push(nu);
        }
        let gram_inverse = gram
            .try_inverse()
            .expect("rigid-mode Gram matrix of a closed surface is positive definite");
        Surface {
            mesh,
            elements,
            centre,
            first_moments,
            vector_areas,
            gram_inverse,
        }
    }

    /// Sphere of `radius` at `centre` with `6 level^2` elements.
    pub fn sphere(level: usize, radius: f64, centre: V3) -> Surface {
        Surface::new(Mesh::sphere(level, radius, centre), centre)
    }

    pub fn len(&self) -> usize {
        self.elements.len()
    }

    pub fn is_empty(&self) -> bool {
        self.elements.is_empty()
    }

    /// Least-squares rigid motion `(U, Omega)` of a piecewise-constant field `q` (3 values per
    /// element): the L2(S) projection onto `U + Omega x (x - centre)`.
    pub fn rigid_fit(&self, q: &[f64]) -> (V3, V3) {
        let mut b = Vector6::zeros();
        for (e, g) in self.elements.iter().enumerate() {
            let qe = [q[3 * e], q[3 * e + 1], q[3 * e + 2]];
            let t = cross(self.first_moments[e], qe);
            for i in 0..3 {
                b[i] += g.area * qe[i];
                b[3 + i] += t[i];
            }
        }
        let x = self.gram_inverse * b;
        ([x[0], x[1], x[2]], [x[3], x[4], x[5]])
    }

    /// The rigid motion `(U, Omega)` whose moments `(int v dS, int r x v dS)` are
    /// `(force, torque)`: `G^{-1}` of the rigid-mode Gram matrix applied to them.
    pub fn rigid_from_moments(&self, force: V3, torque: V3) -> (V3, V3) {
        let b = Vector6::new(
            force[0], force[1], force[2], torque[0], torque[1], torque[2],
        );
        let x = self.gram_inverse * b;
        ([x[0], x[1], x[2]], [x[3], x[4], x[5]])
    }

    /// `(int v dS, int (x - centre) x v dS)` of a piecewise-constant field (collocation rule).
    pub fn moments(&self, q: &[f64]) -> (V3, V3) {
        let mut f = [0.0; 3];
        let mut t = [0.0; 3];
        for (e, g) in self.elements.iter().enumerate() {
            let qe = [q[3 * e], q[3 * e + 1], q[3 * e + 2]];
            f = add(f, scale(qe, g.area));
            t = add(t, cross(self.first_moments[e], qe));
        }
        (f, t)
    }

    /// Sample the rigid motion `U + Omega x (x_e - centre)` at every collocation point.
    pub fn rigid_field(&self, u: V3, w: V3) -> Vec<f64> {
        self.elements
            .iter()
            .flat_map(|g| add(u, cross(w, sub(g.centre, self.centre))))
            .collect()
    }

    /// `<n, q> = int n . q dS`, the flux of a piecewise-constant field.
    pub fn flux(&self, q: &[f64]) -> f64 {
        self.vector_areas
            .iter()
            .enumerate()
            .map(|(e, nu)| dot(*nu, [q[3 * e], q[3 * e + 1], q[3 * e + 2]]))
            .sum()
    }

    /// `sum_e n_e . nu_e`: normalises the deflation vector so that `<n, w> = 1`.
    pub fn normal_norm(&self) -> f64 {
        self.elements
            .iter()
            .zip(&self.vector_areas)
            .map(|(g, nu)| dot(g.normal, *nu))
            .sum()
    }
}
