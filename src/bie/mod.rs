//! Boundary integral operators on cell surfaces: element quadrature (regular, near-singular,
//! singular) and the operators built from it.

pub mod far_field;
pub mod operator;
pub mod quadrature;
pub mod rigid;
pub mod surface;

pub use operator::{to_matrix, DenseOperator, LinearOperator};
pub use quadrature::{
    integrate_element, integrate_element_cached, integrate_element_with, integrate_image,
    integrate_singular, integrate_singular_at, NearSingular, Pieces,
};
pub use rigid::RigidModes;
pub use surface::Surface;
