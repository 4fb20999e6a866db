//! `leuko`: deformable white blood cells rolling and colliding in a shear flow over a no-slip
//! wall, by the completed double layer boundary integral method.

pub use leuko_fmm as fmm;

pub mod adhesion;
pub mod batch;
pub mod bench;
pub mod bie;
pub mod chart;
pub mod cli;
pub mod deformation;
pub mod forces;
pub mod geometry;
pub mod green;
pub mod linalg;
pub mod mobility;
pub mod output;
pub mod reference;
pub mod rolling;
pub mod scene;
pub mod simulation;
pub mod summary;
pub mod traction;
