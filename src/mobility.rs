//! The mobility problem (seed eq. 5-6): rigid translation and rotation of every cell from its
//! external force and torque and the far field, by the completed double layer (CDL-BIEM).
//!
//! ## Formulation (Power & Miranda 1987; Kim & Karrila 1991 ch. 17; Phan-Thien, Tullock & Kim
//! 1992 for the wall)
//!
//! The fluid velocity is represented as
//!
//! ```text
//! u(x) = u_inf(x) + D[q](x) + sum_p [ G(x, x_p) F_p + R(x, x_p) L_p ] / (8 pi mu)
//! ```
//!
//! with `D` the double layer of an unknown density `q` on all cell surfaces (see
//! [`crate::green::double_layer`]: `D[c] = c` inside a cell for constant `c`), and a Stokeslet
//! `G` and rotlet `R` at each cell centre carrying its force `F_p` and torque `L_p`: the double
//! layer exerts no force or torque, so these complete its range. With the wall, every kernel
//! is Blake's, so the wall is never meshed. On cell `p`, `u = U_p + Omega_p x (x - x_p)`, and the
//! rigid motion is defined as the L2 projection `P` of the density onto the rigid modes. The
//! exterior limit of the double layer is `-q/2 + K q` (`K` the principal value), so
//!
//! ```text
//! (1/2 - K + P) q = u_inf + sum_p [G F_p + R L_p] / (8 pi mu),   (U_p, Omega_p) = P_p q.
//! ```
//!
//! `1/2 - K` annihilates rigid motions, and `P` lifts them to eigenvalue 1; the spectrum lies in
//! (0, 1]. The normal `n_p` is a left eigenvector of eigenvalue 1 (the double layer carries no
//! flux), and Wielandt deflation `- (1/2) w_p <n_p, .>` moves it to 1/2 (seed eq. 6; the
//! right-hand side is corrected by the same term). That leaves the continuous solution unchanged
//! but not the discrete one, and GMRES needs no deflation here, so it is an option, off by
//! default (see [`MobilityOptions::deflate`]).
//!
//! ## Discretisation
//!
//! Piecewise-constant `q` per QUAD9 element, collocation at element centres, 3x3 Gauss
//! quadrature refined near other surfaces ([`crate::bie::quadrature`]), and singularity
//! subtraction on each cell's own surface (Phan-Thien & Fan 1996): with `PV int_{S_p} K dS = I/2`,
//! `(K q)(x_t) = sum_s A_ts (q_s - q_t) + q_t / 2` over the elements of the same cell, so the
//! singular element drops out and the diagonal block is `sum_{s != t} A_ts`.

use crate::bie::{integrate_element, DenseOperator, LinearOperator, NearSingular, Surface};
use crate::forces::Lubrication;
use crate::geometry::vec3::{add, matvec, scale, V3};
use crate::green::{double_layer, rotlet, velocity_tensor, Domain};
use crate::linalg::{gmres_preconditioned, initial_guess, GmresOptions, GmresOutcome};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Linear far-field flow `u = (shear_rate * x3, 0, 0)` (quiescent for `shear_rate = 0`). It
/// satisfies no-slip on the wall by itself.
#[derive(Clone, Copy, Debug)]
pub struct FarField {
    pub shear_rate: f64,
}

impl FarField {
    #[inline]
    pub fn velocity(&self, x: V3) -> V3 {
        [self.shear_rate * x[2], 0.0, 0.0]
    }
}

/// Numerical settings of the mobility solve.
#[derive(Clone, Copy, Debug)]
pub struct MobilityOptions {
    pub gmres: GmresOptions,
    pub near: NearSingular,
    /// Wielandt deflation of the normal's eigenvalue (seed eq. 6). Off by default: GMRES does
    /// not need the eigenvalue 1 moved, and the right-hand-side correction is exact only in the
    /// continuum (`<n, b> = 0`); with it on, Brenner's lambda at h/a = 1.0453 (graded level 8)
    /// is off by 2.7% instead of 0.04% (measured).
    pub deflate: bool,
}

impl Default for MobilityOptions {
    fn default() -> Self {
        MobilityOptions {
            gmres: GmresOptions::default(),
            near: NearSingular::default(),
            deflate: true,
        }
    }
}

/// Rigid motion of one cell.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidMotion {
    pub velocity: V3,
    pub angular_velocity: V3,
}

/// The result of a mobility solve (units of the inputs; viscosity 1).
#[derive(Clone, Debug)]
pub struct MobilitySolution {
    pub motions: Vec<RigidMotion>,
    /// The double-layer density, 3 values per element, cells in order.
    pub density: Vec<f64>,
    pub gmres: GmresOutcome,
}

