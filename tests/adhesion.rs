//! Adhesion: bond kinetics by Monte Carlo against their rates, the binding window resolved by
//! the step, the mobility map against direct solves, and the contact laws.

use leuko::adhesion::contact::Hertz;
use leuko::adhesion::kinetics::{Kinetics, RateLaw};
use leuko::adhesion::{stream, AdhesionModel, Bond, CellReceptors, Pose};
use leuko::scene::Scene;
use leuko::simulation::Simulation;
use nalgebra::{UnitQuaternion, Vector3};

/// The seed's parameters, nondimensional (a = 5 um, shear 100/s, mu = 1 mPa s).
fn seed_model() -> AdhesionModel {
    let scene =
        Scene::parse(&std::fs::read_to_string("cases/fig8_rolling_rigid.toml").unwrap()).unwrap();
    AdhesionModel::of(
        scene.adhesion.as_ref().unwrap(),
        leuko::scene::Units::of(&scene),
    )
}

/// One receptor pointing down, at the contact pose.
fn one_receptor(m: &AdhesionModel) -> (CellReceptors, Pose) {
    let cell = CellReceptors {
        directions: vec![[0.0, 0.0, -1.0]],
        hertz: Hertz::rigid(1.0 + m.cell_roughness),
    };
    let pose = Pose {
        centre: [0.0, 0.0, 1.0 + m.contact_gap()],
        orientation: UnitQuaternion::identity(),
    };
    (cell, pose)
}

/// A bond held at constant force lives `1 / k_r(F)` on average, exponentially distributed
/// (Bell 1978). 4000 lifetimes: the mean's standard error is 1.6%; tolerance 6%.
#[test]
fn bond_lifetime_under_constant_force_is_one_over_k_r() {
    let mut m = seed_model();
    // No formation: only the held bond's rupture is timed.
    m.kinetics.k_f0 = 0.0;
    let (cell, pose) = one_receptor(&m);
    let kin = m.kinetics;
    for force_pn in [0.0, 50.0, 200.0] {
        // Stretch by delta = F / sigma: anchor below the tip by lambda + delta.
        let delta = force_pn / 2.5 / kin.sigma;
        let tip = m.tip(&pose, &cell.hertz, 0.0, cell.directions[0]);
        let anchor = [tip[0], tip[1], tip[2] - m.rest_length - delta];
        let k = kin.k_r(delta);
        let dt = 0.01 / k;
        let mut bonds = m.unbonded(&cell, stream(3, 1));
        let mut lifetimes = Vec::new();
        while lifetimes.len() < 4000 {
            bonds.bonds = vec![Bond {
                receptor: 0,
                anchor,
                site: None,
            }];
            bonds.bonded[0] = true;
            let mut t = 0.0;
            while !bonds.bonds.is_empty() {
                t += dt;
                m.react(&pose, &cell, &mut bonds, &mut [], dt);
            }
            lifetimes.push(t);
        }
        let n = lifetimes.len() as f64;
        // Geometric distribution of whole steps: mean dt / (1 - exp(-k dt)).
        let expected = dt / (1.0 - (-k * dt).exp());
        let mean = lifetimes.iter().sum::<f64>() / n;
        assert!(
            (mean / expected - 1.0).abs() < 0.06,
            "F = {force_pn} pN: mean lifetime {mean} vs 1/k_r = {}",
            1.0 / k
        );
        let survive = lifetimes.iter().filter(|&&t| t > expected).count() as f64 / n;
        assert!(
            (survive - (-1.0f64).exp()).abs() < 0.03,
            "F = {force_pn} pN: survival at the mean {survive}, exponential 0.368"
        );
    }
}

