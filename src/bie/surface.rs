//! A cell's surface as the boundary integrals see it: mesh, per-element quadrature and the
//! rigid-body modes used by the range completion.

use super::rigid::RigidModes;
use crate::geometry::mesh::ElementGeometry;
use crate::geometry::vec3::{add, dot, scale, sub, V3};
use crate::geometry::Mesh;

/// One closed cell surface with its rigid-body reference point.
#[derive(Clone, Debug)]
pub struct Surface {
    pub mesh: Mesh,
    pub elements: Vec<ElementGeometry>,
    /// Reference point of the rigid motion (the cell centre).
    pub centre: V3,
    /// Per element: `int_e n dS` (vector area).
    vector_areas: Vec<V3>,
    /// Rigid modes in the collocation inner product `<a, b> = sum_e A_e a(x_e) . b(x_e)`, so
    /// the projection returns a sampled rigid motion exactly (with the exact moments
    /// `int_e r dS` instead, a rotating sphere is off by 0.5% at level 4).
    rigid: RigidModes,
}

impl Surface {
    /// `Err` if the surface is too small for its rigid modes to be resolved in double
    /// precision (relative to the length unit).
    pub fn try_new(mesh: Mesh, centre: V3) -> Result<Surface, String> {
        let elements = mesh.geometry();
        let vector_areas = elements
            .iter()
            .map(|g| (0..9).fold([0.0; 3], |nu, q| add(nu, scale(g.normals[q], g.weights[q]))))
            .collect();
        let rigid = RigidModes::new(
            elements.iter().map(|g| sub(g.centre, centre)).collect(),
            elements.iter().map(|g| g.area).collect(),
        )
        .ok_or("the surface is too small or degenerate for its rigid-body modes")?;
        Ok(Surface {
            mesh,
            elements,
            centre,
            vector_areas,
            rigid,
        })
    }

    /// [`Surface::try_new`] for meshes known to be good (validated scenes, tests).
    pub fn new(mesh: Mesh, centre: V3) -> Surface {
        Surface::try_new(mesh, centre)
            .expect("a validated cell surface has independent rigid modes")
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

    /// The rigid modes of this surface.
    pub fn rigid(&self) -> &RigidModes {
        &self.rigid
    }

    /// Least-squares rigid motion `(U, Omega)` of a piecewise-constant field `q` (3 values per
    /// element): the projection onto `U + Omega x (x - centre)`.
    pub fn rigid_fit(&self, q: &[f64]) -> (V3, V3) {
        self.rigid.fit(q)
    }

    /// The rigid motion whose moments `(int v dS, int r x v dS)` are `(force, torque)`.
    pub fn rigid_from_moments(&self, force: V3, torque: V3) -> (V3, V3) {
        self.rigid.from_moments(force, torque)
    }

    /// `(int v dS, int (x - centre) x v dS)` of a piecewise-constant field (collocation rule).
    pub fn moments(&self, q: &[f64]) -> (V3, V3) {
        self.rigid.moments(q)
    }

    /// Sample the rigid motion `U + Omega x (x_e - centre)` at every collocation point.
    pub fn rigid_field(&self, u: V3, w: V3) -> Vec<f64> {
        self.rigid.field(u, w)
    }

    /// The sampled rigid fields of the six unit motions as columns (`3 n x 6`: `U = e_x, e_y,
    /// e_z`, then `Omega = e_x, e_y, e_z`): a map to rigid coefficients `C` (`6 x 3 n`, from
    /// [`Surface::coefficient_matrix`]) gives the rank-6 matrix `basis C`.
    pub fn rigid_basis(&self) -> faer::Mat<f64> {
        let n = 3 * self.len();
        let mut b = faer::Mat::<f64>::zeros(n, 6);
        for m in 0..6 {
            let mut u = [0.0; 3];
            let mut w = [0.0; 3];
            if m < 3 {
                u[m] = 1.0;
            } else {
                w[m - 3] = 1.0;
            }
            for (i, v) in self.rigid_field(u, w).into_iter().enumerate() {
                b[(i, m)] = v;
            }
        }
        b
    }

    /// The `6 x 3 n` matrix of a linear map from fields to rigid coefficients `(U, Omega)`
    /// (such as [`Surface::rigid_fit`]), column by column.
    pub fn coefficient_matrix(&self, map: impl Fn(&[f64]) -> (V3, V3)) -> faer::Mat<f64> {
        let n = 3 * self.len();
        let mut c = faer::Mat::<f64>::zeros(6, n);
        let mut e = vec![0.0; n];
        for j in 0..n {
            e[j] = 1.0;
            let (u, w) = map(&e);
            e[j] = 0.0;
            for k in 0..3 {
                c[(k, j)] = u[k];
                c[(k + 3, j)] = w[k];
            }
        }
        c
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