impl MobilitySolution {
    /// Velocities and angular velocities of the cells.
    pub fn velocities(&self) -> (Vec<V3>, Vec<V3>) {
        self.motions
            .iter()
            .map(|m| (m.velocity, m.angular_velocity))
            .unzip()
    }
}

pub use crate::linalg::SolveError;

/// Offsets of each surface's elements in the global element numbering.
pub fn offsets(surfaces: &[Surface]) -> Vec<usize> {
    let mut off = vec![0];
    for s in surfaces {
        off.push(off.last().unwrap() + s.len());
    }
    off
}

/// The dense discretisation of `1/2 - K` on all surfaces, with singularity subtraction on
/// each surface's own elements. Row `3 t + j` (target element `t`, component `j`), column
/// `3 s + i`. Assembled in parallel over target elements.
pub fn assemble_double_layer(
    surfaces: &[Surface],
    domain: Domain,
    near: NearSingular,
) -> DenseOperator {
    let off = offsets(surfaces);
    let ne = *off.last().unwrap();
    let n = 3 * ne;
    let mut op = DenseOperator::zeros(n);
    let owner: Vec<usize> = (0..surfaces.len())
        .flat_map(|c| std::iter::repeat_n(c, surfaces[c].len()))
        .collect();
    op.a.par_chunks_mut(3 * n)
        .enumerate()
        .for_each(|(t, rows)| {
            let ct = owner[t];
            let x = surfaces[ct].elements[t - off[ct]].centre;
            let mut diag = [[0.0; 3]; 3];
            for (cs, surf) in surfaces.iter().enumerate() {
                for (e, g) in surf.elements.iter().enumerate() {
                    let s = off[cs] + e;
                    if s == t {
                        continue;
                    }
                    let blk = integrate_element(&surf.mesh, e, g, x, domain, near, &|y, ny| {
                        double_layer(domain, x, y, ny)
                    });
                    for j in 0..3 {
                        for i in 0..3 {
                            rows[j * n + 3 * s + i] = -blk[j][i];
                            if cs == ct {
                                diag[j][i] += blk[j][i];
                            }
                        }
                    }
                }
            }
            for j in 0..3 {
                for i in 0..3 {
                    rows[j * n + 3 * t + i] = diag[j][i];
                }
            }
        });
    op
}

/// `1/2 - K + P - (deflation) + (lubrication)`: the completed double-layer operator of the
/// mobility problem.
///
/// Lubrication loads `L = -R P q` (see [`crate::forces::lubrication`]) depend on the unknown
/// motions, so their Stokeslet and rotlet fields `-sum_p [G L_p + R T_p] / (8 pi)` move from the
/// right-hand side into the operator: the resistance is then implicit, exact for the
/// discretised mobility, and stable for any step.
pub struct MobilityOperator<'a> {
    pub surfaces: &'a [Surface],
    pub double_layer: &'a dyn LinearOperator,
    pub deflate: bool,
    pub lubrication: Option<(&'a Lubrication, Domain)>,
    offsets: Vec<usize>,
}

impl<'a> MobilityOperator<'a> {
    pub fn new(
        surfaces: &'a [Surface],
        double_layer: &'a dyn LinearOperator,
        deflate: bool,
    ) -> Self {
        MobilityOperator {
            surfaces,
            double_layer,
            deflate,
            lubrication: None,
            offsets: offsets(surfaces),
        }
    }

    /// The same operator with implicit lubrication between the given pairs.
    pub fn with_lubrication(mut self, lubrication: &'a Lubrication, domain: Domain) -> Self {
        if !lubrication.is_empty() {
            self.lubrication = Some((lubrication, domain));
        }
        self
    }

    /// Rigid motion `P q` of every cell.
    pub fn motions(&self, q: &[f64]) -> Vec<RigidMotion> {
        self.surfaces
            .iter()
            .enumerate()
            .map(|(c, s)| {
                let (velocity, angular_velocity) =
                    s.rigid_fit(&q[3 * self.offsets[c]..3 * self.offsets[c + 1]]);
                RigidMotion {
                    velocity,
                    angular_velocity,
                }
            })
            .collect()
    }

    /// `y -= sum_p [G L_p + R T_p] / (8 pi)` for the lubrication loads of the motions `P x`.
    fn apply_lubrication(&self, x: &[f64], y: &mut [f64]) {
        let Some((lub, domain)) = self.lubrication else {
            return;
        };
        let m = self.motions(x);
        let u: Vec<V3> = m.iter().map(|m| m.velocity).collect();
        let w: Vec<V3> = m.iter().map(|m| m.angular_velocity).collect();
        let (f, t) = lub.loads(&u, &w);
        let cells = lub.cells();
        let targets: Vec<V3> = self
            .surfaces
            .iter()
            .flat_map(|s| s.elements.iter().map(|g| g.centre))
            .collect();
        y.par_chunks_mut(3).zip(&targets).for_each(|(yt, &xt)| {
            for &p in &cells {
                let c = self.surfaces[p].centre;
                let g = matvec(&velocity_tensor(domain, xt, c), f[p]);
                let r = matvec(&rotlet(domain, xt, c), t[p]);
                for i in 0..3 {
                    yt[i] -= (g[i] + r[i]) / (8.0 * PI);
                }
            }
        });
    }

