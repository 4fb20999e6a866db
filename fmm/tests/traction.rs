//! The target-side traction kernel (adjoint double layer): P2P kernels against the stress
//! tensors of `leuko_fmm::green`, and the FMM against the direct sum, free space and wall.
mod common;
use common::*;
use leuko_fmm::direct::direct_with_target_normals;
use leuko_fmm::green;
use leuko_fmm::kernel::*;
use leuko_fmm::{Fmm, FmmOptions, KernelKind};
use std::f64::consts::PI;

const KIND: KernelKind = KernelKind::StokesletTraction;

fn soa(p: &[[f64; 3]]) -> [Vec<f64>; 3] {
    std::array::from_fn(|d| p.iter().map(|v| v[d]).collect())
}

/// The direct sum equals `sum T_ijk(x, y) n_k(x) f_j / (8 pi)` with `T` from
/// `green::stresslet` / `green::blake_stress` (the formula of leuko's
/// `green::adjoint_double_layer`), at the sources (self pair skipped) and at other targets,
/// some of them coincident with sources.
#[test]
fn direct_traction_matches_green_stress() {
    let (p, _) = spheres_above_wall(4, 60, 1.0, &[1.2, 2.0, 3.1, 4.0], 3);
    let (mut t, mut tn) = spheres_above_wall(2, 40, 0.7, &[1.5, 2.5], 4);
    t.extend_from_slice(&p[..10]);
    tn.extend((0..10).map(|i| [0.6, -0.8 * (i as f64).cos(), 0.8 * (i as f64).sin()]));
    let pn: Vec<[f64; 3]> = (0..p.len())
        .map(|i| {
            let a = i as f64 * 0.37;
            [a.cos() * 0.6, a.sin() * 0.6, 0.8]
        })
        .collect();
    let f = random_density(p.len(), 3, 5);
    for wall in [false, true] {
        for (targets, normals) in [(None, &pn), (Some(&t[..]), &tn)] {
            let tt = targets.unwrap_or(&p);
            let u = direct_with_target_normals(KIND, wall, &p, None, targets, Some(normals), &f);
            let e: Vec<f64> = tt
                .iter()
                .zip(normals.iter())
                .flat_map(|(&x, &n)| reference_traction_at(wall, x, n, &p, &f))
                .collect();
            let err = rel_l2(&u, &e);
            assert!(err < 1e-13, "wall={wall}: {err:.2e}");
        }
    }
    // Free-space sign and normalisation on one pair: t = -(3/(4 pi)) r (r.f)(r.n) / r^5.
    let (x, y, n, fv) = (
        [0.3, 0.2, 0.9],
        [0.1, -0.4, 0.5],
        [0.0, 0.6, 0.8],
        [0.3, -1.0, 0.4],
    );
    let r = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
    let r2: f64 = r.iter().map(|v| v * v).sum();
    let rf: f64 = (0..3).map(|i| r[i] * fv[i]).sum();
    let rn: f64 = (0..3).map(|i| r[i] * n[i]).sum();
    let u = direct_with_target_normals(KIND, false, &[y], None, Some(&[x]), Some(&[n]), &fv);
    for i in 0..3 {
        let e = -3.0 / (4.0 * PI) * r[i] * rf * rn / r2.powf(2.5);
        assert!((u[i] - e).abs() < 1e-14, "{u:?}");
    }
}

