//! A single sphere in an unbounded fluid: Stokes drag, rotation, and the force-free sphere in
//! shear (REFERENCES.md, "Single sphere, free space").

use leuko::bie::Surface;
use leuko::green::Domain;
use leuko::mobility::{solve, FarField, MobilityOptions};
use std::f64::consts::PI;

fn translate_and_rotate(level: usize) -> (f64, f64) {
    let s = vec![Surface::sphere(level, 1.0, [0.3, -0.1, 0.2])];
    // F = 6 pi mu a U with U = 1 and T = 8 pi mu a^3 Omega with Omega = 1, along odd axes.
    let f = [6.0 * PI * 0.6, 6.0 * PI * 0.8, 0.0];
    let t = [0.0, 8.0 * PI * 0.6, 8.0 * PI * 0.8];
    let sol = solve(
        &s,
        Domain::FreeSpace,
        FarField { shear_rate: 0.0 },
        &[f],
        &[t],
        &MobilityOptions::default(),
    )
    .unwrap();
    let m = sol.motions[0];
    let eu =
        ((m.velocity[0] - 0.6).powi(2) + (m.velocity[1] - 0.8).powi(2) + m.velocity[2].powi(2))
            .sqrt();
    let ew = (m.angular_velocity[0].powi(2)
        + (m.angular_velocity[1] - 0.6).powi(2)
        + (m.angular_velocity[2] - 0.8).powi(2))
    .sqrt();
    (eu, ew)
}

#[test]
fn stokes_drag_within_half_a_percent_at_level_4_converging_and_rotation_exact() {
    let mut prev = f64::INFINITY;
    for level in [2, 4, 8] {
        let (eu, ew) = translate_and_rotate(level);
        println!("level {level}: translation error {eu:.2e}, rotation error {ew:.2e}");
        if level == 4 {
            assert!(eu < 5e-3 && ew < 5e-3, "level 4: {eu} {ew}");
        }
        assert!(
            eu < prev / 4.0,
            "translation error must fall at least as h^2"
        );
        // The flow of a rotating sphere is exactly the completing rotlet, and the discrete
        // operator keeps rigid modes exact, so only the GMRES tolerance (1e-8) remains.
        assert!(ew < 1e-7, "rotation error {ew}");
        prev = eu;
    }
}

#[test]
fn force_free_sphere_moves_with_the_shear_flow_and_spins_at_half_the_rate() {
    let centre = [1.0, 2.0, 3.0];
    let s = vec![Surface::sphere(4, 1.0, centre)];
    let sol = solve(
        &s,
        Domain::FreeSpace,
        FarField { shear_rate: 1.0 },
        &[[0.0; 3]],
        &[[0.0; 3]],
        &MobilityOptions::default(),
    )
    .unwrap();
    let m = sol.motions[0];
    let u_expect = [centre[2], 0.0, 0.0];
    for i in 0..3 {
        assert!(
            (m.velocity[i] - u_expect[i]).abs() < 5e-3 * centre[2],
            "U = {:?}",
            m.velocity
        );
    }
    assert!(
        (m.angular_velocity[1] - 0.5).abs() < 2.5e-3,
        "Omega = {:?}",
        m.angular_velocity
    );
    assert!(m.angular_velocity[0].abs() < 1e-8 && m.angular_velocity[2].abs() < 1e-8);
}

/// Two spheres side by side, far apart, pushed the same way perpendicular to their line of
/// centres: each moves at `F / (6 pi mu a) (1 + 3 a / (4 d))` up to `O((a/d)^3)` (the other's
/// Stokeslet), so the single-sphere drag is recovered as `d` grows.
#[test]
fn two_distant_spheres_recover_the_single_sphere_with_the_stokeslet_correction() {
    for d in [10.0, 20.0] {
        let s = vec![
            Surface::sphere(4, 1.0, [0.0, 0.0, 0.0]),
            Surface::sphere(4, 1.0, [0.0, d, 0.0]),
        ];
        let f = [6.0 * PI, 0.0, 0.0];
        let sol = solve(
            &s,
            Domain::FreeSpace,
            FarField { shear_rate: 0.0 },
            &[f, f],
            &[[0.0; 3]; 2],
            &MobilityOptions::default(),
        )
        .unwrap();
        let single = solve(
            &s[..1],
            Domain::FreeSpace,
            FarField { shear_rate: 0.0 },
            &[f],
            &[[0.0; 3]],
            &MobilityOptions::default(),
        )
        .unwrap();
        let u0 = single.motions[0].velocity[0];
        for m in &sol.motions {
            let ratio = m.velocity[0] / u0;
            let expect = 1.0 + 0.75 / d;
            assert!(
                (ratio - expect).abs() < 2.0 / (d * d * d),
                "d = {d}: U/U_single = {ratio}, expected {expect}"
            );
        }
    }
}