    /// For each cell: its index range in the unknowns, `P q` sampled there, and the deflation
    /// coefficient `(1/2) <n, q> / <n, n>` (0 without deflation).
    fn for_each_rigid(
        &self,
        q: &[f64],
        mut f: impl FnMut(std::ops::Range<usize>, &Surface, &[f64], f64),
    ) {
        for (c, surf) in self.surfaces.iter().enumerate() {
            let r = 3 * self.offsets[c]..3 * self.offsets[c + 1];
            let qc = &q[r.clone()];
            let defl = if self.deflate {
                0.5 * surf.flux(qc) / surf.normal_norm()
            } else {
                0.0
            };
            f(r, surf, &surf.rigid().project(qc), defl);
        }
    }

    /// The right-hand side correction of the deflation: `b - (1/2) w <n, b>`.
    fn deflate_rhs(&self, b: &mut [f64]) {
        if !self.deflate {
            return;
        }
        for (c, surf) in self.surfaces.iter().enumerate() {
            let r = 3 * self.offsets[c]..3 * self.offsets[c + 1];
            let bc = &mut b[r];
            let defl = 0.5 * surf.flux(bc) / surf.normal_norm();
            for (e, g) in surf.elements.iter().enumerate() {
                for i in 0..3 {
                    bc[3 * e + i] -= defl * g.normal[i];
                }
            }
        }
    }
}

/// The matrix of [`MobilityOperator`] without deflation or lubrication (as the
/// preconditioner's blocks are) from its inner operator's matrix `k`: `K (I - P) + P`, with
/// each cell's `P_c = B_c F_c` of rank 6 (rigid basis, rigid fit), so `K P` costs
/// `O(n^2)` instead of a product of `k` per column.
pub fn completed_matrix(surfaces: &[Surface], k: &faer::Mat<f64>) -> faer::Mat<f64> {
    let mut m = k.clone();
    let mut o = 0;
    for s in surfaces {
        let nc = 3 * s.len();
        let basis = s.rigid_basis();
        let fit = s.coefficient_matrix(|q| s.rigid_fit(q));
        let kp = (k.as_ref().subcols(o, nc) * &basis) * &fit;
        let p = &basis * &fit;
        for j in 0..nc {
            for i in 0..m.nrows() {
                m[(i, o + j)] -= kp[(i, j)];
            }
            for i in 0..nc {
                m[(o + i, o + j)] += p[(i, j)];
            }
        }
        o += nc;
    }
    m
}

impl LinearOperator for MobilityOperator<'_> {
    fn dim(&self) -> usize {
        self.double_layer.dim()
    }
    /// `y = (1/2 - K)(x - P x) + P x - deflation`. `(1/2 - K)` annihilates rigid motions in the
    /// continuum; applying it to `x - P x` makes the discrete operator do so exactly too, which
    /// extends the singularity subtraction (exact for the constant modes of each cell) to the
    /// rotations. The result is a consistent discretisation with an exact rigid-mode block.
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.apply_within(x, y, 0.0)
    }
    fn apply_within(&self, x: &[f64], y: &mut [f64], accuracy: f64) {
        let mut z = x.to_vec();
        let mut parts = Vec::with_capacity(self.surfaces.len());
        self.for_each_rigid(x, |r, _, v, d| {
            for (zi, vi) in z[r.clone()].iter_mut().zip(v) {
                *zi -= vi;
            }
            parts.push((r, v.to_vec(), d));
        });
        self.double_layer.apply_within(&z, y, accuracy);
        // Rigid part and deflation act outside (1/2 - K): `(1/2 - K)(x - P x) + P x - d n`.
        for ((r, v, d), surf) in parts.into_iter().zip(self.surfaces) {
            for (e, g) in surf.elements.iter().enumerate() {
                for i in 0..3 {
                    y[r.start + 3 * e + i] += v[3 * e + i] - d * g.normal[i];
                }
            }
        }
        self.apply_lubrication(x, y);
    }
}

