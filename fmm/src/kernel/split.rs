//! The wall image system split into a free-space Stokes part and two harmonic channels, for
//! the far field of the FMM (after Gimbutas, Greengard & Veerapaneni 2015, J. Fluid Mech. 776
//! R1, who write the half-space Stokeslet with Laplace potentials).
//!
//! Blake's image of a Stokeslet `f` at height `h` is a Stokeslet, Stokeslet doublet (strength
//! `2h`) and potential dipole (strength `2h^2`) at `y* = (y1, y2, -h)`. On the image box's own
//! check surface, where `x3 ~ -h`, the `h`-weighted terms are up to `(h/w)^2` larger than in
//! the far field above the wall that matters, and the multipole fit loses that factor:
//! measured, the image part's absolute FMM error was 10-17x the free part's at the same order.
//! With `R = x - y*`, `Phi = 1/(4 pi R)`, `M = diag(1, 1, -1)` the same field is exactly
//!
//! `u_img = -S(R) f / (8 pi) + (x3 grad Psi - e3 Psi) + grad X`,
//! `Psi = h (M f).grad Phi`, `X = -h f3 Phi`
//!
//! (the `h^2` terms cancel once `R3 = x3 + h` is used). `Psi` and `X` are harmonic with the
//! source strengths of the far field; `x3` and the gradients are applied at the target (L2P,
//! M2P). `x3 grad Psi - e3 Psi` is a Stokes flow of pressure `2 d3 Psi`. (Fitting `grad Psi`
//! and `grad X - e3 Psi` as six channels instead, so that no derivative is taken at the target,
//! was measured 3-4x less accurate: the more singular a channel's field, the worse its fit.)
//!
//! The wall double layer follows by reciprocity, `u_j(x) = -(1/(8 pi)) [(n.grad_y)(G^W q) +
//! (q.grad_y)(G^W n) - (q.n) P^W(y; x)]_j`, with `P^W(y; x) = -8 pi u^s(x)` and `u^s` the flow of
//! a unit point source at `y` above the wall, whose image is `grad Phi(R) + x3 grad phi - e3 phi`
//! with `phi = 2 d3 Phi(R)`. Source-position derivatives keep the form (`x3` does not depend on
//! `y`, `d h / d y3 = 1`): a force-dipole pair in the Stokes part and
//!
//! `Psi = [n3 Mq + q3 Mn + 2 (q.n) e3].R / (4 pi R^3) + 2 h (Mq.grad)(Mn.grad) Phi`,
//! `X = [2 q3 n3 - q.n] Phi + h [q3 Mn + n3 Mq].R / (4 pi R^3)`.
//!
//! Every formula is tested against the full image kernels (tests of this module).

use super::*;

// Each kernel runs as two lane loops, the Stokes part (3 or 4 outputs, over 8 pi) and the two
// channels (over 4 pi): one loop with 5 outputs did not vectorise (measured 8e7 against 2.5e8
// pairs per second for the Stokeslet image on one thread).

/// Stokes part of the Stokeslet image, `-S(R) f` (over `8 pi`).
#[inline(always)]
fn image_stokeslet_stokes_pair<V: Arith>(dx: V, dy: V, dz: V, _tz: V, _sz: V, f: [V; 3]) -> [V; 3] {
    let u = stokeslet_pair(dx, dy, dz, f);
    [-u[0], -u[1], -u[2]]
}

/// Channels `[Psi, X]` of the Stokeslet image (over `4 pi`): `Psi = -h (M f).R / R^3`,
/// `X = -h f3 / R`, `h = -sz`.
#[inline(always)]
fn image_stokeslet_channels_pair<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    _tz: V,
    sz: V,
    f: [V; 3],
) -> [V; 2] {
    let h = -sz;
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rg = (dx * f[0] + dy * f[1] - dz * f[2]) * ri3;
    [-h * rg, -h * f[2] * ri]
}

/// Stokes part of the Stokeslet image with its pressure, `[-S(R) f, -2 (R.f) / R^3]` (over
/// `8 pi`), for the traction FMM.
#[inline(always)]
fn image_stokeslet_pressure_stokes_pair<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    _tz: V,
    _sz: V,
    f: [V; 3],
) -> [V; 4] {
    let u = stokeslet_pressure_pair(dx, dy, dz, f);
    [-u[0], -u[1], -u[2], -u[3]]
}

