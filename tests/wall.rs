//! A sphere near the no-slip wall against the exact bispherical results (REFERENCES.md).

use leuko::mobility::MobilityOptions;
use leuko::reference::{sphere_wall, BRENNER, FREE_IN_SHEAR, WALL_TABLE};

fn rel(a: f64, b: f64) -> f64 {
    (a - b) / b
}

/// Every resistance function within 1% for h/a >= 1.1 at mesh level 8 (384 elements), except
/// the weak coupling Tt, whose absolute error is compared with Tr's scale (Tt is 4e-4 at
/// h = 3.76 and 9e-6, given to two digits, at h = 10).
#[test]
fn resistance_functions_within_one_percent_at_level_8() {
    let opts = MobilityOptions::default();
    for row in &WALL_TABLE[1..] {
        let got = sphere_wall(row.h, 8, true, &opts).row;
        println!("h = {}: {got:?}", row.h);
        for (name, g, r) in [
            ("Ft", got.ft, row.ft),
            ("Tr", got.tr, row.tr),
            ("lambda", got.lambda, row.lambda),
            ("Tz", got.tz, row.tz),
            ("Fs", got.fs, row.fs),
            ("Ts", got.ts, row.ts),
        ] {
            assert!(
                rel(g, r).abs() < 0.01,
                "h = {}: {name} = {g}, exact {r} ({:+.2e})",
                row.h,
                rel(g, r)
            );
        }
        assert!(
            (got.tt - row.tt).abs() < 2e-4 * row.tr,
            "h = {}: Tt = {}, exact {}",
            row.h,
            got.tt,
            row.tt
        );
    }
}

/// The coupling Tt itself converges to 1% at level 12 where it is not negligible.
#[test]
fn translation_rotation_coupling_within_one_percent_at_level_12() {
    let opts = MobilityOptions::default();
    for row in &WALL_TABLE[1..3] {
        let got = sphere_wall(row.h, 12, true, &opts).row;
        assert!(
            rel(got.tt, row.tt).abs() < 0.01,
            "h = {}: Tt = {}, exact {}",
            row.h,
            got.tt,
            row.tt
        );
    }
}

#[test]
fn brenner_normal_approach_within_one_percent_at_level_8() {
    let opts = MobilityOptions::default();
    for (h, lambda) in BRENNER {
        let got = sphere_wall(h, 8, true, &opts).row.lambda;
        assert!(
            rel(got, lambda).abs() < 0.01,
            "h = {h}: lambda = {got}, exact {lambda}"
        );
    }
}

#[test]
fn freely_suspended_sphere_in_wall_shear() {
    let opts = MobilityOptions::default();
    for (h, u, w) in &FREE_IN_SHEAR[1..] {
        let got = sphere_wall(*h, 8, true, &opts);
        assert!(
            rel(got.free_velocity, *u).abs() < 0.01,
            "h = {h}: U/(shear h) = {}, exact {u}",
            got.free_velocity
        );
        assert!(
            rel(got.free_spin, *w).abs() < 0.01,
            "h = {h}: Omega/shear = {}, exact {w}",
            got.free_spin
        );
    }
}

/// Near contact (h/a = 1.0453, gap 0.045 a) needs the graded mesh (level 8) for 1% in the
/// resistance functions; the uniform mesh is off by 23% in lambda there at level 8 and still
/// by 9% at level 20 (README, convergence table).
#[test]
fn near_contact_needs_a_graded_mesh() {
    let opts = MobilityOptions::default();
    let row = WALL_TABLE[0];
    let got = sphere_wall(row.h, 8, true, &opts).row;
    for (name, g, r) in [
        ("Ft", got.ft, row.ft),
        ("Tr", got.tr, row.tr),
        ("lambda", got.lambda, row.lambda),
        ("Tz", got.tz, row.tz),
    ] {
        assert!(
            rel(g, r).abs() < 0.01,
            "{name} = {g}, exact {r} ({:+.2e})",
            rel(g, r)
        );
    }
    let uniform = sphere_wall(row.h, 8, false, &opts).row;
    assert!(
        rel(uniform.lambda, row.lambda).abs() > 0.1,
        "uniform mesh unexpectedly accurate"
    );
    let (_, u, w) = FREE_IN_SHEAR[0];
    let free = sphere_wall(row.h, 8, true, &opts);
    assert!(
        rel(free.free_velocity, u).abs() < 0.01 && rel(free.free_spin, w).abs() < 0.01,
        "{free:?}"
    );
}

/// Errors fall with the mesh level (the first speed-accuracy knob).
#[test]
fn wall_errors_fall_with_mesh_level() {
    let opts = MobilityOptions::default();
    let row = WALL_TABLE[1];
    let errs: Vec<f64> = [4, 8, 16]
        .iter()
        .map(|&l| {
            let g = sphere_wall(row.h, l, true, &opts).row;
            rel(g.lambda, row.lambda)
                .abs()
                .max(rel(g.ft, row.ft).abs())
                .max(rel(g.tr, row.tr).abs())
        })
        .collect();
    println!("max error at levels 4, 8, 16: {errs:?}");
    assert!(
        errs[1] < errs[0] / 3.0 && errs[2] < errs[1] / 3.0,
        "{errs:?}"
    );
}

/// Two spheres side by side above the wall, 30 radii apart, each recovers the single sphere:
/// the wall screens the Stokeslet, so the interaction decays like `d^-3` (here ~1e-4).
#[test]
fn two_distant_spheres_above_the_wall_recover_the_single_sphere() {
    use leuko::bie::Surface;
    use leuko::green::Domain;
    use leuko::mobility::{solve, FarField};
    let h = WALL_TABLE[2].h;
    let opts = MobilityOptions::default();
    let one = vec![Surface::sphere(4, 1.0, [0.0, 0.0, h])];
    let two = vec![
        Surface::sphere(4, 1.0, [0.0, 0.0, h]),
        Surface::sphere(4, 1.0, [0.0, 30.0, h]),
    ];
    let f = [[1.0, 0.0, 0.5]; 2];
    let t = [[0.0, 0.3, 0.0]; 2];
    let a = solve(
        &one,
        Domain::Wall,
        FarField { shear_rate: 1.0 },
        &f[..1],
        &t[..1],
        &opts,
    )
    .unwrap();
    let b = solve(
        &two,
        Domain::Wall,
        FarField { shear_rate: 1.0 },
        &f,
        &t,
        &opts,
    )
    .unwrap();
    let (ua, wa) = (a.motions[0].velocity, a.motions[0].angular_velocity);
    for m in &b.motions {
        for i in 0..3 {
            assert!(
                (m.velocity[i] - ua[i]).abs() < 1e-3 * (ua[0].abs() + ua[2].abs()),
                "{:?} vs {ua:?}",
                m.velocity
            );
            assert!(
                (m.angular_velocity[i] - wa[i]).abs() < 1e-3 * wa[1].abs(),
                "{:?} vs {wa:?}",
                m.angular_velocity
            );
        }
    }
}

/// Brenner's series reproduces the tabulated exact values.
#[test]
fn brenner_series_matches_the_table() {
    use leuko::reference::brenner_lambda;
    for (h, l) in BRENNER {
        assert!(
            (brenner_lambda(h) - l).abs() < 2e-6 * l,
            "h = {h}: {} vs {l}",
            brenner_lambda(h)
        );
    }
    for row in WALL_TABLE {
        assert!(
            (brenner_lambda(row.h) - row.lambda).abs() < 1e-4 * row.lambda,
            "h = {}",
            row.h
        );
    }
}
