//! P2P kernels and direct sums against the reference formulas of `leuko_fmm::green`.
mod common;
use common::*;
use leuko_fmm::direct::direct;
use leuko_fmm::green;
use leuko_fmm::kernel::*;
use leuko_fmm::KernelKind;
use std::f64::consts::PI;

#[test]
fn direct_sums_match_reference() {
    let (p, n) = cube(257, 5);
    let (t, _) = cube(61, 6);
    for kind in [
        KernelKind::Laplace,
        KernelKind::Stokeslet,
        KernelKind::Stresslet,
        KernelKind::StokesletStresslet,
    ] {
        for wall in [false, true] {
            if wall && kind == KernelKind::Laplace {
                continue;
            }
            let d = random_density(p.len(), kind.density_dim(), 9);
            for targets in [None, Some(&t[..])] {
                let u = direct(kind, wall, &p, Some(&n), targets, &d);
                let tt = targets.unwrap_or(&p);
                let e = rel_error_sampled(kind, wall, tt, &p, &n, &d, &u, 40, 1);
                assert!(e < 1e-13, "{kind:?} wall={wall}: {e:.2e}");
            }
        }
    }
}

/// The wall double layer in free space reduces to the stresslet formula: the reference
/// `u_j(x) = -(1/(8 pi)) T_ijk(y; pole x) n_k q_i` uses the stress at the field point `y` of a
/// force at the pole `x`, i.e. `green::stresslet(y - x)` (odd in its argument).
#[test]
fn stresslet_normalisation() {
    let x = [0.3, 0.2, 0.9];
    let y = [0.1, -0.4, 0.5];
    let (q, n) = ([0.3, -1.0, 0.4], [0.0, 0.6, 0.8]);
    let t = green::stresslet([y[0] - x[0], y[1] - x[1], y[2] - x[2]]);
    let mut a = [0.0; 3];
    for j in 0..3 {
        for i in 0..3 {
            for k in 0..3 {
                a[j] -= t[i][j][k] * n[k] * q[i] / (8.0 * PI);
            }
        }
    }
    let mut b = [0.0; 3];
    let s = Sources {
        x: &[y[0]],
        y: &[y[1]],
        z: &[y[2]],
        q: &[q[0], q[1], q[2], n[0], n[1], n[2]],
    };
    Stresslet.p2p(
        &s,
        &Targets {
            x: &[x[0]],
            y: &[x[1]],
            z: &[x[2]],
        },
        &mut b,
    );
    for c in 0..3 {
        assert!(
            (a[c] - b[c]).abs() < 1e-13 * a[c].abs().max(1.0),
            "{a:?} {b:?}"
        );
    }
}

/// The wall image kernels make the velocity vanish on the wall pointwise.
#[test]
fn images_cancel_on_the_wall() {
    let y = [0.3, -0.2, 0.7];
    let q = [0.4, -0.9, 0.5, 0.0, 0.6, 0.8];
    for x in [[1.1, 0.4, 0.0], [-0.5, 0.1, 0.0]] {
        let t = Targets {
            x: &[x[0]],
            y: &[x[1]],
            z: &[x[2]],
        };
        for (k, ki) in [
            (
                &Stokeslet as &dyn Kernel,
                &BlakeImageStokeslet as &dyn Kernel,
            ),
            (&Stresslet, &BlakeImageStresslet),
        ] {
            let mut u = [0.0; 3];
            k.p2p(
                &Sources {
                    x: &[y[0]],
                    y: &[y[1]],
                    z: &[y[2]],
                    q: &q[..k.source_dim()],
                },
                &t,
                &mut u,
            );
            let mut v = [0.0; 3];
            ki.p2p(
                &Sources {
                    x: &[y[0]],
                    y: &[y[1]],
                    z: &[-y[2]],
                    q: &q[..k.source_dim()],
                },
                &t,
                &mut v,
            );
            for c in 0..3 {
                assert!(
                    (u[c] + v[c]).abs() < 1e-14 * u.iter().map(|a| a.abs()).sum::<f64>(),
                    "{u:?} {v:?}"
                );
            }
        }
    }
}

/// Vectorised blocks (lanes + remainder) equal a pairwise scalar evaluation, self pair skipped.
#[test]
fn blocks_equal_pairwise() {
    let (p, n) = cube(37, 2);
    let d = random_density(p.len(), 3, 1);
    let mut q = vec![0.0; 3 * p.len()];
    for s in 0..p.len() {
        for c in 0..3 {
            q[c * p.len() + s] = d[3 * s + c];
        }
    }
    let x: [Vec<f64>; 3] = std::array::from_fn(|c| p.iter().map(|v| v[c]).collect());
    let mut out = vec![0.0; 3 * p.len()];
    Stokeslet.p2p(
        &Sources {
            x: &x[0],
            y: &x[1],
            z: &x[2],
            q: &q,
        },
        &Targets {
            x: &x[0],
            y: &x[1],
            z: &x[2],
        },
        &mut out,
    );
    for t in 0..p.len() {
        let r = reference_at(KernelKind::Stokeslet, false, p[t], &p, &n, &d);
        for c in 0..3 {
            assert!((out[c * p.len() + t] - r[c]).abs() < 1e-13 * r[c].abs().max(1.0));
        }
    }
}

