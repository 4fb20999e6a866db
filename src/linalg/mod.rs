//! Krylov solvers and small dense helpers.

pub mod gmres;

pub use gmres::{gmres, GmresOptions, GmresOutcome, SolveError};
pub mod precondition;

pub use precondition::{
    gmres_preconditioned, initial_guess, BlockInverse, BlockPreconditioner, GroupInverse,
    GroupedPreconditioner,
};