/// Stokes part of the double-layer image (over `8 pi`, density `[q, n]`):
/// `-[((Mn).grad S) q + ((Mq).grad S) n] = -{[-(R.Mn) q + (R.q) Mn - (R.Mq) n + (R.n) Mq] / R^3
/// + R [2 (Mq.n) / R^3 - 3 ((R.Mn)(R.q) + (R.Mq)(R.n)) / R^5]}`.
#[inline(always)]
fn image_stresslet_stokes_pair<V: Arith>(dx: V, dy: V, dz: V, _tz: V, _sz: V, v: [V; 6]) -> [V; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let (q0, q1, q2, n0, n1, n2) = (v[0], v[1], v[2], v[3], v[4], v[5]);
    let rq = dx * q0 + dy * q1 + dz * q2;
    let rn = dx * n0 + dy * n1 + dz * n2;
    let rmq = dx * q0 + dy * q1 - dz * q2;
    let rmn = dx * n0 + dy * n1 - dz * n2;
    let mqn = q0 * n0 + q1 * n1 - q2 * n2;
    let cr = mqn * 2.0 * ri3 - (rmn * rq + rmq * rn) * 3.0 * ri5;
    [
        -((-rmn * q0 + rq * n0 - rmq * n0 + rn * q0) * ri3 + dx * cr),
        -((-rmn * q1 + rq * n1 - rmq * n1 + rn * q1) * ri3 + dy * cr),
        -((-rmn * q2 - rq * n2 - rmq * n2 - rn * q2) * ri3 + dz * cr),
    ]
}

/// Channels `[Psi, X]` of the double-layer image (over `4 pi`, `h = -sz`):
/// `Psi = A.R / R^3 + 2 h (3 (Mq.R)(Mn.R) - R^2 (q.n)) / R^5` with `A = n3 Mq + q3 Mn +
/// 2 (q.n) e3`, `X = (2 q3 n3 - q.n) / R + h B.R / R^3` with `B = q3 Mn + n3 Mq`.
#[inline(always)]
fn image_stresslet_channels_pair<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    _tz: V,
    sz: V,
    v: [V; 6],
) -> [V; 2] {
    let h = -sz;
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let (q0, q1, q2, n0, n1, n2) = (v[0], v[1], v[2], v[3], v[4], v[5]);
    let rmq = dx * q0 + dy * q1 - dz * q2;
    let rmn = dx * n0 + dy * n1 - dz * n2;
    let qn = q0 * n0 + q1 * n1 + q2 * n2;
    let r2 = dx * dx + dy * dy + dz * dz;
    let ar = n2 * rmq + q2 * rmn + qn * 2.0 * dz;
    let psi = ar * ri3 + h * 2.0 * (rmq * 3.0 * rmn - r2 * qn) * ri5;
    let br = q2 * rmn + n2 * rmq;
    let chi = (q2 * 2.0 * n2 - qn) * ri + h * br * ri3;
    [psi, chi]
}

/// Stokes part of both images, density `[f, q, n]` (over `8 pi`; the double-layer part above
/// carries its own sign).
#[inline(always)]
fn image_both_stokes_pair<V: Arith>(dx: V, dy: V, dz: V, tz: V, sz: V, v: [V; 9]) -> [V; 3] {
    let a = image_stokeslet_stokes_pair(dx, dy, dz, tz, sz, [v[0], v[1], v[2]]);
    let b = image_stresslet_stokes_pair(dx, dy, dz, tz, sz, [v[3], v[4], v[5], v[6], v[7], v[8]]);
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// Channels of both images, density `[f, q, n]` (over `4 pi`).
#[inline(always)]
fn image_both_channels_pair<V: Arith>(dx: V, dy: V, dz: V, tz: V, sz: V, v: [V; 9]) -> [V; 2] {
    let a = image_stokeslet_channels_pair(dx, dy, dz, tz, sz, [v[0], v[1], v[2]]);
    let b = image_stresslet_channels_pair(dx, dy, dz, tz, sz, [v[3], v[4], v[5], v[6], v[7], v[8]]);
    [a[0] + b[0], a[1] + b[1]]
}

/// The two Laplace channels of the equivalent kernel, `[a/r, b/r]` (over `4 pi`).
#[inline(always)]
fn laplace2_pair<V: Arith>(dx: V, dy: V, dz: V, v: [V; 2]) -> [V; 2] {
    let ri = inv_r(dx, dy, dz);
    [v[0] * ri, v[1] * ri]
}

/// Velocity at a target (height `tz`) of the channel charges `[a, b]` (over `4 pi`):
/// `x3 grad Psi - e3 Psi + grad X`, `Psi = a / r`, `X = b / r`.
#[inline(always)]
fn channel_velocity_pair<V: Arith>(dx: V, dy: V, dz: V, tz: V, _sz: V, v: [V; 2]) -> [V; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let g = -(tz * v[0] + v[1]) * ri3;
    [dx * g, dy * g, dz * g - v[0] * ri]
}

/// Traction at a target (height `tz`, normal `n`) of the channel charges `[a, b]` (over
/// `4 pi`): `-2 d3 Psi n + 2 x3 H(Psi) n` (the stress of `x3 grad Psi - e3 Psi`, whose pressure
/// is `2 d3 Psi`) plus `2 H(X) n` (a potential flow).
#[inline(always)]
fn channel_traction_pair<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    tz: V,
    _sz: V,
    n: [V; 3],
    v: [V; 2],
) -> [V; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let rn = dx * n[0] + dy * n[1] + dz * n[2];
    let w = (tz * v[0] + v[1]) * 2.0;
    let cn = v[0] * 2.0 * dz * ri3 - w * ri3;
    let cx = w * 3.0 * rn * ri5;
    [
        cn * n[0] + cx * dx,
        cn * n[1] + cx * dy,
        cn * n[2] + cx * dz,
    ]
}