/// The image traction kernel (vectorised and scalar) equals `(T^W - T) n f / (8 pi)` built
/// from `green::blake_image`'s field gradient and pressure, including targets below the wall
/// (check surfaces).
#[test]
fn image_traction_matches_blake_image() {
    let (p, _) = cube(45, 8);
    let (mut t, _) = cube(27, 9);
    t.iter_mut().take(7).for_each(|x| x[2] -= 1.3);
    let mut r = Rng(3);
    let tn: Vec<[f64; 3]> = (0..t.len()).map(|_| r.unit()).collect();
    let f = random_density(p.len(), 3, 2);
    let m = p.len();
    let mut q = vec![0.0; 3 * m];
    for s in 0..m {
        for c in 0..3 {
            q[c * m + s] = f[3 * s + c];
        }
    }
    let img = soa(&p.iter().map(|v| [v[0], v[1], -v[2]]).collect::<Vec<_>>());
    let tx = soa(&t);
    let nx = soa(&tn);
    let src = Sources {
        x: &img[0],
        y: &img[1],
        z: &img[2],
        q: &q,
    };
    let nt = NormalTargets {
        t: Targets {
            x: &tx[0],
            y: &tx[1],
            z: &tx[2],
        },
        nx: &nx[0],
        ny: &nx[1],
        nz: &nx[2],
    };
    let nt_len = t.len();
    let mut a = vec![0.0; 3 * nt_len];
    let mut b = vec![0.0; 3 * nt_len];
    BlakeImageStokesletTraction.p2p(&src, &nt, &mut a);
    image_traction_p2p_scalar(&src, &nt, &mut b);
    let mut e = vec![0.0; 3 * nt_len];
    for (i, (&x, &n)) in t.iter().zip(&tn).enumerate() {
        for (s, &y) in p.iter().enumerate() {
            let (_, grad, pr) = green::blake_image(x, y, true);
            let tt = green::stress_from_gradient(&grad, &pr);
            for a in 0..3 {
                for j in 0..3 {
                    for k in 0..3 {
                        e[a * nt_len + i] += tt[a][j][k] * n[k] * f[3 * s + j] / (8.0 * PI);
                    }
                }
            }
        }
    }
    let (ea, eb) = (rel_l2(&a, &e), rel_l2(&b, &e));
    eprintln!("image traction vs green: vectorised {ea:.2e}, scalar {eb:.2e}");
    assert!(ea < 1e-13 && eb < 1e-13, "{ea:.2e} {eb:.2e}");
}

/// The equivalent kernel's traction: with `m = 0` it is the Stokeslet traction; the point
/// source part equals twice the strain of `u = m r / (4 pi r^3)` (pressure 0), built through
/// `green::stress_from_gradient` from the velocity gradient `d_k u_i = m (d_ik - 3 r_i r_k /
/// r^2) / (4 pi r^3)`.
#[test]
fn stokes_source_traction() {
    let (p, _) = cube(37, 1);
    let (t, tn) = cube(19, 2);
    let tn: Vec<[f64; 3]> = tn.iter().map(|n| [n[0], n[1], n[2]]).collect();
    let fm = random_density(p.len(), 4, 3);
    let m = p.len();
    let mut q = vec![0.0; 4 * m];
    for s in 0..m {
        for c in 0..4 {
            q[c * m + s] = fm[4 * s + c];
        }
    }
    let (px, tx, nx) = (soa(&p), soa(&t), soa(&tn));
    let src = Sources {
        x: &px[0],
        y: &px[1],
        z: &px[2],
        q: &q,
    };
    let nt = NormalTargets {
        t: Targets {
            x: &tx[0],
            y: &tx[1],
            z: &tx[2],
        },
        nx: &nx[0],
        ny: &nx[1],
        nz: &nx[2],
    };
    let n = t.len();
    let mut a = vec![0.0; 3 * n];
    StokesSourceTraction.p2p(&src, &nt, &mut a);
    let mut e = vec![0.0; 3 * n];
    for (i, (&x, &nn)) in t.iter().zip(&tn).enumerate() {
        for (s, &y) in p.iter().enumerate() {
            let r = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
            let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
            let ms = fm[4 * s + 3];
            let st = green::stresslet(r);
            let mut grad = [[[0.0; 3]; 3]; 3];
            for k in 0..3 {
                for ii in 0..3 {
                    let d = if ii == k { 1.0 } else { 0.0 };
                    // grad[k][i][0]: gradient of the source velocity in slot j = 0.
                    grad[k][ii][0] =
                        ms * (d - 3.0 * r[ii] * r[k] / r2) / (4.0 * PI * r2.sqrt() * r2);
                }
            }
            let ts = green::stress_from_gradient(&grad, &[0.0; 3]);
            for a in 0..3 {
                for k in 0..3 {
                    e[a * n + i] += ts[a][0][k] * nn[k];
                    for j in 0..3 {
                        e[a * n + i] += st[a][j][k] * nn[k] * fm[4 * s + j] / (8.0 * PI);
                    }
                }
            }
        }
    }
    let err = rel_l2(&a, &e);
    assert!(err < 1e-13, "{err:.2e}");
}

/// Sphere surfaces of radius 1 centred at heights 1.2 .. 4 above the wall, outward normals at
/// the targets (= sources), a random force density.
fn geometry() -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    spheres_above_wall(6, 500, 1.0, &[1.2, 4.0, 2.3, 3.4, 1.6, 2.8], 17)
}

