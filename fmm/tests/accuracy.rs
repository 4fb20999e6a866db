//! FMM against the direct sum (reference formulas from `leuko_fmm::green`), every kernel, free
//! space and wall, uniform cube points and points clustered on sphere surfaces.
mod common;
use common::*;
use leuko_fmm::{Fmm, FmmOptions, KernelKind};

/// Points and their normals.
type Points = (Vec<[f64; 3]>, Vec<[f64; 3]>);

fn run(
    kind: KernelKind,
    wall: bool,
    pts: &[[f64; 3]],
    nn: &[[f64; 3]],
    order: usize,
    max_leaf: usize,
) -> f64 {
    let dens = random_density(pts.len(), kind.density_dim(), 11);
    let opts = FmmOptions {
        digits: 6,
        order: Some(order),
        max_leaf: Some(max_leaf),
        wall,
        ..FmmOptions::default()
    };
    let f = Fmm::new(kind, pts, Some(nn), None, &opts).unwrap();
    assert!(
        f.tree().levels() >= 3,
        "the test must exercise the far field"
    );
    let u = f.evaluate(&dens);
    rel_error_sampled(kind, wall, pts, pts, nn, &dens, &u, 60, 5)
}

fn run_digits(
    kind: KernelKind,
    wall: bool,
    pts: &[[f64; 3]],
    nn: &[[f64; 3]],
    digits: u32,
    max_leaf: usize,
) -> f64 {
    let dens = random_density(pts.len(), kind.density_dim(), 12);
    let opts = FmmOptions {
        digits,
        order: None,
        max_leaf: Some(max_leaf),
        wall,
        ..FmmOptions::default()
    };
    let f = Fmm::new(kind, pts, Some(nn), None, &opts).unwrap();
    assert!(f.tree().levels() >= 3);
    let u = f.evaluate(&dens);
    rel_error_sampled(kind, wall, pts, pts, nn, &dens, &u, 60, 6)
}

/// Requested digits are met: 3 for every kernel, free and wall, cube and spheres; 6 for every
/// free-space kernel on both geometries.
#[test]
fn digits_3_and_6_every_kernel() {
    let (cp, cn) = cube(2000, 1);
    let (sp, sn) = spheres(5, 400, 2);
    let kinds = [
        KernelKind::Laplace,
        KernelKind::Stokeslet,
        KernelKind::Stresslet,
        KernelKind::StokesletStresslet,
    ];
    for kind in kinds {
        for wall in [false, true] {
            if wall && kind == KernelKind::Laplace {
                continue;
            }
            for (g, p, n) in [("cube", &cp, &cn), ("spheres", &sp, &sn)] {
                for d in [3u32, 6] {
                    if wall && d == 6 {
                        continue; // wall at 6 digits: see digits_6_wall (higher orders, smaller N)
                    }
                    let e = run_digits(kind, wall, p, n, d, 120);
                    assert_digits(e, d, &format!("{kind:?} wall={wall} {g}"));
                }
            }
        }
    }
}

/// 6 digits with the wall, every kernel: the Stokeslet on the cube (order 9), the double layer
/// and the Stokeslet + double layer on sphere surfaces and the cube (order 10). Before the
/// pseudo-inverses were applied as factors (`ops::Factored`) the wall double layer on sphere
/// surfaces stalled at 1.4e-6 to 3e-6 from order 11 on.
#[test]
fn digits_6_wall() {
    let cube = cube(1200, 21);
    let spheres = spheres(3, 400, 22);
    wall_digits(6, 100, cube, ("spheres", spheres));
}

/// The wall's digits at heights the calibration did not use ([`other_heights`]): every wall
/// kernel at 3 and 6 digits (the table's orders), relative error `<= 10^-digits`.
#[test]
fn wall_digits_at_other_heights() {
    let (c, n) = cube(1500, 31);
    for (g, f) in other_heights() {
        let p: Vec<[f64; 3]> = c.iter().map(|&q| f(q)).collect();
        for kind in [
            KernelKind::Stokeslet,
            KernelKind::Stresslet,
            KernelKind::StokesletStresslet,
        ] {
            for digits in [3u32, 6] {
                let e = run_digits(kind, true, &p, &n, digits, 60);
                assert_digits(e, digits, &format!("{kind:?} wall, {g},"));
            }
        }
    }
}