/// The FFT M2L equals the dense M2L matrices (same operator, different evaluation).
#[test]
fn fft_m2l_equals_dense() {
    use leuko_fmm::fft::{FftM2l, RUN_BLOCK};
    use leuko_fmm::ops::{kernel_matrix, m2l_check_points, m2l_source_points, surface, R_INNER};
    for (p, k) in [(4usize, [2i64, -3, 1]), (5, [3, 3, 3]), (6, [-2, 0, 0])] {
        let surf = surface(p);
        let e = StokesSource;
        let fft = FftM2l::new(&e, &surf, p, R_INNER);
        let dense = kernel_matrix(&e, &m2l_source_points(&surf, k), &m2l_check_points(&surf));
        let n = surf.len();
        let d = random_density(n, 4, 3);
        // d is n x 4 row-major here; use it as a component-major vector directly.
        let mut want = vec![0.0; 3 * n];
        for r in 0..3 * n {
            want[r] = (0..4 * n).map(|c| dense[(r, c)] * d[c]).sum();
        }
        // One source and one target, block by block, as `Fmm::m2l_fft` runs them.
        let sp = [fft.density_spectrum(&d)];
        let (nblk, srow, tb) = (fft.nf / RUN_BLOCK, fft.source_row(), 3 * RUN_BLOCK);
        let idx = leuko_fmm::tree::offset_index(k);
        let mut src = vec![0.0; nblk * srow];
        for blk in 0..nblk {
            fft.write_source_rows(&sp, blk, &mut src[blk * srow..(blk + 1) * srow]);
        }
        let (mut ar, mut ai) = (vec![0.0; nblk * tb], vec![0.0; nblk * tb]);
        fft.accumulate_runs(&[(0, 0, 1)], &[(idx, 0)], None, &src, &mut ar, &mut ai);
        let mut got = vec![0.0; 3 * n];
        let (mut re, mut im) = (vec![0.0; fft.nf], vec![0.0; fft.nf]);
        for i in 0..3 {
            fft.gather_target(&ar, tb, 0, i, &mut re);
            fft.gather_target(&ai, tb, 0, i, &mut im);
            fft.inverse_surface(&re, &im, &mut got[i * n..(i + 1) * n]);
        }
        let num: f64 = want.iter().zip(&got).map(|(a, b)| (a - b).powi(2)).sum();
        let den: f64 = want.iter().map(|a| a * a).sum();
        assert!(
            (num / den).sqrt() < 1e-13,
            "p={p} k={k:?}: {:.2e}",
            (num / den).sqrt()
        );
    }
}

/// The explicit wall double-layer image kernel equals the reference built from
/// `green::blake_image` (reciprocity), including targets below the wall (check surfaces).
#[test]
fn explicit_image_stresslet_matches_reference() {
    let (p, n) = cube(53, 8);
    let (t, _) = cube(29, 9);
    let mut t = t;
    t.iter_mut().take(7).for_each(|x| x[2] -= 1.3); // some targets below the wall
    let d = random_density(p.len(), 3, 2);
    let m = p.len();
    let mut q = vec![0.0; 6 * m];
    for s in 0..m {
        for c in 0..3 {
            q[c * m + s] = d[3 * s + c];
            q[(3 + c) * m + s] = n[s][c];
        }
    }
    let img: [Vec<f64>; 3] = [
        p.iter().map(|v| v[0]).collect(),
        p.iter().map(|v| v[1]).collect(),
        p.iter().map(|v| -v[2]).collect(),
    ];
    let tx: [Vec<f64>; 3] = std::array::from_fn(|c| t.iter().map(|v| v[c]).collect());
    let src = Sources {
        x: &img[0],
        y: &img[1],
        z: &img[2],
        q: &q,
    };
    let tg = Targets {
        x: &tx[0],
        y: &tx[1],
        z: &tx[2],
    };
    let mut a = vec![0.0; 3 * t.len()];
    let mut b = vec![0.0; 3 * t.len()];
    BlakeImageStresslet.p2p(&src, &tg, &mut a);
    image_stresslet_p2p_reference(&src, &tg, &mut b, 0);
    let mut c = vec![0.0; 3 * t.len()];
    image_stresslet_p2p_scalar(&src, &tg, &mut c, 0);
    let e2: f64 = c.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum();
    let den2: f64 = b.iter().map(|y| y * y).sum();
    assert!((e2 / den2).sqrt() < 1e-13);
    // Image Stokeslet: vectorised kernel vs the scalar formula.
    let sf = Sources {
        x: &img[0],
        y: &img[1],
        z: &img[2],
        q: &q[..3 * m],
    };
    let mut a1 = vec![0.0; 3 * t.len()];
    let mut b1 = vec![0.0; 3 * t.len()];
    BlakeImageStokeslet.p2p(&sf, &tg, &mut a1);
    image_stokeslet_p2p_scalar(&sf, &tg, &mut b1, 0);
    for (x, y) in a1.iter().zip(&b1) {
        assert!((x - y).abs() < 1e-12 * y.abs().max(1.0));
    }
    let num: f64 = a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    assert!((num / den).sqrt() < 1e-13, "{:.2e}", (num / den).sqrt());
}
