//! `leuko-fmm`: Stokes and Laplace point kernels and (later) a kernel-independent fast multipole
//! method above a no-slip plane wall. It knows nothing about cells: points and densities in,
//! potentials out.
//!
//! Conventions used throughout (viscosity 1, `r = x - y` from source `y` to target `x`):
//! - Stokeslet velocity `u = (I/r + r r^T / r^3) f / (8 pi)`;
//! - Stokes double layer `u_i = -(3 / (4 pi)) r_i r_j r_k / r^5 q_j n_k`;
//! - Laplace `u = q / (4 pi r)`.

pub mod green;
