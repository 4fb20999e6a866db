//! Time stepping: rigid motion over many steps, approach to the wall, and elastic cells.

use leuko::reference::{brenner_lambda, FREE_IN_SHEAR};
use leuko::scene::Scene;
use leuko::simulation::{Observer, RunError, Simulation, StepReport};

#[derive(Default)]
struct Record(Vec<StepReport>);
impl Observer for Record {
    fn observe(&mut self, r: &StepReport) {
        self.0.push(r.clone());
    }
}

fn sim(text: &str) -> Simulation {
    Simulation::from_scene(&Scene::parse(text).expect("valid scene")).expect("runnable scene")
}

/// A force-free rigid sphere in wall shear keeps its height and moves at the exact freely
/// suspended velocity over many steps (h/a = 3.7622: U = 0.9943 shear h, Omega = 0.4972 shear).
#[test]
fn rigid_sphere_in_wall_shear_keeps_height_and_exact_velocity() {
    let (h, u_exact, w_exact) = FREE_IN_SHEAR[1];
    let s = sim(&format!(
        "name = 't'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\n[numerics]\nmesh_level = 4\n\
         [time]\nduration_s = 0.2\ndt_max_s = 0.005\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, {}]\n",
        5.0 * h
    ));
    let mut rec = Record::default();
    s.run(&mut [&mut rec]).unwrap();
    assert!(rec.0.len() > 40, "{} steps", rec.0.len());
    for r in &rec.0 {
        let c = &r.cells[0];
        assert!(
            (c.position_um[2] - 5.0 * h).abs() < 1e-9,
            "height drifted to {}",
            c.position_um[2]
        );
        let u = c.velocity_um_per_s[0] / (100.0 * 5.0 * h);
        let w = c.angular_velocity_rad_per_s[1] / 100.0;
        assert!(
            (u - u_exact).abs() < 2e-3 * u_exact,
            "U/(shear h) = {u}, exact {u_exact}"
        );
        assert!(
            (w - w_exact).abs() < 2e-3 * w_exact,
            "Omega/shear = {w}, exact {w_exact}"
        );
        // Heun on a constant velocity is exact: x = U t.
        assert!(
            (c.position_um[0] - c.velocity_um_per_s[0] * r.time_s).abs()
                < 1e-9 * (1.0 + c.position_um[0])
        );
    }
}

/// A sphere pushed towards the wall approaches with Brenner's mobility `1 / lambda(h)` and never
/// reaches it (mesh level 8, graded automatically as the gap closes; level 6 is off by 1.5% at a
/// gap of 0.13 a).
#[test]
fn sphere_approaching_the_wall_follows_brenner() {
    // F = 6 pi mu a U_s with U_s = 5 um/s = 1 radius per second.
    let f = 6.0 * std::f64::consts::PI * 1e-3 * 5e-6 * 5e-6 * 1e12;
    let s = sim(&format!(
        "name = 'approach'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 0.0\n[numerics]\nmesh_level = 8\n\
         [time]\nduration_s = 3.2\ndt_max_s = 0.1\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 10.0]\nforce_pn = [0.0, 0.0, -{f}]\n"
    ));
    let mut rec = Record::default();
    s.run(&mut [&mut rec]).unwrap();
    let mut last_gap = f64::INFINITY;
    for r in &rec.0 {
        let c = &r.cells[0];
        let h = c.position_um[2] / 5.0;
        let expect = -5.0 / brenner_lambda(h);
        assert!(
            (c.velocity_um_per_s[2] - expect).abs() < 1e-2 * expect.abs(),
            "h/a = {h}: v = {}, Brenner {expect}",
            c.velocity_um_per_s[2]
        );
        assert!(
            c.wall_gap_um > 0.0 && c.wall_gap_um < last_gap,
            "gap {} after {last_gap}",
            c.wall_gap_um
        );
        last_gap = c.wall_gap_um;
    }
    assert!(
        last_gap < 0.16 * 5.0,
        "the sphere should have come within 0.16 a: gap {last_gap} um"
    );
}

