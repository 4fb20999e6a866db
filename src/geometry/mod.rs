//! Cell surface geometry: QUAD9 meshes and the quadrature rules on them.

pub mod mesh;
pub mod quadrature;
pub mod shape;
pub mod vec3;

pub use mesh::{Mesh, SurfacePoint};
pub use quadrature::{gauss_legendre, GaussRule};