/// [`StokesSourceLaplace2Velocity`] in one lane loop (3 outputs vectorise): the Stokes part
/// `[f, m]` over `8 pi` written as half of it over `4 pi`, plus [`channel_velocity_pair`].
#[inline(always)]
fn equivalent_velocity_pair<V: Arith>(dx: V, dy: V, dz: V, tz: V, sz: V, v: [V; 6]) -> [V; 3] {
    let u = stokes_source_pair(dx, dy, dz, [v[0], v[1], v[2], v[3]]);
    let c = channel_velocity_pair(dx, dy, dz, tz, sz, [v[4], v[5]]);
    [u[0] * 0.5 + c[0], u[1] * 0.5 + c[1], u[2] * 0.5 + c[2]]
}

/// Fast loops of the channel kernels (the Stokes parts over `8 pi`, the channels over `4 pi`).
pub mod p2p_split {
    use super::*;
    const S8: f64 = 1.0 / (8.0 * PI);
    const S4: f64 = 1.0 / (4.0 * PI);
    macro_rules! loops {
        ($m:ident, $sd:literal, $td:literal, $scale:expr, $pair:ident, $form:ident) => {
            #[doc(hidden)]
            pub mod $m {
                use super::*;
                p2p_eval!($form, $sd, $td, $scale, $pair);
            }
        };
    }
    loops!(
        img_stokeslet_u,
        3,
        3,
        S8,
        image_stokeslet_stokes_pair,
        heights
    );
    loops!(
        img_stokeslet_c,
        3,
        2,
        S4,
        image_stokeslet_channels_pair,
        heights
    );
    loops!(
        img_stokeslet_p,
        3,
        4,
        S8,
        image_stokeslet_pressure_stokes_pair,
        heights
    );
    loops!(
        img_stresslet_u,
        6,
        3,
        S8,
        image_stresslet_stokes_pair,
        heights
    );
    loops!(
        img_stresslet_c,
        6,
        2,
        S4,
        image_stresslet_channels_pair,
        heights
    );
    loops!(img_both_u, 9, 3, S8, image_both_stokes_pair, heights);
    loops!(img_both_c, 9, 2, S4, image_both_channels_pair, heights);
    loops!(laplace2, 2, 2, S4, laplace2_pair, plain);
    loops!(
        equivalent_velocity,
        6,
        3,
        S4,
        equivalent_velocity_pair,
        heights
    );
    loops!(channel_traction, 2, 3, S4, channel_traction_pair, normal);
}

/// The channel components `4, 5` of a 6-component source block.
fn channels<'a>(s: &Sources<'a>) -> Sources<'a> {
    let n = s.len();
    Sources {
        x: s.x,
        y: s.y,
        z: s.z,
        q: &s.q[4 * n..6 * n],
    }
}