/// A receptor held at a fixed stretch flips between bonded and free; the time fractions obey
/// detailed balance, `P_bound / P_free = k_f / k_r = (k_f0 / k_r0) exp(-sigma delta^2 / 2kT)`,
/// for both rate laws. ~2000 transitions: tolerance 10%.
#[test]
fn bound_fraction_obeys_detailed_balance() {
    let base = seed_model();
    for law in [
        RateLaw::Bell,
        RateLaw::Dembo {
            sigma_ts: 0.5 * base.kinetics.sigma,
        },
    ] {
        let mut m = base.clone();
        m.kinetics = Kinetics {
            law,
            // Comparable rates, so both states are visited often.
            k_f0: 0.5,
            k_r0: 0.2,
            ..base.kinetics
        };
        let (cell, mut pose) = one_receptor(&m);
        // Lift the cell so a new bond starts 0.6 windows from its rest length.
        let delta = 0.6 * m.kinetics.window();
        pose.centre[2] += delta;
        let expected = m.kinetics.k_f(delta) / m.kinetics.k_r(delta);
        let boltzmann = m.kinetics.k_f0 / m.kinetics.k_r0
            * (-m.kinetics.sigma * delta * delta / (2.0 * m.kinetics.kt)).exp();
        assert!((expected / boltzmann - 1.0).abs() < 1e-12);
        let mut bonds = m.unbonded(&cell, stream(4, 1));
        let dt = 0.01;
        let (mut bound, mut free) = (0.0, 0.0);
        for _ in 0..2_000_000 {
            if bonds.bonds.is_empty() {
                free += dt
            } else {
                bound += dt
            }
            m.react(&pose, &cell, &mut bonds, &mut [], dt);
        }
        let ratio = bound / free;
        assert!(
            (ratio / expected - 1.0).abs() < 0.1,
            "{law:?}: bound/free {ratio} vs k_f/k_r {expected}"
        );
    }
}

/// The pitfall of REFERENCES.md: a step that does not resolve the sub-nanometre binding window
/// steps over binding chances. A cell rolling past ligands at a fixed motion: the formation
/// rate with the adaptive step equals the rate with a 10x smaller step (within the Poisson
/// error), and a fixed step of 100x the limit undercounts (the test can fail).
#[test]
fn formation_rate_does_not_depend_on_the_step() {
    let m = seed_model();
    let cell = CellReceptors {
        directions: m.place_receptors(1.0, &mut stream(5, 0)),
        hertz: Hertz::rigid(1.0 + m.cell_roughness),
    };
    // A free sphere at contact in shear: U = 0.65 h, Omega = 0.34 (nondimensional).
    let (u, w) = ([0.68, 0.0, 0.0], [0.0, 0.337, 0.0]);
    let rate = |factor: f64, fixed: Option<f64>| {
        let mut pose = Pose {
            centre: [0.0, 0.0, 1.0 + m.contact_gap()],
            orientation: UnitQuaternion::identity(),
        };
        let mut bonds = m.unbonded(&cell, stream(6, 1));
        let (mut t, mut formed) = (0.0, 0);
        while t < 250.0 {
            let dt = fixed.unwrap_or_else(|| factor * m.step_limit(&pose, &cell, &bonds, u, w));
            pose.centre[0] += u[0] * dt;
            pose.orientation =
                UnitQuaternion::from_scaled_axis(Vector3::from(w) * dt) * pose.orientation;
            let (f, _) = m.react(&pose, &cell, &mut bonds, &mut [], dt);
            formed += f;
            // Count formation events only: release at once.
            for b in std::mem::take(&mut bonds.bonds) {
                bonds.bonded[b.receptor] = false;
            }
            t += dt;
        }
        (formed as f64 / t, t)
    };
    let (r1, _) = rate(1.0, None);
    let (r01, _) = rate(0.1, None);
    let events = r1 * 250.0;
    assert!(events > 100.0, "too few events to compare: {events}");
    let sigma = (r1 / 250.0).sqrt() + (r01 / 250.0).sqrt();
    assert!(
        (r1 - r01).abs() < 3.0 * sigma,
        "formation rate {r1} with the adaptive step, {r01} with a 10x smaller one"
    );
    // A fixed step far beyond the limit (the window crossed in one step) misses chances.
    let coarse = 100.0
        * m.step_limit(
            &Pose {
                centre: [0.0, 0.0, 1.0 + m.contact_gap()],
                orientation: UnitQuaternion::identity(),
            },
            &cell,
            &m.unbonded(&cell, stream(6, 1)),
            u,
            w,
        );
    let (rc, _) = rate(1.0, Some(coarse));
    assert!(
        rc < 0.7 * r1,
        "a step of {coarse} should undercount: {rc} vs {r1}"
    );
    eprintln!("formation rate: adaptive {r1}, 10x smaller step {r01}, fixed {coarse}: {rc}");
}

