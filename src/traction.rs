//! The exterior problem (seed eq. 7-10): the surface traction on every cell from its rigid
//! motion's loads and the far field, by the completed adjoint double layer.
//!
//! The exterior flow of rigid cells is the single layer `u = u_inf - S[f]` of the traction `f`
//! (force per area exerted by the fluid on the cell; `n` outward), since the double layer of a
//! rigid motion vanishes outside. Inside each cell the same single layer plus `u_inf` is the
//! rigid motion, whose stress is zero; the interior limit of the traction then gives
//! (Pozrikidis 1992, sec. 4.2; Phan-Thien & Fan 1996)
//!
//! ```text
//! f/2 + K' f = t_inf,    K'_ij(x, y) = T_ijk(x, y) n_k(x) / (8 pi),   t_inf = sigma_inf n.
//! ```
//!
//! `1/2 + K'` has the rigid-body tractions of each cell in its null space (a uniform traction on
//! a sphere, for one), so the range is completed by the rigid projection `P` with the known
//! force and torque on each cell as its right-hand side (seed eq. 10):
//! `(1/2 + K' + P) f = t_inf + R(G^-1 (F_h, T_h))`, where `F_h = -F_ext`, `T_h = -T_ext` are the
//! hydrodynamic force and torque. Taking the rigid moments of this equation shows that the
//! computed traction has these moments; the operator removes the rigid moments of
//! `(1/2 + K') f` (zero in the continuum), so that this holds exactly in the discretisation.
//! The rigid velocities themselves do not appear: rigidity enters through the zero interior
//! stress. Additional surface loads (bonds, contact) enter through `F_ext`, `T_ext`.

use crate::bie::{
    integrate_element, integrate_singular, DenseOperator, LinearOperator, NearSingular, Surface,
};
use crate::geometry::vec3::V3;
use crate::green::{adjoint_double_layer, Domain};
use crate::linalg::{gmres_preconditioned, initial_guess, GmresOptions, GmresOutcome};
use crate::mobility::{FarField, SolveError};
use rayon::prelude::*;

/// Gauss points per direction on each Duffy triangle of the singular element.
pub(crate) const SINGULAR_POINTS: usize = 6;

/// Dense `1/2 + K'` on all surfaces. Row `3 t + i`, column `3 s + j`.
pub fn assemble_adjoint(surfaces: &[Surface], domain: Domain, near: NearSingular) -> DenseOperator {
    let mut off = vec![0];
    for s in surfaces {
        off.push(off.last().unwrap() + s.len());
    }
    let n = 3 * off.last().unwrap();
    let owner: Vec<(usize, usize)> = surfaces
        .iter()
        .enumerate()
        .flat_map(|(c, s)| (0..s.len()).map(move |e| (c, e)))
        .collect();
    let mut op = DenseOperator::zeros(n);
    op.a.par_chunks_mut(3 * n)
        .enumerate()
        .for_each(|(t, rows)| {
            let (ct, et) = owner[t];
            let g = &surfaces[ct].elements[et];
            let (x, nx) = (g.centre, g.normal);
            let kernel = |y: V3, _ny: V3| adjoint_double_layer(domain, x, nx, y);
            for (cs, surf) in surfaces.iter().enumerate() {
                for (e, ge) in surf.elements.iter().enumerate() {
                    let s = off[cs] + e;
                    let blk = if s == t {
                        integrate_singular(&surf.mesh, e, SINGULAR_POINTS, &kernel)
                    } else {
                        integrate_element(&surf.mesh, e, ge, x, domain, near, &kernel)
                    };
                    for i in 0..3 {
                        for j in 0..3 {
                            rows[i * n + 3 * s + j] =
                                blk[i][j] + if s == t && i == j { 0.5 } else { 0.0 };
                        }
                    }
                }
            }
        });
    op
}

/// `1/2 + K' + P`.
pub struct TractionOperator<'a> {
    surfaces: &'a [Surface],
    adjoint: &'a dyn LinearOperator,
}

impl<'a> TractionOperator<'a> {
    pub fn new(surfaces: &'a [Surface], adjoint: &'a dyn LinearOperator) -> Self {
        TractionOperator { surfaces, adjoint }
    }
}

/// The matrix of [`TractionOperator`] from its inner operator's matrix `a`:
/// `(I - Q) A + P`, with each cell's `Q_c` (the rigid motion of the moments) and `P_c` (the
/// rigid fit) of rank 6, so it costs `O(n^2)` instead of a product of `a` per column.
pub fn completed_matrix(surfaces: &[Surface], a: &faer::Mat<f64>) -> faer::Mat<f64> {
    let mut m = a.clone();
    let mut o = 0;
    for s in surfaces {
        let nc = 3 * s.len();
        let basis = s.rigid_basis();
        let of_moments = s.coefficient_matrix(|q| {
            let (f, t) = s.moments(q);
            s.rigid_from_moments(f, t)
        });
        let fit = s.coefficient_matrix(|q| s.rigid_fit(q));
        let qa = &basis * (&of_moments * a.as_ref().subrows(o, nc));
        let p = &basis * &fit;
        for i in 0..nc {
            for j in 0..m.ncols() {
                m[(o + i, j)] -= qa[(i, j)];
            }
            for j in 0..nc {
                m[(o + i, o + j)] += p[(i, j)];
            }
        }
        o += nc;
    }
    m
}

