//! Many cells: the FMM-accelerated operators equal the dense ones.

use leuko::bie::far_field::{
    FarFieldOptions, FarPoints, FmmDoubleLayer, FmmOperator, Layer, OwnBlocks, Prior,
};
use leuko::bie::{LinearOperator, NearSingular, Surface};
use leuko::geometry::vec3::V3;
use leuko::green::Domain;
use leuko::mobility::{self, assemble_double_layer, FarField, MobilityOptions};
use leuko::traction::{self, assemble_adjoint};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Eight unit spheres in a loose 2x2x2 block above the wall, two of them 0.3 radii apart.
fn eight_cells(level: usize) -> Vec<Surface> {
    let mut c: Vec<V3> = Vec::new();
    for k in 0..2 {
        for j in 0..2 {
            for i in 0..2 {
                c.push([3.0 * i as f64, 2.6 * j as f64, 1.5 + 2.4 * k as f64]);
            }
        }
    }
    c[1][0] = 2.3; // gap 0.3 to cells[0]
    c.iter().map(|&x| Surface::sphere(level, 1.0, x)).collect()
}

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    let n: f64 = b.iter().map(|y| y * y).sum();
    (d / n).sqrt()
}

#[test]
fn fmm_double_layer_equals_dense() {
    let s = eight_cells(3);
    let near = NearSingular::default();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    for domain in [Domain::FreeSpace, Domain::Wall] {
        let dense = assemble_double_layer(&s, domain, near);
        let x: Vec<f64> = (0..dense.dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut yd = vec![0.0; x.len()];
        dense.apply(&x, &mut yd);
        let mut centre = Vec::new();
        for (points, digits) in [
            (FarPoints::Gauss, 3),
            (FarPoints::Gauss, 5),
            (FarPoints::Centre, 5),
            (FarPoints::Centre, leuko::bie::far_field::CENTRE_RULE_DIGITS),
        ] {
            let opts = FarFieldOptions {
                digits,
                ..FarFieldOptions::for_tolerance(1e-5, points, near)
            };
            let f = FmmDoubleLayer::new(&s, domain, near, opts).unwrap();
            let mut yf = vec![0.0; x.len()];
            f.apply(&x, &mut yf);
            let e = rel(&yf, &yd);
            println!("{domain:?} {points:?} digits {digits}: relative difference {e:.2e}");
            // Gauss points: the FMM's own accuracy. Centre points: the one-point rule beyond
            // the correction radius (9 element radii) limits it, whatever the digits (1.1e-3
            // at level 3; see the README's speed-accuracy table for level 4).
            let bound = match points {
                FarPoints::Gauss => 10f64.powi(-(digits as i32) + 1),
                FarPoints::Centre => 2e-3,
            };
            assert!(e < bound, "{e}");
            if points == FarPoints::Centre {
                centre.push(e);
            }
        }
        // The point rule, not the FMM, sets the centre points' error: the digits they get by
        // default (`CENTRE_RULE_DIGITS`) leave it where 5 digits do.
        assert!(centre[1] < 1.1 * centre[0], "{centre:?}");
    }
}

#[test]
fn fmm_mobility_equals_dense_to_the_tolerance() {
    let s = eight_cells(3);
    let near = NearSingular::default();
    let forces: Vec<V3> = (0..8).map(|c| [0.1 * c as f64, -0.5, -1.0]).collect();
    let torques: Vec<V3> = (0..8).map(|c| [0.0, 0.2, 0.05 * c as f64]).collect();
    let far = FarField { shear_rate: 1.0 };
    let tol = 1e-5;
    let mut opts = MobilityOptions::default();
    opts.gmres.tolerance = tol;
    opts.deflate = false;
    let dense = mobility::solve(&s, Domain::Wall, far, &forces, &torques, &opts).unwrap();
    let op = FmmDoubleLayer::new(
        &s,
        Domain::Wall,
        near,
        FarFieldOptions::for_tolerance(tol, FarPoints::Gauss, near),
    )
    .unwrap();
    let fmm = mobility::solve_with(&s, &op, Domain::Wall, far, &forces, &torques, &opts).unwrap();
    let mut worst: f64 = 0.0;
    let scale = dense
        .motions
        .iter()
        .map(|m| m.velocity.iter().map(|v| v.abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    for (a, b) in fmm.motions.iter().zip(&dense.motions) {
        for k in 0..3 {
            worst = worst
                .max((a.velocity[k] - b.velocity[k]).abs())
                .max((a.angular_velocity[k] - b.angular_velocity[k]).abs());
        }
    }
    println!(
        "8 cells: max motion difference {:.2e} (scale {scale:.3}); iterations dense {} fmm {}",
        worst, dense.gmres.iterations, fmm.gmres.iterations
    );
    assert!(worst < 10.0 * tol * scale, "{worst}");
}

#[test]
fn fmm_adjoint_and_tractions_equal_dense() {
    let s = eight_cells(3);
    let near = NearSingular::default();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
    for domain in [Domain::FreeSpace, Domain::Wall] {
        let dense = assemble_adjoint(&s, domain, near);
        let x: Vec<f64> = (0..dense.dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut yd = vec![0.0; x.len()];
        dense.apply(&x, &mut yd);
        let opts = FarFieldOptions::for_tolerance(1e-5, FarPoints::Gauss, near);
        let f = FmmOperator::adjoint(&s, domain, near, opts).unwrap();
        let mut yf = vec![0.0; x.len()];
        f.apply(&x, &mut yf);
        let e = rel(&yf, &yd);
        println!("adjoint {domain:?}: relative difference {e:.2e}");
        assert!(e < 1e-4, "{e}");
    }
    // Tractions of a wall-bounded solve.
    let forces: Vec<V3> = (0..8).map(|c| [0.1 * c as f64, -0.5, -1.0]).collect();
    let torques: Vec<V3> = (0..8).map(|c| [0.0, 0.2, 0.05 * c as f64]).collect();
    let far = FarField { shear_rate: 1.0 };
    let tol = 1e-5;
    let g = leuko::linalg::GmresOptions {
        tolerance: tol,
        ..Default::default()
    };
    let dense = traction::solve(&s, Domain::Wall, far, &forces, &torques, near, g).unwrap();
    let op = FmmOperator::adjoint(
        &s,
        Domain::Wall,
        near,
        FarFieldOptions::for_tolerance(tol, FarPoints::Gauss, near),
    )
    .unwrap();
    let fmm = traction::solve_with(&s, &op, far, &forces, &torques, g).unwrap();
    let e = rel(&fmm.traction, &dense.traction);
    println!("tractions: relative difference {e:.2e}");
    assert!(e < 10.0 * tol, "{e}");
}

#[test]
fn block_preconditioner_keeps_the_solution_and_cuts_iterations() {
    use leuko::forces::Lubrication;
    use leuko::linalg::BlockPreconditioner;
    let s = eight_cells(3);
    let near = NearSingular::default();
    let forces: Vec<V3> = (0..8).map(|c| [0.1 * c as f64, -0.5, -1.0]).collect();
    let torques: Vec<V3> = vec![[0.0; 3]; 8];
    let far = FarField { shear_rate: 1.0 };
    let tol = 1e-6;
    let mut opts = MobilityOptions::default();
    opts.gmres.tolerance = tol;
    opts.deflate = false;
    let k = assemble_double_layer(&s, Domain::Wall, near);
    let inv = leuko::simulation::ReferenceInverses::new(3, near);
    let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let none = Lubrication::default();
    let plain =
        mobility::solve_lubricated(&s, &k, Domain::Wall, far, &forces, &torques, &none, &opts)
            .unwrap();
    let frames = vec![id; 8];
    let pre = BlockPreconditioner {
        block: &inv.mobility,
        frames: &frames,
    };
    let with = mobility::solve_preconditioned(
        &s,
        &k,
        Domain::Wall,
        far,
        &forces,
        &torques,
        &none,
        Some(&pre),
        None,
        &opts,
    )
    .unwrap();
    // Warm starts (a time step starts from the previous step's density): from the solution
    // itself, only the residual product; from a guess 3% off, fewer iterations than from zero.
    let warm = |guess: &[f64]| {
        mobility::solve_preconditioned(
            &s,
            &k,
            Domain::Wall,
            far,
            &forces,
            &torques,
            &none,
            Some(&pre),
            Some(guess),
            &opts,
        )
        .unwrap()
    };
    let again = warm(&with.density);
    let off: Vec<f64> = with
        .density
        .iter()
        .enumerate()
        .map(|(i, v)| v * (1.0 + 0.01 * ((i % 7) as f64 - 3.0)))
        .collect();
    let near_guess = warm(&off);
    let warm_worst = near_guess
        .motions
        .iter()
        .zip(&with.motions)
        .flat_map(|(a, b)| (0..3).map(move |i| (a.velocity[i] - b.velocity[i]).abs()))
        .fold(0.0, f64::max);
    println!(
        "warm start: from the solution {} iteration(s), from 3% off {} (from zero {}), velocity difference {warm_worst:.1e}",
        again.gmres.iterations, near_guess.gmres.iterations, with.gmres.iterations
    );
    assert_eq!(again.gmres.iterations, 1);
    assert!(near_guess.gmres.iterations < with.gmres.iterations);
    assert!(warm_worst < 10.0 * tol * 4.0);
    let worst = plain
        .motions
        .iter()
        .zip(&with.motions)
        .flat_map(|(a, b)| (0..3).map(move |i| (a.velocity[i] - b.velocity[i]).abs()))
        .fold(0.0, f64::max);
    // Traction too.
    let a = assemble_adjoint(&s, Domain::Wall, near);
    let g = opts.gmres;
    let t0 = traction::solve_with(&s, &a, far, &forces, &torques, g).unwrap();
    let pre_t = BlockPreconditioner {
        block: &inv.traction,
        frames: &frames,
    };
    let t1 = traction::solve_preconditioned(&s, &a, far, &forces, &torques, Some(&pre_t), None, g)
        .unwrap();
    println!(
        "mobility iterations {} -> {} (max velocity difference {worst:.1e}); traction {} -> {} (difference {:.1e})",
        plain.gmres.iterations,
        with.gmres.iterations,
        t0.gmres.iterations,
        t1.gmres.iterations,
        rel(&t1.traction, &t0.traction)
    );
    assert!(worst < 10.0 * tol * 4.0);
    assert!(rel(&t1.traction, &t0.traction) < 10.0 * tol);
    assert!(with.gmres.iterations < plain.gmres.iterations);
    assert!(t1.gmres.iterations < t0.gmres.iterations);
}

/// `FmmOperator::block_of` is the operator's product restricted to those cells' elements,
/// rows and columns in the order asked (wall images, own blocks and near corrections
/// included): to the FMM's accuracy, on vectors that live on those cells.
#[test]
fn block_of_is_the_operator_on_those_cells() {
    let s = eight_cells(3);
    let near = NearSingular::default();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
    let cells = [5usize, 1, 0];
    let per = 3 * s[0].len();
    for points in [FarPoints::Gauss, FarPoints::Centre] {
        let opts = FarFieldOptions {
            digits: 8,
            ..FarFieldOptions::for_tolerance(1e-6, points, near)
        };
        // Bodies turned against the world (elastic cells' own blocks are kept in the body
        // frame and turned at each product): the block must turn them alike.
        let frames: Vec<[[f64; 3]; 3]> = (0..s.len())
            .map(|c| {
                let (a, b) = (0.4 + 0.3 * c as f64, -0.7 + 0.2 * c as f64);
                let (ca, sa, cb, sb) = (a.cos(), a.sin(), b.cos(), b.sin());
                // R_z(a) R_x(b), row-major.
                [
                    [ca, -sa * cb, sa * sb],
                    [sa, ca * cb, -ca * sb],
                    [0.0, sb, cb],
                ]
            })
            .collect();
        let own = OwnBlocks::reusing(&s, &frames, near, points, true, None, 0.0);
        let build = |layer| {
            let prior = Prior {
                own: Some(&own),
                ..Prior::default()
            };
            FmmOperator::build_with(layer, &s, Domain::Wall, near, opts, prior).unwrap()
        };
        for op in [build(Layer::Double), build(Layer::Adjoint)] {
            let b = op.block_of(&s, &cells);
            assert_eq!(b.nrows(), cells.len() * per);
            let xb: Vec<f64> = (0..b.nrows())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let mut x = vec![0.0; op.dim()];
            for (k, &c) in cells.iter().enumerate() {
                x[c * per..(c + 1) * per].copy_from_slice(&xb[k * per..(k + 1) * per]);
            }
            let mut y = vec![0.0; op.dim()];
            op.apply(&x, &mut y);
            let want: Vec<f64> = cells
                .iter()
                .flat_map(|&c| y[c * per..(c + 1) * per].to_vec())
                .collect();
            let got: Vec<f64> = (0..b.nrows())
                .map(|i| (0..b.ncols()).map(|j| b[(i, j)] * xb[j]).sum())
                .collect();
            let e = rel(&got, &want);
            println!("{points:?}: relative difference {e:.2e}");
            assert!(e < 1e-6, "{points:?}: {e:.2e}");
        }
    }
}

/// The completed matrices built from the inner operator's (rank-6 corrections per cell) are
/// the completed operators' own, column by column.
#[test]
fn completed_matrices_are_the_completed_operators() {
    let s = vec![
        Surface::sphere(2, 1.0, [0.0, 0.0, 1.6]),
        Surface::sphere(2, 0.8, [1.95, 0.3, 1.2]),
    ];
    let near = NearSingular::default();
    let dense = |d: &leuko::bie::DenseOperator| {
        faer::Mat::<f64>::from_fn(d.n, d.n, |i, j| d.a[i * d.n + j])
    };
    let frob = |a: &faer::Mat<f64>, b: &faer::Mat<f64>| {
        let d: f64 = (0..a.nrows())
            .flat_map(|i| (0..a.ncols()).map(move |j| (i, j)))
            .map(|(i, j)| (a[(i, j)] - b[(i, j)]).powi(2))
            .sum();
        let n: f64 = (0..b.nrows())
            .flat_map(|i| (0..b.ncols()).map(move |j| (i, j)))
            .map(|(i, j)| b[(i, j)].powi(2))
            .sum();
        (d / n).sqrt()
    };
    let k = assemble_double_layer(&s, Domain::Wall, near);
    let want = leuko::bie::to_matrix(&mobility::MobilityOperator::new(&s, &k, false));
    let e = frob(&mobility::completed_matrix(&s, &dense(&k)), &want);
    assert!(e < 1e-13, "mobility: {e:.2e}");
    let a = assemble_adjoint(&s, Domain::Wall, near);
    let want = leuko::bie::to_matrix(&traction::TractionOperator::new(&s, &a));
    let e = frob(&traction::completed_matrix(&s, &dense(&a)), &want);
    assert!(e < 1e-13, "traction: {e:.2e}");
}

/// A close pair factored together ([`leuko::linalg::GroupInverse`]): a two-cell system
/// preconditioned by its own pair (cells listed backwards) is solved in one product after
/// the guess; among eight cells, the pair 0.3 radii apart inverted together cuts the
/// iterations of the reference blocks alone, and the solution stays the same.
#[test]
fn pair_inverses_cut_iterations() {
    use leuko::forces::Lubrication;
    use leuko::linalg::{BlockPreconditioner, GroupInverse, GroupedPreconditioner};
    let near = NearSingular::default();
    let far = FarField { shear_rate: 1.0 };
    let mut opts = MobilityOptions::default();
    opts.gmres.tolerance = 1e-8;
    opts.deflate = false;
    let inv = leuko::simulation::ReferenceInverses::new(3, near);
    let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let none = Lubrication::default();
    let pair_of = |s: &[Surface], k: &leuko::bie::DenseOperator, cells: [usize; 2]| {
        let per = 3 * s[0].len();
        let idx: Vec<usize> = cells.iter().flat_map(|&c| c * per..(c + 1) * per).collect();
        let inner =
            faer::Mat::<f64>::from_fn(idx.len(), idx.len(), |i, j| k.a[idx[i] * k.n + idx[j]]);
        let sub: Vec<Surface> = cells.iter().map(|&c| s[c].clone()).collect();
        GroupInverse::new(
            cells.iter().map(|&c| c * per..(c + 1) * per).collect(),
            &mobility::completed_matrix(&sub, &inner),
        )
    };
    let solve = |s: &[Surface], k: &leuko::bie::DenseOperator, groups: &[GroupInverse]| {
        let frames = vec![id; s.len()];
        let n = s.len();
        let forces: Vec<V3> = (0..n).map(|c| [0.1 * c as f64, -0.5, -1.0]).collect();
        let pre = GroupedPreconditioner {
            base: BlockPreconditioner {
                block: &inv.mobility,
                frames: &frames,
            },
            groups,
        };
        mobility::solve_preconditioned(
            s,
            k,
            Domain::Wall,
            far,
            &forces,
            &vec![[0.0; 3]; n],
            &none,
            Some(&pre),
            None,
            &opts,
        )
        .unwrap()
    };
    let two = vec![
        Surface::sphere(3, 1.0, [0.0, 0.0, 1.4]),
        Surface::sphere(3, 1.0, [2.1, 0.0, 1.9]),
    ];
    let k = assemble_double_layer(&two, Domain::Wall, near);
    let exact = solve(&two, &k, &[pair_of(&two, &k, [1, 0])]);
    let reference = solve(&two, &k, &[]);
    println!(
        "two cells: {} iterations with the pair, {} without",
        exact.gmres.iterations, reference.gmres.iterations
    );
    assert!(exact.gmres.iterations <= 2, "{}", exact.gmres.iterations);
    assert!(reference.gmres.iterations > exact.gmres.iterations + 2);

    let s = eight_cells(3);
    let k = assemble_double_layer(&s, Domain::Wall, near);
    let paired = solve(&s, &k, &[pair_of(&s, &k, [0, 1])]);
    let reference = solve(&s, &k, &[]);
    println!(
        "eight cells: {} iterations with the pair, {} without",
        paired.gmres.iterations, reference.gmres.iterations
    );
    assert!(paired.gmres.iterations < reference.gmres.iterations);
    let q = |m: &mobility::MobilitySolution| -> Vec<f64> {
        m.motions.iter().flat_map(|r| r.velocity).collect()
    };
    let e = rel(&q(&paired), &q(&reference));
    assert!(e < 1e-6, "{e:.2e}");
}
