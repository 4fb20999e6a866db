//! Krylov solvers and small dense helpers.

pub mod gmres;

pub use gmres::{gmres, GmresOptions, GmresOutcome, SolveError};