/// The Stokeslet and the Stokeslet + double layer on `cube`, the double layer on `spheres`,
/// with the wall at `digits` (leaves of `max_leaf`): relative error `<= 10^-digits`.
fn wall_digits(digits: u32, max_leaf: usize, cube: Points, spheres: (&str, Points)) {
    let (sn, sp) = spheres;
    for (kind, g, (p, n)) in [
        (KernelKind::Stokeslet, "cube", &cube),
        (KernelKind::Stresslet, sn, &sp),
        (KernelKind::StokesletStresslet, "cube", &cube),
    ] {
        let e = run_digits(kind, true, p, n, digits, max_leaf);
        assert_digits(e, digits, &format!("{kind:?} wall {g}"));
    }
}

/// 9 digits in free space, every kernel, cube and spheres (Laplace order 11, Stokeslet 12,
/// double layer and Stokeslet + double layer 14). Met since the pseudo-inverses are applied as factors (`ops::Factored`):
/// formed, their round-off held the Stokeslet near 2e-9 at any order (fmm/README.md).
#[test]
fn digits_9_free_space() {
    let (cp, cn) = cube(2500, 3);
    let (sp, sn) = spheres(6, 400, 4);
    for kind in [
        KernelKind::Laplace,
        KernelKind::Stokeslet,
        KernelKind::Stresslet,
        KernelKind::StokesletStresslet,
    ] {
        for (g, p, n) in [("cube", &cp, &cn), ("spheres", &sp, &sn)] {
            let e = run_digits(kind, false, p, n, 9, 60);
            eprintln!("{kind:?} {g} digits=9: rel err {e:.2e}");
            assert!(e <= 1e-9, "{kind:?} {g} digits=9: {e:.2e}");
        }
    }
}

/// 9 digits with the wall: the Stokeslet on the cube (order 14), the double layer on spheres
/// near the wall and the Stokeslet + double layer on the cube (order 15). Reached since the
/// wall's channels take pseudo-inverse cutoffs of 1e-12 at order 14 and 1e-13 above
/// (`ops::pinv_cutoff`): at 1e-11 the wall Stokeslet stalled near 2e-9 from order 13 on.
#[test]
fn digits_9_wall() {
    let cube = cube(2500, 31);
    let spheres = spheres_above_wall(6, 500, 1.0, &[1.2, 4.0, 2.3, 3.4, 1.6, 2.8], 32);
    wall_digits(9, 60, cube, ("spheres above the wall", spheres));
}

/// The error falls as the order grows.
#[test]
fn error_falls_with_order() {
    let (p, n) = spheres(6, 400, 4);
    for (kind, wall) in [
        (KernelKind::Stokeslet, false),
        (KernelKind::Stresslet, true),
    ] {
        let errs: Vec<f64> = [4, 6, 8]
            .iter()
            .map(|&o| run(kind, wall, &p, &n, o, 100))
            .collect();
        eprintln!("{kind:?} wall={wall}: errors by order 4, 6, 8: {errs:?}");
        assert!(
            errs[1] < 0.3 * errs[0] && errs[2] < 0.3 * errs[1],
            "{errs:?}"
        );
    }
}

/// Wall: the velocity of any sources above the wall vanishes on the wall (targets at z = 0),
/// through the FMM (near and far field).
#[test]
fn wall_velocity_vanishes() {
    let (p, n) = cube(3000, 7);
    let mut t: Vec<[f64; 3]> = Vec::new();
    let mut r = Rng(9);
    for _ in 0..500 {
        t.push([r.uniform(), r.uniform(), 0.0]);
    }
    for kind in [KernelKind::Stokeslet, KernelKind::Stresslet] {
        let dens = random_density(p.len(), kind.density_dim(), 3);
        // Targets on the wall are not allowed in the plan (z > 0), so use z = 1e-300 ~ 0.
        let tt: Vec<[f64; 3]> = t.iter().map(|q| [q[0], q[1], 1e-300]).collect();
        let opts = FmmOptions {
            digits: 6,
            order: None,
            max_leaf: Some(120),
            wall: true,
            ..FmmOptions::default()
        };
        let f = Fmm::new(kind, &p, Some(&n), Some(&tt), &opts).unwrap();
        let u = f.evaluate(&dens);
        // Scale: the same sources without the wall.
        let free = Fmm::new(
            kind,
            &p,
            Some(&n),
            Some(&tt),
            &FmmOptions {
                wall: false,
                ..opts
            },
        )
        .unwrap()
        .evaluate(&dens);
        let nu = u.iter().map(|v| v * v).sum::<f64>().sqrt();
        let nf = free.iter().map(|v| v * v).sum::<f64>().sqrt();
        eprintln!("{kind:?}: |u on wall| / |u free| = {:.2e}", nu / nf);
        assert!(nu / nf < 1e-5, "{kind:?}: {:.2e}", nu / nf);
    }
}