/// A finite list of ligand sites: each site holds one bond. Three receptors at the bottom,
/// 5 nm apart, all within reach of one site: at most one bond with the site (and the bond's
/// anchor is the site), while with ligand in excess all three bind.
#[test]
fn a_finite_site_holds_one_bond() {
    let mut m = seed_model();
    let t = 0.001f64;
    let cell = CellReceptors {
        directions: vec![
            [0.0, 0.0, -1.0],
            [t.sin(), 0.0, -t.cos()],
            [0.0, t.sin(), -t.cos()],
        ],
        hertz: Hertz::rigid(1.0 + m.cell_roughness),
    };
    let pose = Pose {
        centre: [0.0, 0.0, 1.0 + m.contact_gap()],
        orientation: UnitQuaternion::identity(),
    };
    let most = |m: &AdhesionModel, sites: usize| {
        let mut bonds = m.unbonded(&cell, stream(9, 1));
        let mut taken = vec![false; sites];
        let mut most = 0;
        for _ in 0..2000 {
            m.react(&pose, &cell, &mut bonds, &mut taken, 0.01);
            most = most.max(bonds.bonds.len());
            if sites > 0 {
                assert_eq!(taken[0], !bonds.bonds.is_empty());
                if let Some(b) = bonds.bonds.first() {
                    assert!(b.anchor[0].abs() < 1e-15 && b.site == Some(0));
                }
            }
        }
        most
    };
    assert_eq!(most(&m, 0), 3, "ligand in excess: every receptor binds");
    m.ligands = leuko::adhesion::Ligands::Sites(vec![[0.0, 0.0]]);
    assert_eq!(most(&m, 1), 1, "one site, one bond");
}

fn scene(extra_cell: &str, adhesion: &str, shear: f64) -> Scene {
    Scene::parse(&format!(
        r#"
name = "adhesion test"
seed = 2
[flow]
viscosity_pa_s = 1.0e-3
shear_rate_per_s = {shear}
[numerics]
mesh_level = 8
[forces]
[adhesion]
{adhesion}
[time]
duration_s = 0.01
[[cells]]
radius_um = 5.0
center_um = [0.0, 0.0, 5.225]
{extra_cell}
"#
    ))
    .unwrap()
}

/// The mobility map is exact for linear Stokes flow: `v0` with an extra known force equals the
/// map's `v0 + M F` without it, to the GMRES tolerance.
#[test]
fn mobility_map_is_affine_in_the_loads() {
    let plain = Simulation::from_scene(&scene("", "", 100.0)).unwrap();
    let pushed = Simulation::from_scene(&scene(
        "force_pn = [3.0, -2.0, -5.0]\ntorque_pn_um = [1.0, 4.0, -2.0]",
        "",
        100.0,
    ))
    .unwrap();
    let floor = plain.adhesion.as_ref().unwrap().model.contact_gap();
    let a = plain.mobility_map(&plain.initial, floor).unwrap();
    let b = pushed.mobility_map(&pushed.initial, floor).unwrap();
    let f = pushed.cells[0].force;
    let t = pushed.cells[0].torque;
    let load = nalgebra::DVector::from_vec(vec![f[0], f[1], f[2], t[0], t[1], t[2]]);
    let predicted = &a.v0 + &a.m * load;
    let err = (&predicted - &b.v0).norm() / b.v0.norm();
    assert!(err < 1e-6, "map error {err}");
    // The force-free sphere in shear at h = 1.045 translates at 0.6536 h and spins at 0.3373
    // (REFERENCES.md at h = 1.0453), within the level-8 graded mesh's 1%.
    let h = 1.0 + floor;
    assert!(
        (a.v0[0] / h / 0.6536 - 1.0).abs() < 0.01,
        "U/h = {}",
        a.v0[0] / h
    );
    assert!((a.v0[4] / 0.3373 - 1.0).abs() < 0.01, "Omega = {}", a.v0[4]);
}