/// Deflation by the normal changes the operator and, within the discretisation error, not the
/// solution (two cells near the wall, level 3).
#[test]
fn deflation_does_not_change_the_solution() {
    let s = vec![
        Surface::sphere(3, 1.0, [0.0, 0.0, 2.0]),
        Surface::sphere(3, 1.0, [2.5, 0.0, 2.0]),
    ];
    let f = [[1.0, 2.0, 3.0], [-1.0, 0.5, 0.0]];
    let t = [[0.5, 0.0, -1.0], [0.0, 1.0, 0.0]];
    let mut opts = MobilityOptions::default();
    opts.gmres.tolerance = 1e-12;
    opts.deflate = true;
    let a = solve(
        &s,
        Domain::Wall,
        FarField { shear_rate: 1.0 },
        &f,
        &t,
        &opts,
    )
    .unwrap();
    opts.deflate = false;
    let b = solve(
        &s,
        Domain::Wall,
        FarField { shear_rate: 1.0 },
        &f,
        &t,
        &opts,
    )
    .unwrap();
    for (ma, mb) in a.motions.iter().zip(&b.motions) {
        for i in 0..3 {
            assert!((ma.velocity[i] - mb.velocity[i]).abs() < 1e-4);
            assert!((ma.angular_velocity[i] - mb.angular_velocity[i]).abs() < 1e-4);
        }
    }
}

/// GMRES on the matrix-free operator agrees with a direct LU solve (faer) of the same dense
/// system, for two cells near the wall.
#[test]
fn gmres_matches_a_direct_dense_solve() {
    use faer::linalg::solvers::Solve;
    use leuko::bie::LinearOperator;
    use leuko::mobility::{assemble_double_layer, rhs, MobilityOperator};
    let s = vec![
        Surface::sphere(2, 1.0, [0.0, 0.0, 1.3]),
        Surface::sphere(2, 1.0, [2.4, 0.5, 1.6]),
    ];
    let (f, t) = (
        [[1.0, 0.0, -1.0], [0.0, 2.0, 0.0]],
        [[0.0, 1.0, 0.0], [0.5, 0.0, 0.0]],
    );
    let mut opts = MobilityOptions {
        deflate: false,
        ..Default::default()
    };
    opts.gmres.tolerance = 1e-13;
    let k = assemble_double_layer(&s, Domain::Wall, opts.near);
    let op = MobilityOperator::new(&s, &k, false);
    let n = op.dim();
    let a = leuko::bie::to_matrix(&op);
    let b = rhs(&s, Domain::Wall, FarField { shear_rate: 1.0 }, &f, &t);
    let bm = faer::Mat::<f64>::from_fn(n, 1, |i, _| b[i]);
    let x = a.partial_piv_lu().solve(&bm);
    let sol = solve(
        &s,
        Domain::Wall,
        FarField { shear_rate: 1.0 },
        &f,
        &t,
        &opts,
    )
    .unwrap();
    let err: f64 = (0..n)
        .map(|i| (x[(i, 0)] - sol.density[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    let norm: f64 = sol.density.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(err < 1e-10 * norm, "GMRES vs LU: {err:e} (|q| = {norm})");
}

/// The deflation moves the normal's eigenvalue from 1 to 1/2: `n^T A n / n^T n`.
#[test]
fn deflation_moves_the_normal_eigenvalue_to_one_half() {
    use leuko::bie::LinearOperator;
    use leuko::mobility::{assemble_double_layer, MobilityOperator};
    let s = vec![Surface::sphere(3, 1.0, [0.0, 0.0, 1.6])];
    let k = assemble_double_layer(&s, Domain::Wall, MobilityOptions::default().near);
    let n: Vec<f64> = s[0].elements.iter().flat_map(|g| g.normal).collect();
    let nn: f64 = n.iter().map(|v| v * v).sum();
    for (deflate, expect) in [(false, 1.0), (true, 0.5)] {
        let op = MobilityOperator::new(&s, &k, deflate);
        let mut an = vec![0.0; n.len()];
        op.apply(&n, &mut an);
        let q: f64 = an.iter().zip(&n).map(|(a, b)| a * b).sum::<f64>() / nn;
        assert!(
            (q - expect).abs() < 2e-2,
            "deflate = {deflate}: n^T A n / n^T n = {q}"
        );
    }
}
