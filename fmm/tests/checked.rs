//! `CheckedFmm`: the order it settles on meets the requested digits against the direct sum on
//! every target, on a dilute cluster set (where it settles below the table) and on the hard
//! cube touching the wall (where it must climb).
mod common;
use common::*;
use leuko_fmm::direct::direct_with_target_normals;
use leuko_fmm::{order_for_digits, CheckedFmm, FmmOptions, KernelKind};

/// 100 spheres of radius 0.02 (40 points each) on a grid spaced 0.05, at heights 0.1 .. 0.46.
fn dilute() -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let heights: Vec<f64> = (0..7).map(|k| 0.1 + 0.06 * k as f64).collect();
    spheres_above_wall(100, 40, 0.02, &heights, 3)
}

fn check(kind: KernelKind, pts: &[[f64; 3]], nn: &[[f64; 3]], digits: u32) -> (usize, f64) {
    let opts = FmmOptions {
        digits,
        wall: true,
        ..FmmOptions::default()
    };
    let (normals, tn) = match kind {
        KernelKind::StokesletTraction => (None, Some(nn)),
        _ => (Some(nn), None),
    };
    let f = CheckedFmm::new(kind, pts, normals, Some(pts), tn, &opts).unwrap();
    let dens = random_density(pts.len(), kind.density_dim(), 21);
    let u = f.evaluate(&dens);
    assert!(f.checked());
    let e = direct_with_target_normals(kind, true, pts, normals, Some(pts), tn, &dens);
    (f.order(), rel_l2(&u, &e))
}

#[test]
fn checked_order_meets_the_digits_on_dilute_and_hard_points() {
    let (dp, dn) = dilute();
    let (cp, cn) = cube(3000, 5);
    for kind in [KernelKind::Stresslet, KernelKind::StokesletTraction] {
        for digits in [3, 5] {
            let table = order_for_digits(kind, digits, true);
            let (od, ed) = check(kind, &dp, &dn, digits);
            let (oc, ec) = check(kind, &cp, &cn, digits);
            println!(
                "{} {digits} digits (table order {table}): dilute order {od} error {ed:.2e}; cube order {oc} error {ec:.2e}",
                kind.name()
            );
            let bound = 10f64.powi(-(digits as i32));
            assert!(ed <= bound && ec <= bound, "{ed} {ec}");
            assert!(od <= table && oc <= table);
        }
    }
}

/// `evaluate_to`: fewer digits come from a lower order, checked against those digits, and
/// they are met on every target (a second density too: the accepted order is reused).
#[test]
fn relaxed_evaluations_meet_their_digits_at_a_lower_order() {
    let (pts, nn) = dilute();
    for kind in [KernelKind::Stresslet, KernelKind::StokesletTraction] {
        let opts = FmmOptions {
            digits: 5,
            wall: true,
            ..FmmOptions::default()
        };
        let (normals, tn) = match kind {
            KernelKind::StokesletTraction => (None, Some(&nn[..])),
            _ => (Some(&nn[..]), None),
        };
        let f = CheckedFmm::new(kind, &pts, normals, Some(&pts), tn, &opts).unwrap();
        let first = random_density(pts.len(), kind.density_dim(), 21);
        f.evaluate(&first);
        let full = f.order();
        for digits in [2, 3] {
            for seed in [22, 23] {
                let dens = random_density(pts.len(), kind.density_dim(), seed);
                let u = f.evaluate_to(&dens, digits);
                let e =
                    direct_with_target_normals(kind, true, &pts, normals, Some(&pts), tn, &dens);
                let err = rel_l2(&u, &e);
                let order = f.relaxed_order(digits).unwrap();
                println!(
                    "{} {digits} of 5 digits: order {order} (full {full}), error {err:.2e}",
                    kind.name()
                );
                assert!(err <= 10f64.powi(-(digits as i32)), "{err:e}");
                assert!(
                    order < full,
                    "order {order} for {digits} digits, {full} for 5"
                );
            }
        }
    }
}