macro_rules! split_kernel {
    ($(#[$doc:meta])* $name:ident, $sd:literal, $td:literal, |$s:ident, $t:ident, $out:ident| $body:expr) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, Default)]
        pub struct $name;
        impl Kernel for $name {
            fn source_dim(&self) -> usize {
                $sd
            }
            fn target_dim(&self) -> usize {
                $td
            }
            fn p2p(&self, $s: &Sources<'_>, $t: &Targets<'_>, $out: &mut [f64]) {
                $body
            }
        }
    };
}

split_kernel!(
    /// Check-surface channels `[u(3), Psi, X]` of the Stokeslet image (module docs), for a
    /// source stored at its image point. Source data `f`.
    ImageStokesletSplit, 3, 5, |s, t, out| {
        p2p_split::img_stokeslet_u::eval(s, t, out);
        p2p_split::img_stokeslet_c::eval(s, t, &mut out[3 * t.len()..]);
    }
);
split_kernel!(
    /// Check-surface channels `[u(3), Psi, X]` of the wall double-layer image. Source data
    /// `[q, n]`.
    ImageStressletSplit, 6, 5, |s, t, out| {
        p2p_split::img_stresslet_u::eval(s, t, out);
        p2p_split::img_stresslet_c::eval(s, t, &mut out[3 * t.len()..]);
    }
);
split_kernel!(
    /// Check-surface channels of the Stokeslet plus double-layer image. Source data `[f, q, n]`.
    ImageStokesletStressletSplit, 9, 5, |s, t, out| {
        p2p_split::img_both_u::eval(s, t, out);
        p2p_split::img_both_c::eval(s, t, &mut out[3 * t.len()..]);
    }
);
split_kernel!(
    /// Check-surface channels `[u(3), p, Psi, X]` of the Stokeslet image (traction FMM).
    ImageStokesletPressureSplit, 3, 6, |s, t, out| {
        p2p_split::img_stokeslet_p::eval(s, t, out);
        p2p_split::img_stokeslet_c::eval(s, t, &mut out[4 * t.len()..]);
    }
);
split_kernel!(
    /// Equivalent kernel of the wall FMM: Stokeslet and point source `[f, m]` (as
    /// [`StokesSource`]) plus two Laplace charges `a`, `b`; outputs `[u(3), a/(4 pi r),
    /// b/(4 pi r)]` on the check surfaces.
    StokesSourceLaplace2, 6, 5, |s, t, out| {
        p2p::stokes_source::eval(s, t, out);
        p2p_split::laplace2::eval(&channels(s), t, &mut out[3 * t.len()..]);
    }
);
split_kernel!(
    /// [`StokesSourceLaplace2`] with the Stokes part's pressure: `[u(3), p, Psi, X]` (traction).
    StokesSourcePressureLaplace2, 6, 6, |s, t, out| {
        p2p::stokes_source_pressure::eval(s, t, out);
        p2p_split::laplace2::eval(&channels(s), t, &mut out[4 * t.len()..]);
    }
);
split_kernel!(
    /// Velocity at the targets of [`StokesSourceLaplace2`] densities: the Stokes part plus
    /// `x3 grad Psi - e3 Psi + grad X` (L2P and M2P of the wall FMM).
    StokesSourceLaplace2Velocity, 6, 3, |s, t, out| {
        p2p_split::equivalent_velocity::eval(s, t, out)
    }
);

/// Traction at the targets of [`StokesSourceLaplace2`] densities (L2P and M2P of the wall
/// traction FMM).
#[derive(Clone, Copy, Debug, Default)]
pub struct StokesSourceLaplace2Traction;
impl TargetKernel for StokesSourceLaplace2Traction {
    fn source_dim(&self) -> usize {
        6
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
        p2p_traction::stokes_source::eval(s, t, out);
        p2p_split::channel_traction::eval(&channels(s), t, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A channel kernel, the full image kernel it splits, their source dimension.
    type Pair = (Box<dyn Kernel>, Box<dyn Kernel>, usize);

    fn eval(k: &dyn Kernel, y: [f64; 3], q: &[f64], x: [f64; 3]) -> Vec<f64> {
        let mut out = vec![0.0; k.target_dim()];
        k.p2p(
            &Sources {
                x: &[y[0]],
                y: &[y[1]],
                z: &[y[2]],
                q,
            },
            &Targets {
                x: &[x[0]],
                y: &[x[1]],
                z: &[x[2]],
            },
            &mut out,
        );
        out
    }

    /// The channels recombined at the target, `u + x3 grad Psi - e3 Psi + grad X` (gradients by
    /// central differences), equal the full image kernels, above and below the wall.
    #[test]
    fn split_channels_recombine_to_the_image_kernels() {
        let mut seed = 7u64;
        let mut rnd = || crate::test_rng::uniform(&mut seed) - 0.5;
        let pairs: [Pair; 3] = [
            (
                Box::new(ImageStokesletSplit),
                Box::new(BlakeImageStokeslet),
                3,
            ),
            (
                Box::new(ImageStressletSplit),
                Box::new(BlakeImageStresslet),
                6,
            ),
            (
                Box::new(ImageStokesletStressletSplit),
                Box::new(BlakeImageStokesletStresslet),
                9,
            ),
        ];
        let mut worst = 0.0f64;
        for (split, full, sd) in &pairs {
            for _ in 0..40 {
                // Image point below the wall; targets above it and below (check surfaces).
                let y = [rnd(), rnd(), -(0.05 + 2.0 * (rnd() + 0.5))];
                let x = [3.0 * rnd(), 3.0 * rnd(), 3.0 * rnd() + 0.6];
                let q: Vec<f64> = (0..*sd).map(|_| rnd()).collect();
                let c = eval(split.as_ref(), y, &q, x);
                let d = 1e-5;
                let grad = |ch: usize| -> [f64; 3] {
                    std::array::from_fn(|k| {
                        let (mut a, mut b) = (x, x);
                        a[k] += d;
                        b[k] -= d;
                        (eval(split.as_ref(), y, &q, a)[ch] - eval(split.as_ref(), y, &q, b)[ch])
                            / (2.0 * d)
                    })
                };
                let (gp, gx) = (grad(3), grad(4));
                let u: Vec<f64> = (0..3)
                    .map(|i| c[i] + x[2] * gp[i] - if i == 2 { c[3] } else { 0.0 } + gx[i])
                    .collect();
                let e = eval(full.as_ref(), y, &q, x);
                let scale = e.iter().map(|v| v.abs()).fold(0.0, f64::max);
                for i in 0..3 {
                    worst = worst.max((u[i] - e[i]).abs() / scale);
                }
            }
        }
        eprintln!("split vs full image kernel: {worst:.2e}");
        assert!(worst < 1e-7, "split vs full image kernel: {worst:.2e}");
    }

    /// The target-side traction of the channels is the stress of the target-side velocity:
    /// `-p n + (grad u + grad u^T) n` with `p` the Stokes part's pressure plus `2 d3 Psi`.
    #[test]
    fn channel_traction_is_the_stress_of_the_channel_velocity() {
        let y = [0.1, -0.2, 0.3];
        let q = [0.3, -0.7, 0.4, 0.9, -0.6, 0.8];
        let vel = StokesSourceLaplace2Velocity;
        let pres = StokesSourcePressure;
        let mut worst = 0.0f64;
        for x in [[1.1, 0.4, 0.9], [-0.7, 1.3, 2.1], [0.2, -1.5, 0.4]] {
            let n = [0.48, -0.6, 0.64];
            let d = 1e-5;
            let grad: Vec<[f64; 3]> = (0..3)
                .map(|k| {
                    let (mut a, mut b) = (x, x);
                    a[k] += d;
                    b[k] -= d;
                    let (ua, ub) = (eval(&vel, y, &q, a), eval(&vel, y, &q, b));
                    std::array::from_fn(|j| (ua[j] - ub[j]) / (2.0 * d))
                })
                .collect(); // grad[k][j] = d_k u_j
            let r = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
            let rr = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
            // Stokes part's pressure (over 8 pi) plus 2 d3 Psi, Psi = a / (4 pi r).
            let p = eval(&pres, y, &q[..4], x)[3] - 2.0 * q[4] * r[2] / (4.0 * PI * rr.powi(3));
            let mut t = [0.0; 3];
            for (i, ti) in t.iter_mut().enumerate() {
                *ti = -p * n[i];
                for j in 0..3 {
                    *ti += (grad[i][j] + grad[j][i]) * n[j];
                }
            }
            let mut out = [0.0; 3];
            StokesSourceLaplace2Traction.p2p(
                &Sources {
                    x: &[y[0]],
                    y: &[y[1]],
                    z: &[y[2]],
                    q: &q,
                },
                &NormalTargets {
                    t: Targets {
                        x: &[x[0]],
                        y: &[x[1]],
                        z: &[x[2]],
                    },
                    nx: &[n[0]],
                    ny: &[n[1]],
                    nz: &[n[2]],
                },
                &mut out,
            );
            let scale = t.iter().map(|v| v.abs()).fold(0.0, f64::max);
            for i in 0..3 {
                worst = worst.max((out[i] - t[i]).abs() / scale);
            }
        }
        eprintln!("channel traction vs stress: {worst:.2e}");
        assert!(worst < 1e-7, "channel traction vs stress: {worst:.2e}");
    }
}
