//! Gravity and buoyancy.

/// Buoyant weight `(rho_cell - rho_fluid) (4/3) pi a^3 g` in pN (positive: the cell sinks),
/// for a radius in um, densities in kg/m^3 and `g` in m/s^2. A 5 um cell of 1.05 g/cc in
/// water weighs 0.257 pN.
pub fn buoyant_weight_pn(radius_um: f64, rho_cell: f64, rho_fluid: f64, g: f64) -> f64 {
    let volume_m3 = 4.0 / 3.0 * std::f64::consts::PI * (radius_um * 1e-6).powi(3);
    (rho_cell - rho_fluid) * volume_m3 * g * 1e12
}