/// Explicit targets distinct from the sources, and targets coinciding with some sources.
#[test]
fn separate_and_coincident_targets() {
    let (p, n) = cube(3000, 8);
    let (mut t, _) = cube(700, 9);
    t.extend_from_slice(&p[..100]);
    for (kind, wall) in [
        (KernelKind::Stokeslet, true),
        (KernelKind::StokesletStresslet, false),
    ] {
        let dens = random_density(p.len(), kind.density_dim(), 4);
        let opts = FmmOptions {
            digits: 6,
            order: None,
            max_leaf: Some(120),
            wall,
            ..FmmOptions::default()
        };
        let f = Fmm::new(kind, &p, Some(&n), Some(&t), &opts).unwrap();
        let u = f.evaluate(&dens);
        let e = rel_error_sampled(kind, wall, &t, &p, &n, &dens, &u, 80, 2);
        assert!(e < 1e-6, "{kind:?} wall={wall}: {e:.2e}");
        // The coincident targets: self pair skipped (image part included in the skip).
        let td = kind.target_dim();
        for i in 0..5 {
            let r = reference_at(kind, wall, t[700 + i], &p, &n, &dens);
            for c in 0..td {
                assert!(
                    (u[(700 + i) * td + c] - r[c]).abs()
                        < 1e-5 * r.iter().map(|v| v.abs()).sum::<f64>()
                );
            }
        }
    }
}

/// The plan is reusable: evaluate twice with different densities, linearity holds.
#[test]
fn plan_reuse_and_linearity() {
    let (p, n) = spheres(4, 500, 5);
    let kind = KernelKind::Stokeslet;
    let f = Fmm::new(
        kind,
        &p,
        Some(&n),
        None,
        &FmmOptions {
            digits: 3,
            order: None,
            max_leaf: Some(100),
            wall: true,
            ..FmmOptions::default()
        },
    )
    .unwrap();
    let a = random_density(p.len(), 3, 1);
    let b = random_density(p.len(), 3, 2);
    let ab: Vec<f64> = a.iter().zip(&b).map(|(x, y)| 2.0 * x - 3.0 * y).collect();
    let (ua, ub, uab) = (f.evaluate(&a), f.evaluate(&b), f.evaluate(&ab));
    let ua2 = f.evaluate(&a);
    assert_eq!(ua, ua2, "evaluation is deterministic");
    let num: f64 = (0..ua.len())
        .map(|i| (uab[i] - 2.0 * ua[i] + 3.0 * ub[i]).powi(2))
        .sum();
    let den: f64 = uab.iter().map(|v| v * v).sum();
    let lin = (num / den).sqrt();
    eprintln!("linearity defect {lin:.2e}");
    // Round-off is amplified by the ill-conditioned check-to-equivalent solves (pinv).
    assert!(lin < 1e-7, "linearity {lin:.2e}");
    // Thread count: 1 and 2 threads give the same result (fixed-order reductions).
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| f.evaluate(&a));
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
        .install(|| f.evaluate(&a));
    let diff = one
        .iter()
        .zip(&two)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let scale = one.iter().map(|x| x.abs()).fold(0.0, f64::max);
    eprintln!(
        "1 vs 2 threads: max abs difference {diff:.2e} (max |u| {scale:.2e}), bitwise equal: {}",
        one == two
    );
    assert!(
        one == two,
        "1 vs 2 threads differ by {diff:.2e} (max |u| {scale:.2e})"
    );
}

