//! `leuko-fmm`: Stokes and Laplace point kernels and a kernel-independent fast multipole
//! method (Ying, Biros & Zorin 2004) in free space and above a no-slip plane wall. It knows
//! nothing about cells: points and densities in, potentials out.
//!
//! Conventions used throughout (viscosity 1, `r = x - y` from source `y` to target `x`, sums
//! over sources with the self pair skipped):
//! - Stokeslet velocity `u = (I/r + r r^T / r^3) f / (8 pi)`;
//! - Stokes double layer `u_i = -(3 / (4 pi)) r_i r_j r_k / r^5 q_j n_k`;
//! - Laplace `u = q / (4 pi r)`;
//! - Stokeslet traction at targets with normal `n` (adjoint double layer)
//!   `t_i = T_ijk(x, y) n_k f_j / (8 pi) = -(3 / (4 pi)) r_i (r.f)(r.n) / r^5`;
//! - with the wall at `z = 0`: the Blake (1971) counterparts (see [`green`]).
//!
//! Entry points: [`Fmm::new`] / [`Fmm::with_target_normals`] (plan once), [`Fmm::evaluate`] (many times), [`direct::direct`]
//! (the O(N M) sum with the same kernels), [`cli`] (the `leuko fmm` command).

pub mod checked;
pub mod cli;
pub mod direct;
pub mod fft;
pub mod fmm;
pub mod green;
pub mod kernel;
pub mod memory;
pub mod npy;
pub mod ops;
pub mod tree;

#[cfg(test)]
mod test_rng;

pub use checked::CheckedFmm;
pub use fmm::{order_for_digits, Fmm, FmmError, FmmOptions, KernelKind, NearPrecision};