/// Right-hand side `u_inf + sum_p [G F_p + R L_p] / (8 pi)` at every collocation point.
pub fn rhs(
    surfaces: &[Surface],
    domain: Domain,
    far: FarField,
    forces: &[V3],
    torques: &[V3],
) -> Vec<f64> {
    let targets: Vec<V3> = surfaces
        .iter()
        .flat_map(|s| s.elements.iter().map(|g| g.centre))
        .collect();
    // The forces' Stokeslets (or Blake) by the vectorised direct sum of `leuko-fmm`, which has
    // the same normalisation `G F / (8 pi)`: weight and buoyancy load every cell, and the
    // scalar Blake tensor per (target, cell) was a tenth of a many-cell evaluation.
    let loaded: Vec<usize> = (0..surfaces.len())
        .filter(|&p| forces[p] != [0.0; 3])
        .collect();
    let mut b = if loaded.is_empty() {
        vec![0.0; 3 * targets.len()]
    } else {
        let centres: Vec<V3> = loaded.iter().map(|&p| surfaces[p].centre).collect();
        let f: Vec<f64> = loaded.iter().flat_map(|&p| forces[p]).collect();
        leuko_fmm::direct::direct(
            leuko_fmm::KernelKind::Stokeslet,
            domain == Domain::Wall,
            &centres,
            None,
            Some(&targets),
            &f,
        )
    };
    b.par_chunks_mut(3).zip(&targets).for_each(|(bt, &x)| {
        let mut u = far.velocity(x);
        // Torques that are exactly zero are skipped: most cells carry none, and the wall
        // rotlet (a Blake gradient) is costly.
        for (p, s) in surfaces.iter().enumerate() {
            if torques[p] != [0.0; 3] {
                let r = matvec(&rotlet(domain, x, s.centre), torques[p]);
                u = add(u, scale(r, 1.0 / (8.0 * PI)));
            }
        }
        for i in 0..3 {
            bt[i] += u[i];
        }
    });
    b
}

/// Solve the mobility problem with a given double-layer operator (dense or FMM).
pub fn solve_with(
    surfaces: &[Surface],
    double_layer: &dyn LinearOperator,
    domain: Domain,
    far: FarField,
    forces: &[V3],
    torques: &[V3],
    opts: &MobilityOptions,
) -> Result<MobilitySolution, SolveError> {
    let none = Lubrication::default();
    solve_lubricated(
        surfaces,
        double_layer,
        domain,
        far,
        forces,
        torques,
        &none,
        opts,
    )
}

/// [`solve_with`] with implicit lubrication between near-touching pairs; `forces` and
/// `torques` are the known loads (the lubrication loads follow from the motions, see
/// [`Lubrication::loads`]).
#[allow(clippy::too_many_arguments)]
pub fn solve_lubricated(
    surfaces: &[Surface],
    double_layer: &dyn LinearOperator,
    domain: Domain,
    far: FarField,
    forces: &[V3],
    torques: &[V3],
    lubrication: &Lubrication,
    opts: &MobilityOptions,
) -> Result<MobilitySolution, SolveError> {
    solve_preconditioned(
        surfaces,
        double_layer,
        domain,
        far,
        forces,
        torques,
        lubrication,
        None,
        None,
        opts,
    )
}

/// [`solve_lubricated`] with a right preconditioner (an approximate inverse of the completed
/// operator, see [`crate::linalg::precondition`]) and an initial guess for the density (a
/// previous step's; used if its length fits).
#[allow(clippy::too_many_arguments)]
pub fn solve_preconditioned(
    surfaces: &[Surface],
    double_layer: &dyn LinearOperator,
    domain: Domain,
    far: FarField,
    forces: &[V3],
    torques: &[V3],
    lubrication: &Lubrication,
    preconditioner: Option<&dyn LinearOperator>,
    initial: Option<&[f64]>,
    opts: &MobilityOptions,
) -> Result<MobilitySolution, SolveError> {
    let op = MobilityOperator::new(surfaces, double_layer, opts.deflate)
        .with_lubrication(lubrication, domain);
    let mut b = rhs(surfaces, domain, far, forces, torques);
    op.deflate_rhs(&mut b);
    let mut q = initial_guess(initial, b.len());
    let outcome = gmres_preconditioned(&op, preconditioner, &b, &mut q, opts.gmres);
    outcome.check(&q, opts.gmres.tolerance)?;
    Ok(MobilitySolution {
        motions: op.motions(&q),
        density: q,
        gmres: outcome,
    })
}

/// Solve the mobility problem with the dense operator (viscosity 1: forces and torques in units
/// of `mu` times the velocity and length units).
pub fn solve(
    surfaces: &[Surface],
    domain: Domain,
    far: FarField,
    forces: &[V3],
    torques: &[V3],
    opts: &MobilityOptions,
) -> Result<MobilitySolution, SolveError> {
    let k = assemble_double_layer(surfaces, domain, opts.near);
    solve_with(surfaces, &k, domain, far, forces, torques, opts)
}