impl LinearOperator for TractionOperator<'_> {
    fn dim(&self) -> usize {
        self.adjoint.dim()
    }
    /// `y = (I - R G^-1 M)(1/2 + K') x + P x`. In the continuum `(1/2 + K') f` has no rigid
    /// moments (its adjoint annihilates rigid motions), so removing them is consistent; doing
    /// so makes the computed traction carry exactly the prescribed force and torque (the
    /// transpose of the rigid-mode-exact trick of the mobility operator).
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.apply_within(x, y, 0.0)
    }
    fn apply_within(&self, x: &[f64], y: &mut [f64], accuracy: f64) {
        self.adjoint.apply_within(x, y, accuracy);
        let mut o = 0;
        for s in self.surfaces {
            let r = 3 * o..3 * (o + s.len());
            let (mf, mt) = s.moments(&y[r.clone()]);
            let (du, dw) = s.rigid_from_moments(mf, mt);
            let (u, w) = s.rigid_fit(&x[r.clone()]);
            let v = s.rigid_field(
                [u[0] - du[0], u[1] - du[1], u[2] - du[2]],
                [w[0] - dw[0], w[1] - dw[1], w[2] - dw[2]],
            );
            for (yi, vi) in y[r].iter_mut().zip(v) {
                *yi += vi;
            }
            o += s.len();
        }
    }
}

/// Traction of the far field, `sigma_inf n` with `sigma_inf = mu shear (e_x e_z + e_z e_x)`.
#[inline]
pub fn far_traction(far: FarField, n: V3) -> V3 {
    [far.shear_rate * n[2], 0.0, far.shear_rate * n[0]]
}

/// The traction on every element (3 values per element, cells in order; viscosity 1), given
/// each cell's external force and torque (about its centre).
pub struct TractionSolution {
    pub traction: Vec<f64>,
    pub gmres: GmresOutcome,
}

pub fn solve_with(
    surfaces: &[Surface],
    adjoint: &dyn LinearOperator,
    far: FarField,
    forces: &[V3],
    torques: &[V3],
    opts: GmresOptions,
) -> Result<TractionSolution, SolveError> {
    solve_preconditioned(surfaces, adjoint, far, forces, torques, None, None, opts)
}

/// [`solve_with`] with a right preconditioner (see [`crate::linalg::precondition`]) and an
/// initial guess (a previous step's traction; used if its length fits).
#[allow(clippy::too_many_arguments)]
pub fn solve_preconditioned(
    surfaces: &[Surface],
    adjoint: &dyn LinearOperator,
    far: FarField,
    forces: &[V3],
    torques: &[V3],
    preconditioner: Option<&dyn LinearOperator>,
    initial: Option<&[f64]>,
    opts: GmresOptions,
) -> Result<TractionSolution, SolveError> {
    let mut b = Vec::with_capacity(adjoint.dim());
    for (c, s) in surfaces.iter().enumerate() {
        let h = |v: V3| [-v[0], -v[1], -v[2]];
        let (u, w) = s.rigid_from_moments(h(forces[c]), h(torques[c]));
        let rigid = s.rigid_field(u, w);
        // The far-field traction has no net force or torque in the continuum; remove the
        // discrete residual so the prescribed moments hold on any mesh (graded, deformed).
        let t_inf: Vec<f64> = s
            .elements
            .iter()
            .flat_map(|g| far_traction(far, g.normal))
            .collect();
        let t_rigid = s.rigid().project(&t_inf);
        for k in 0..t_inf.len() {
            b.push(t_inf[k] - t_rigid[k] + rigid[k]);
        }
    }
    let op = TractionOperator { surfaces, adjoint };
    let mut f = initial_guess(initial, b.len());
    let outcome = gmres_preconditioned(&op, preconditioner, &b, &mut f, opts);
    outcome.check(&f, opts.tolerance)?;
    Ok(TractionSolution {
        traction: f,
        gmres: outcome,
    })
}

/// Assemble the dense adjoint operator and solve.
pub fn solve(
    surfaces: &[Surface],
    domain: Domain,
    far: FarField,
    forces: &[V3],
    torques: &[V3],
    near: NearSingular,
    opts: GmresOptions,
) -> Result<TractionSolution, SolveError> {
    let k = assemble_adjoint(surfaces, domain, near);
    solve_with(surfaces, &k, far, forces, torques, opts)
}