fn fmm_error(wall: bool, digits: u32, p: &[[f64; 3]], n: &[[f64; 3]]) -> (f64, usize) {
    let f = random_density(p.len(), 3, 23);
    let opts = FmmOptions {
        digits,
        order: None,
        max_leaf: Some(100),
        wall,
        ..FmmOptions::default()
    };
    let plan = Fmm::with_target_normals(KIND, p, None, None, n, &opts).unwrap();
    assert!(
        plan.tree().levels() >= 3,
        "the test must exercise the far field"
    );
    let u = plan.evaluate(&f);
    let e = direct_with_target_normals(KIND, wall, p, None, None, Some(n), &f);
    (rel_l2(&u, &e), plan.order())
}

/// FMM traction against the direct sum, 3, 6 and 9 digits, free space (9 at order 12).
#[test]
fn fmm_traction_free_space() {
    let (p, n) = geometry();
    for d in [3u32, 6, 9] {
        let (e, o) = fmm_error(false, d, &p, &n);
        assert_digits(e, d, &format!("traction free, order {o},"));
    }
}

/// FMM traction against the direct sum with the wall on points `p` (normals `n`): relative
/// error `<= 10^-digits`.
fn wall_traction_on(digits: u32, p: &[[f64; 3]], n: &[[f64; 3]], what: &str) {
    let (e, o) = fmm_error(true, digits, p, n);
    assert_digits(e, digits, &format!("traction wall{what}, order {o},"));
}

/// [`wall_traction_on`] the spheres above the wall.
fn wall_traction(digits: u32) {
    let (p, n) = geometry();
    wall_traction_on(digits, &p, &n, "");
}

/// The wall traction at heights the calibration did not use ([`other_heights`], as
/// `accuracy.rs`'s `wall_digits_at_other_heights`), at 3 and 6 digits.
#[test]
fn fmm_traction_wall_at_other_heights() {
    let (c, n) = cube(1500, 33);
    for (g, f) in other_heights() {
        let p: Vec<[f64; 3]> = c.iter().map(|&q| f(q)).collect();
        for d in [3u32, 6] {
            wall_traction_on(d, &p, &n, &format!(", {g}"));
        }
    }
}

#[test]
fn fmm_traction_wall_3_digits() {
    wall_traction(3);
}

#[test]
fn fmm_traction_wall_6_digits() {
    wall_traction(6);
}

/// Order 15, Blake's image field fitted on the check surfaces with a pseudo-inverse cutoff of
/// 1e-12 (2.0e-9 at order 13 with the former table).
#[test]
fn fmm_traction_wall_9_digits() {
    wall_traction(9);
}

/// Separate targets (with normals), some coincident with sources (self pair skipped, image
/// part included, as for the velocity kernels); deterministic for 1 and 2 threads.
#[test]
fn traction_targets_and_threads() {
    let (p, _) = geometry();
    let (mut t, mut tn) = spheres_above_wall(4, 300, 0.8, &[1.5, 3.0], 31);
    t.extend_from_slice(&p[..50]);
    tn.extend((0..50).map(|i| {
        let a = i as f64;
        [a.cos() * 0.8, a.sin() * 0.8, 0.6]
    }));
    let f = random_density(p.len(), 3, 7);
    for wall in [false, true] {
        let opts = FmmOptions {
            digits: 3,
            order: None,
            max_leaf: Some(100),
            wall,
            ..FmmOptions::default()
        };
        let plan = Fmm::with_target_normals(KIND, &p, None, Some(&t), &tn, &opts).unwrap();
        let u = plan.evaluate(&f);
        let e = direct_with_target_normals(KIND, wall, &p, None, Some(&t), Some(&tn), &f);
        let err = rel_l2(&u, &e);
        eprintln!("traction separate targets wall={wall}: rel err {err:.2e}");
        assert!(err < 1e-3, "wall={wall}: {err:.2e}");
        let r = reference_traction_at(wall, t[t.len() - 1], tn[t.len() - 1], &p, &f);
        let k = t.len() - 1;
        let scale = r.iter().map(|v| v.abs()).sum::<f64>();
        for c in 0..3 {
            assert!(
                (u[3 * k + c] - r[c]).abs() < 1e-2 * scale,
                "{:?} {r:?}",
                &u[3 * k..]
            );
        }
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| plan.evaluate(&f));
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| plan.evaluate(&f));
        assert!(one == two, "1 vs 2 threads differ (wall={wall})");
    }
}

