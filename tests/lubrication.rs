//! Lubrication: two rigid spheres pushed together approach at the speed of the two-sphere
//! lubrication law (Jeffrey & Onishi 1984, REFERENCES.md) at small gaps, and never overlap.

use leuko::reference::{jeffrey_onishi_squeeze, two_sphere_squeeze};
use leuko::scene::Scene;
use leuko::simulation::Simulation;
use leuko::summary::Summary;
use std::f64::consts::PI;

/// Approach speeds of two unit spheres at gap `xi` pushed together by unit forces: mesh only,
/// and with lubrication.
fn approach(level: usize, xi: f64) -> (f64, f64) {
    let (plain, lubricated) = two_sphere_squeeze(level, xi);
    (1.0 / (6.0 * PI * plain), 1.0 / (6.0 * PI * lubricated))
}

#[test]
fn approach_speed_follows_the_lubrication_law() {
    // The error is the mesh's own resistance beyond its value at the cut-off: bounded, so it
    // vanishes relative to the 1/(4 xi) singularity as the gap closes.
    println!("| level | gap / a | BIEM only | BIEM + lubrication | Jeffrey-Onishi | error |");
    println!("|---|---|---|---|---|---|");
    for level in [4, 6] {
        let mut last = f64::INFINITY;
        for xi in [0.01, 0.003, 0.001] {
            let exact = 1.0 / (6.0 * PI * jeffrey_onishi_squeeze(xi));
            let (plain, v) = approach(level, xi);
            let err = v / exact - 1.0;
            println!("| {level} | {xi} | {plain:.3e} | {v:.3e} | {exact:.3e} | {err:+.3} |");
            assert!(err.abs() < 0.15, "level {level} gap {xi}: {v} vs {exact}");
            assert!(err.abs() < last, "the error must shrink as the gap closes");
            last = err.abs();
        }
    }
}

#[test]
fn spheres_pushed_together_settle_at_the_colloidal_balance() {
    // Two rigid 5 um spheres pressed together by 20 pN: they close in, never overlap, and stop
    // where the colloidal repulsion balances the push: gap = ln(1 + F0 / F) / tau. (Held
    // longer, the pair slides apart sideways: with fixed pushing forces and a repulsion along
    // the line of centres, the aligned state is unstable, and round-off seeds the offset
    // after about a second.)
    let scene = Scene::parse(
        r#"
        name = "squeeze"
        [flow]
        viscosity_pa_s = 1e-3
        shear_rate_per_s = 0.0
        wall = false
        [numerics]
        mesh_level = 4
        [forces]
        gravity_m_per_s2 = 0.0
        [time]
        duration_s = 0.4
        dt_max_s = 0.05
        [[cells]]
        radius_um = 5.0
        center_um = [-5.5, 0.0, 0.0]
        force_pn = [20.0, 0.0, 0.0]
        [[cells]]
        radius_um = 5.0
        center_um = [5.5, 0.0, 0.0]
        force_pn = [-20.0, 0.0, 0.0]
        "#,
    )
    .unwrap();
    let sim = Simulation::from_scene(&scene).unwrap();
    let mut summary = Summary::new(&scene.name, 0);
    sim.run(&mut [&mut summary]).unwrap();
    summary.finish();
    let gaps: Vec<f64> = summary.cells[0]
        .position_um
        .iter()
        .zip(&summary.cells[1].position_um)
        .map(|(a, b)| b[0] - a[0] - 10.0)
        .collect();
    let min = gaps.iter().cloned().fold(f64::INFINITY, f64::min);
    let last = *gaps.last().unwrap();
    let expected = (1.0f64 + 50.0 / 20.0).ln() * 0.050; // um (defaults F0 = 50 pN, 50 nm)
    println!("gap: start 1.0 um, min {min:.4e} um, final {last:.4e} um, balance {expected:.4e} um");
    assert!(min > 0.0);
    assert!((last / expected - 1.0).abs() < 1e-3, "{last} vs {expected}");
    // Monotone approach: lubrication damps, nothing overshoots.
    assert!(gaps.windows(2).all(|w| w[1] <= w[0] + 1e-9));
}