/// A run that cannot continue stops with a diagnosis naming the cell and the wall.
#[test]
fn pushing_into_the_wall_stops_with_a_diagnosis() {
    let s = sim("name = 'crash'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 0.0\n[numerics]\nmesh_level = 3\n\
                 [time]\nduration_s = 100.0\ndt_max_s = 1.0\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 7.0]\nforce_pn = [0.0, 0.0, -50.0]\n");
    match s.run(&mut []) {
        Err(RunError::StepTooSmall { reason, .. }) => assert!(
            reason.contains("cells[0]") && reason.contains("wall"),
            "{reason}"
        ),
        other => panic!("expected a step-size failure, got {other:?}"),
    }
}

fn elastic_free_space(modulus_pa: f64, dt_max_s: f64, extra_time: &str) -> Simulation {
    sim(&format!(
        "name = 'elastic'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\nwall = false\n[numerics]\nmesh_level = 4\n\
         [time]\nduration_s = 0.03\ndt_max_s = {dt_max_s}\n{extra_time}\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 0.0]\nshear_modulus_pa = {modulus_pa}\n"
    ))
}

/// Small deformation in free shear: the traction on a sphere is `5 mu E . n`, a constant stress,
/// so linear elasticity gives `D = (L - B)/(L + B) = (5/4) Ca` (Ca = mu shear / G), for any Poisson
/// ratio. The relaxation lag (tau = mu/G against the rotation of the quadrupole at 2 Omega =
/// shear) reduces it by `1/sqrt(1 + Ca^2)` and turns the long axis to `45 - atan(Ca)/2` degrees.
#[test]
fn elastic_sphere_in_free_shear_matches_small_deformation_theory() {
    let ca: f64 = 0.05;
    let s = elastic_free_space(1e-3 * 100.0 / ca, 0.001, "");
    let mut rec = Record::default();
    s.run(&mut [&mut rec]).unwrap();
    let c = &rec.0.last().unwrap().cells[0];
    let d = (1.0 - c.aspect_ratio) / (1.0 + c.aspect_ratio);
    let d_theory = 1.25 * ca / (1.0 + ca * ca).sqrt();
    let angle_theory = 45.0 - 0.5 * ca.atan().to_degrees();
    println!(
        "D = {d:.5} (theory {d_theory:.5}), angle {:.2} (theory {angle_theory:.2})",
        c.orientation_deg
    );
    assert!(
        (d - d_theory).abs() < 0.05 * d_theory,
        "D = {d}, theory {d_theory}"
    );
    assert!(
        (c.orientation_deg - angle_theory).abs() < 1.0,
        "angle {}",
        c.orientation_deg
    );
}

/// Explicit deformation updates are stable below `dt = 2 tau` and unstable above (tau = mu/G);
/// the default exponential update is stable at any step.
#[test]
fn explicit_deformation_step_limit_is_two_relaxation_times() {
    let g = 2.0; // Pa: tau = 5e-4 s
    let tau = 1e-3 / g;
    let run = |dt: f64, update: &str| {
        let mut s = elastic_free_space(
            g,
            dt,
            &format!("deformation = '{update}'\nscheme = 'euler'\ndt_min_s = {dt}"),
        );
        // Hold the step fixed: lift the adaptive cap at tau / 2.
        s.stepping.deformation_cfl = 10.0;
        let mut rec = Record::default();
        let ok = s.run(&mut [&mut rec]).is_ok();
        let a: Vec<f64> = rec.0.iter().map(|r| r.cells[0].aspect_ratio).collect();
        (ok, a)
    };
    let (ok, stable) = run(1.6 * tau, "explicit");
    assert!(ok && stable.last().unwrap().is_finite());
    let spread = |a: &[f64]| {
        a.iter()
            .rev()
            .take(4)
            .fold(0.0f64, |m, v| m.max((v - a[a.len() - 1]).abs()))
    };
    assert!(
        spread(&stable) < 1e-3,
        "1.6 tau should settle: {:?}",
        &stable[stable.len() - 5..]
    );
    let (_, unstable) = run(2.4 * tau, "explicit");
    let bad = unstable.iter().any(|a| !a.is_finite() || *a < 0.5);
    assert!(
        bad || spread(&unstable) > 1e-2,
        "2.4 tau should blow up: {:?}",
        &unstable[unstable.len().saturating_sub(5)..]
    );
    let (ok, exp) = run(2.4 * tau, "exponential");
    assert!(
        ok && spread(&exp) < 1e-3,
        "exponential update at 2.4 tau: {:?}",
        &exp[exp.len() - 5..]
    );
}