/// Bad inputs give `FmmError::Input`, never a panic.
#[test]
fn traction_bad_inputs() {
    let (p, n) = cube(200, 1);
    let o = FmmOptions {
        wall: true,
        ..Default::default()
    };
    let e = Fmm::new(KIND, &p, None, None, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("with_target_normals"), "{e}");
    let e = Fmm::with_target_normals(KIND, &p, None, None, &n[..10], &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("10 rows") && e.contains("200 targets"), "{e}");
    let (t, _) = cube(30, 2);
    let e = Fmm::with_target_normals(KIND, &p, None, Some(&t), &n, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("200 rows") && e.contains("30 targets"), "{e}");
    let mut bad = n.clone();
    bad[5][1] = f64::INFINITY;
    let e = Fmm::with_target_normals(KIND, &p, None, None, &bad, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("row 5"), "{e}");
    let mut below = p.clone();
    below[3][2] = -1.0;
    let e = Fmm::with_target_normals(KIND, &p, None, Some(&below), &n, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("point 3"), "{e}");
    // Kinds without target normals ignore them.
    let o3 = FmmOptions {
        digits: 3,
        wall: false,
        ..o
    };
    assert!(Fmm::with_target_normals(KernelKind::Stokeslet, &p, None, None, &n[..1], &o3).is_ok());
}

/// The velocity-and-pressure kernels of the check surfaces equal `green`'s Stokeslet and
/// Blake image system (velocity and pressure), including targets below the wall.
#[test]
fn pressure_kernels_match_green() {
    let (p, _) = cube(41, 12);
    let (mut t, _) = cube(23, 13);
    t.iter_mut().take(6).for_each(|x| x[2] -= 1.4);
    let fm = random_density(p.len(), 4, 5);
    let m = p.len();
    let mut q = vec![0.0; 4 * m];
    for s in 0..m {
        for c in 0..4 {
            q[c * m + s] = fm[4 * s + c];
        }
    }
    let px = soa(&p);
    let ix = soa(&p.iter().map(|v| [v[0], v[1], -v[2]]).collect::<Vec<_>>());
    let tx = soa(&t);
    let tg = Targets {
        x: &tx[0],
        y: &tx[1],
        z: &tx[2],
    };
    let nt = t.len();
    let mut free = vec![0.0; 4 * nt];
    let mut src = vec![0.0; 4 * nt];
    let mut img = vec![0.0; 4 * nt];
    fn s3<'a>(pts: &'a [Vec<f64>; 3], q: &'a [f64]) -> Sources<'a> {
        Sources {
            x: &pts[0],
            y: &pts[1],
            z: &pts[2],
            q,
        }
    }
    StokesletPressure.p2p(&s3(&px, &q[..3 * m]), &tg, &mut free);
    BlakeImageStokesletPressure.p2p(&s3(&ix, &q[..3 * m]), &tg, &mut img);
    StokesSourcePressure.p2p(
        &Sources {
            x: &px[0],
            y: &px[1],
            z: &px[2],
            q: &q,
        },
        &tg,
        &mut src,
    );
    let (mut ef, mut es, mut ei) = (vec![0.0; 4 * nt], vec![0.0; 4 * nt], vec![0.0; 4 * nt]);
    for (i, &x) in t.iter().enumerate() {
        for (s, &y) in p.iter().enumerate() {
            let r = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
            let r3 = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).powf(1.5);
            let g = green::stokeslet(r);
            let pr = green::stokeslet_pressure(r);
            let (gi, _, pi) = green::blake_image(x, y, true);
            let f = &fm[4 * s..4 * s + 3];
            for a in 0..3 {
                for j in 0..3 {
                    ef[a * nt + i] += g[a][j] * f[j] / (8.0 * PI);
                    ei[a * nt + i] += gi[a][j] * f[j] / (8.0 * PI);
                }
                es[a * nt + i] += fm[4 * s + 3] * r[a] / (4.0 * PI * r3);
                ef[3 * nt + i] += pr[a] * f[a] / (8.0 * PI);
                ei[3 * nt + i] += pi[a] * f[a] / (8.0 * PI);
            }
        }
    }
    for k in 0..4 * nt {
        es[k] += ef[k];
    }
    for (name, a, e) in [
        ("free", &free, &ef),
        ("source", &src, &es),
        ("image", &img, &ei),
    ] {
        let err = rel_l2(a, e);
        assert!(err < 1e-13, "{name}: {err:.2e}");
    }
}