/// At rest (no shear, no bonds), a rigid cell sits on its microvilli with a contact force equal
/// to its buoyant weight; an elastic cell pushed down by F flattens to the Hertz radius
/// `(3 F R / 4 E*)^(1/3)`.
#[test]
fn contact_carries_the_load_with_the_hertz_radius() {
    let no_bonds = "k_f0_per_s = 1e-9";
    let sim = Simulation::from_scene(&scene("", no_bonds, 0.0)).unwrap();
    let mut summary = leuko::summary::Summary::new("t", 0);
    sim.run(&mut [&mut summary]).unwrap();
    let stats = summary.stats();
    let weight = leuko::forces::gravity::buoyant_weight_pn(5.0, 1050.0, 1000.0, 9.81);
    let force = stats[0].adhesion.as_ref().unwrap().mean_contact_force_pn;
    assert!(
        (force / weight - 1.0).abs() < 1e-6,
        "contact {force} pN vs weight {weight} pN"
    );
    let soft = Simulation::from_scene(&scene(
        "force_pn = [0.0, 0.0, -100.0]\nshear_modulus_pa = 508.0",
        no_bonds,
        0.0,
    ))
    .unwrap();
    let mut summary = leuko::summary::Summary::new("t", 0);
    soft.run(&mut [&mut summary]).unwrap();
    let last = summary.cells[0].contact_area_um2.last().copied().unwrap();
    let f = 100.0e-12 + weight * 1e-12;
    let e_star = 2.0 * 508.0 * 1.33 / (1.0 - 0.33f64 * 0.33);
    let r = 5.175e-6;
    let a_s = (3.0 * f * r / (4.0 * e_star)).cbrt() * 1e6;
    let area = std::f64::consts::PI * a_s * a_s;
    assert!(
        (last / area - 1.0).abs() < 0.02,
        "contact area {last} um^2 vs Hertz {area} um^2"
    );
}

/// Bonds deform the cell: the surface load of an adhesive elastic cell (fluid traction of the
/// traction map for the current bond and contact loads, the bonds as point loads, the contact
/// as Hertz pressure) balances the body force (the buoyant weight), so nothing is lost between the exterior problem and
/// the interior one; and the cell's shape responds (aspect ratio below 1).
#[test]
fn adhesive_elastic_load_is_balanced_and_deforms_the_cell() {
    let mut sc = scene(
        "shear_modulus_pa = 508.0",
        "k_f0_per_s = 36500.0\nr0_nm = 0.001",
        100.0,
    );
    sc.time.as_mut().unwrap().duration_s = 0.004;
    let sim = Simulation::from_scene(&sc).unwrap();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let mut summary = leuko::summary::Summary::new("t", 0);
    let (state, _) = sim.run_adhesive(&mut [&mut summary], &stop).unwrap();
    let bonds = state.bonds[0].bonds.len();
    assert!(bonds > 0, "the test needs bonds");
    let adh = sim.adhesion.as_ref().unwrap();
    let pose = Pose {
        centre: state.cells[0].centre,
        orientation: state.cells[0].orientation,
    };
    let hertz = adh.cells[0].hertz;
    let contact = [hertz.force(-adh.model.clearance(&pose, &hertz))];
    let floor = adh.model.contact_gap();
    let map = sim.mobility_map(&state, floor).unwrap();
    let load = &sim.surface_loads(&map, &state, &contact)[0];
    let reference = &sim.cells[0].elastic.as_ref().unwrap().map.reference;
    // The load is in the body frame.
    let (net, _) = reference.moments(load);
    let net = state.cells[0].orientation * Vector3::from(net);
    let pull: f64 = state.bonds[0]
        .bonds
        .iter()
        .map(|b| {
            let (_, f) =
                adh.model
                    .bond_force(&pose, &adh.cells[0], state.bonds[0].contact_radius, b);
            (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt()
        })
        .sum();
    // The surface balances the body force: net = minus the known load (the buoyant weight).
    let w = -sim.cells[0].force[2] + sim.forces.weight[0];
    let net = (net[0] * net[0] + net[1] * net[1] + (net[2] - w).powi(2)).sqrt();
    assert!(
        net < 1e-4 * pull,
        "net load {net} against bond forces {pull} ({bonds} bonds)"
    );
    let aspect = summary.cells[0].aspect_ratio.last().copied().unwrap();
    assert!(aspect < 0.9999, "the loaded cell stays spherical: {aspect}");
}