/// The FFT M2L in groups (a cap on the source spectra alive at once, `set_m2l_spectra_bytes`)
/// gives the same bits as a whole level at once: each target's sum keeps its order.
#[test]
fn m2l_spectra_cap_gives_the_same_bits() {
    let (p, n) = cube(20_000, 8);
    let mut f = Fmm::new(
        KernelKind::Stokeslet,
        &p,
        Some(&n),
        None,
        &FmmOptions {
            digits: 3,
            order: Some(6),
            max_leaf: Some(40),
            wall: true,
            ..FmmOptions::default()
        },
    )
    .unwrap();
    assert_eq!(f.m2l_method(), "fft");
    assert!(
        f.tree().levels() >= 4,
        "the test needs several chunks a level"
    );
    let d = random_density(p.len(), 3, 4);
    f.set_m2l_spectra_bytes(usize::MAX);
    let whole = f.evaluate(&d);
    // One byte: every chunk of target boxes is a group of its own.
    f.set_m2l_spectra_bytes(1);
    let grouped = f.evaluate(&d);
    assert!(whole == grouped, "grouping the M2L changed the result");
}

/// Bad inputs are rejected with clear messages, never a panic.
#[test]
fn bad_inputs() {
    let (p, n) = cube(100, 1);
    let o = FmmOptions {
        wall: true,
        ..Default::default()
    };
    let mut below = p.clone();
    below[7][2] = -0.1;
    let e = Fmm::new(KernelKind::Stokeslet, &below, None, None, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("point 7") && e.contains("z > 0"), "{e}");
    let e = Fmm::new(KernelKind::Stresslet, &p, None, None, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("normals"), "{e}");
    let e = Fmm::new(KernelKind::Stresslet, &p, Some(&n[..10]), None, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("10 rows"), "{e}");
    let e = Fmm::new(KernelKind::Laplace, &p, None, None, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("Laplace"), "{e}");
    let mut nan = p.clone();
    nan[3][0] = f64::NAN;
    assert!(Fmm::new(
        KernelKind::Stokeslet,
        &nan,
        None,
        None,
        &FmmOptions::default()
    )
    .is_err());
}

/// The single-precision near field (`NearPrecision::Single`, what `Auto` takes at <= 3 digits)
/// moves the 3-digit FMM's output by under 1e-5 (relative L2, 50x below the request) against
/// the `f64` near field on the same plan, and its error against the direct sum by under 2%,
/// for every kernel with and without the wall, on cube points and on spheres 0.001 radii above
/// the wall; and `Auto` takes it at 3 digits (the same bits as `Single`), not at 4.
#[test]
fn single_precision_near_field_keeps_3_digits() {
    use leuko_fmm::NearPrecision;
    let (cp, cn) = cube(3000, 21);
    let (sp, sn) = spheres_above_wall(6, 500, 0.1, &[0.101, 0.15, 0.3], 22);
    let kinds = [
        KernelKind::Laplace,
        KernelKind::Stokeslet,
        KernelKind::Stresslet,
        KernelKind::StokesletStresslet,
    ];
    for (pts, nn, name) in [(&cp, &cn, "cube"), (&sp, &sn, "spheres")] {
        for kind in kinds {
            for wall in [false, true] {
                if wall && kind == KernelKind::Laplace {
                    continue;
                }
                let dens = random_density(pts.len(), kind.density_dim(), 23);
                let eval = |near: NearPrecision, digits: u32| {
                    let opts = FmmOptions {
                        digits,
                        order: Some(leuko_fmm::order_for_digits(kind, 3, wall)),
                        max_leaf: Some(150),
                        wall,
                        near,
                    };
                    let f = Fmm::new(kind, pts, Some(nn), None, &opts).unwrap();
                    assert!(f.tree().levels() >= 3);
                    f.evaluate(&dens)
                };
                let single = eval(NearPrecision::Single, 3);
                let double = eval(NearPrecision::Double, 3);
                let moved = rel_l2(&single, &double);
                let err = rel_error_sampled(kind, wall, pts, pts, nn, &dens, &single, 60, 6);
                let err64 = rel_error_sampled(kind, wall, pts, pts, nn, &dens, &double, 60, 6);
                eprintln!("{name} {kind:?} wall={wall}: f32 near field moves the output by {moved:.1e}; error {err:.2e} (f64 near field {err64:.2e})");
                assert!(
                    moved < 1e-5 && moved > 0.0,
                    "{name} {kind:?} wall={wall}: {moved:e}"
                );
                assert!(
                    (err - err64).abs() < 0.02 * err64,
                    "{name} {kind:?} wall={wall}: error {err:e} against {err64:e}"
                );
                assert_eq!(eval(NearPrecision::Auto, 3), single);
                assert_eq!(eval(NearPrecision::Auto, 4), eval(NearPrecision::Double, 4));
            }
        }
    }
}
