//! Shape measures of a (deformed) closed surface: volume, centroid and the equivalent
//! ellipsoid from the volume second moments.
//!
//! `J = int_V (x - c)(x - c)^T dV`, computed on the surface with the divergence theorem
//! (`div(x_i x_j x) = 5 x_i x_j`): `int_V x_i x_j dV = (1/5) int_S x_i x_j (x . n) dS`. A solid
//! ellipsoid with semi-axes `A, B, C` has `J = (V / 5) diag(A^2, B^2, C^2)`, so the equivalent
//! ellipsoid's semi-axes are `sqrt(5 lambda_k / V)` for the eigenvalues `lambda_k` of `J`.

use super::quadrature::GaussRule;
use super::vec3::{dot, scale, sub, V3};
use super::Mesh;
use nalgebra::{Matrix3, SymmetricEigen};

#[derive(Clone, Copy, Debug)]
pub struct Shape {
    pub volume: f64,
    pub centroid: V3,
    /// Semi-axes of the equivalent ellipsoid, longest first.
    pub semi_axes: [f64; 3],
    /// Unit axis of each semi-axis.
    pub axes: [V3; 3],
}

impl Shape {
    pub fn of(mesh: &Mesh) -> Shape {
        let rule = GaussRule::square(3);
        let pts: Vec<(V3, V3, f64)> = (0..mesh.n_elements())
            .flat_map(|e| {
                rule.points.iter().zip(&rule.weights).map(move |(p, w)| {
                    let sp = mesh.eval(e, p[0], p[1]);
                    (sp.x, sp.normal, w * sp.jacobian)
                })
            })
            .collect();
        let volume: f64 = pts.iter().map(|(x, n, w)| w * dot(*x, *n) / 3.0).sum();
        let mut c = [0.0; 3];
        for (x, n, w) in &pts {
            // int_V x dV = (1/4) int_S x (x . n) dS
            c = super::vec3::add(c, scale(*x, w * dot(*x, *n) / 4.0));
        }
        let centroid = scale(c, 1.0 / volume);
        let mut j = Matrix3::<f64>::zeros();
        for (x, n, w) in &pts {
            let r = sub(*x, centroid);
            let f = w * dot(r, *n) / 5.0;
            for a in 0..3 {
                for b in 0..3 {
                    j[(a, b)] += f * r[a] * r[b];
                }
            }
        }
        let eig = SymmetricEigen::new(j);
        let mut idx = [0usize, 1, 2];
        idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let semi_axes = idx.map(|k| (5.0 * eig.eigenvalues[k].max(0.0) / volume).sqrt());
        let axes = idx.map(|k| {
            let v = eig.eigenvectors.column(k);
            [v[0], v[1], v[2]]
        });
        Shape {
            volume,
            centroid,
            semi_axes,
            axes,
        }
    }

    /// Shortest over longest semi-axis (1 for a sphere).
    pub fn aspect_ratio(&self) -> f64 {
        self.semi_axes[2] / self.semi_axes[0]
    }

    /// Taylor deformation `D = (L - B) / (L + B)` of the longest and shortest semi-axes.
    pub fn taylor_deformation(&self) -> f64 {
        let (l, b) = (self.semi_axes[0], self.semi_axes[2]);
        (l - b) / (l + b)
    }

    /// Angle (degrees, in (-90, 90]) of the longest axis from the flow direction `x`, measured
    /// in the shear plane x-z towards +z.
    pub fn orientation_deg(&self) -> f64 {
        let a = self.axes[0];
        let mut ang = a[2].atan2(a[0]).to_degrees();
        if ang > 90.0 {
            ang -= 180.0;
        } else if ang <= -90.0 {
            ang += 180.0;
        }
        ang
    }
}
