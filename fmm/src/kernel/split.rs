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

/// `((a.grad) S(R)) b` with `S_ij = d_ij / R + R_i R_j / R^3`:
/// `[-(a.R) b + a (R.b) + R (a.b)] / R^3 - 3 R (R.a)(R.b) / R^5`.
#[inline(always)]
fn stokeslet_gradient(x: [f64; 3], ri3: f64, ri5: f64, a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    let ar = a[0] * x[0] + a[1] * x[1] + a[2] * x[2];
    let br = b[0] * x[0] + b[1] * x[1] + b[2] * x[2];
    let ab = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let c = ab * ri3 - 3.0 * ar * br * ri5;
    std::array::from_fn(|i| (a[i] * br - ar * b[i]) * ri3 + x[i] * c)
}

/// Check-surface channels `[u(3), Psi, X]` of the Stokeslet image (source at its image point,
/// `h = -sz`), all over `4 pi` (the driver's scale).
#[inline(always)]
fn image_stokeslet_split_pair(
    dx: f64,
    dy: f64,
    dz: f64,
    _tz: f64,
    sz: f64,
    f: [f64; 3],
) -> [f64; 5] {
    let h = -sz;
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rf = (dx * f[0] + dy * f[1] + dz * f[2]) * ri3;
    let rg = (dx * f[0] + dy * f[1] - dz * f[2]) * ri3;
    [
        -0.5 * (f[0] * ri + dx * rf),
        -0.5 * (f[1] * ri + dy * rf),
        -0.5 * (f[2] * ri + dz * rf),
        -h * rg,
        -h * f[2] * ri,
    ]
}

/// Check-surface channels `[u(3), Psi, X]` of the wall double-layer image, density `[q, n]`
/// (source at its image point, `h = -sz`), over `4 pi`; signs as in [`super::Stresslet`] and
/// [`super::BlakeImageStresslet`].
#[inline(always)]
fn image_stresslet_split_pair(
    dx: f64,
    dy: f64,
    dz: f64,
    _tz: f64,
    sz: f64,
    v: [f64; 6],
) -> [f64; 5] {
    let h = -sz;
    let x = [dx, dy, dz];
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let q = [v[0], v[1], v[2]];
    let n = [v[3], v[4], v[5]];
    let mq = [q[0], q[1], -q[2]];
    let mn = [n[0], n[1], -n[2]];
    let a = stokeslet_gradient(x, ri3, ri5, mn, q);
    let b = stokeslet_gradient(x, ri3, ri5, mq, n);
    let qn = q[0] * n[0] + q[1] * n[1] + q[2] * n[2];
    let dot = |c: [f64; 3]| c[0] * dx + c[1] * dy + c[2] * dz;
    let psi_dir: [f64; 3] =
        std::array::from_fn(|i| n[2] * mq[i] + q[2] * mn[i] + if i == 2 { 2.0 * qn } else { 0.0 });
    let (mqr, mnr) = (dot(mq), dot(mn));
    let mqmn = mq[0] * mn[0] + mq[1] * mn[1] + mq[2] * mn[2];
    let r2 = dx * dx + dy * dy + dz * dz;
    let psi = dot(psi_dir) * ri3 + 2.0 * h * (3.0 * mqr * mnr - r2 * mqmn) * ri5;
    let x_dir: [f64; 3] = std::array::from_fn(|i| q[2] * mn[i] + n[2] * mq[i]);
    let chi = (2.0 * q[2] * n[2] - qn) * ri + h * dot(x_dir) * ri3;
    [
        -0.5 * (a[0] + b[0]),
        -0.5 * (a[1] + b[1]),
        -0.5 * (a[2] + b[2]),
        psi,
        chi,
    ]
}

/// Both image channels, density `[f, q, n]`, over `4 pi`.
#[inline(always)]
fn image_both_split_pair(dx: f64, dy: f64, dz: f64, tz: f64, sz: f64, v: [f64; 9]) -> [f64; 5] {
    let a = image_stokeslet_split_pair(dx, dy, dz, tz, sz, [v[0], v[1], v[2]]);
    let b = image_stresslet_split_pair(dx, dy, dz, tz, sz, [v[3], v[4], v[5], v[6], v[7], v[8]]);
    std::array::from_fn(|i| a[i] + b[i])
}

/// Check-surface channels `[u(3), p, Psi, X]` of the Stokeslet image for the traction FMM:
/// the Stokes part's pressure `-2 (R.f) / (8 pi R^3)` added (the channels carry their own).
#[inline(always)]
fn image_stokeslet_pressure_split_pair(
    dx: f64,
    dy: f64,
    dz: f64,
    tz: f64,
    sz: f64,
    f: [f64; 3],
) -> [f64; 6] {
    let c = image_stokeslet_split_pair(dx, dy, dz, tz, sz, f);
    let ri = inv_r(dx, dy, dz);
    let p = -(dx * f[0] + dy * f[1] + dz * f[2]) * ri * ri * ri;
    [c[0], c[1], c[2], p, c[3], c[4]]
}

/// Equivalent kernel with the channels: `[f, m, a, b] -> [u(3), Psi = a/R, X = b/R]` over
/// `4 pi` (the Stokes part `StokesSource` is over `8 pi`).
#[inline(always)]
fn stokes_source_laplace2_pair(dx: f64, dy: f64, dz: f64, v: [f64; 6]) -> [f64; 5] {
    let u = stokes_source_pair(dx, dy, dz, [v[0], v[1], v[2], v[3]]);
    let ri = inv_r(dx, dy, dz);
    [0.5 * u[0], 0.5 * u[1], 0.5 * u[2], v[4] * ri, v[5] * ri]
}

/// [`stokes_source_laplace2_pair`] with the Stokes part's pressure: `[u(3), p, Psi, X]`.
#[inline(always)]
fn stokes_source_pressure_laplace2_pair(dx: f64, dy: f64, dz: f64, v: [f64; 6]) -> [f64; 6] {
    let u = stokes_source_pressure_pair(dx, dy, dz, [v[0], v[1], v[2], v[3]]);
    let ri = inv_r(dx, dy, dz);
    [
        0.5 * u[0],
        0.5 * u[1],
        0.5 * u[2],
        0.5 * u[3],
        v[4] * ri,
        v[5] * ri,
    ]
}

/// Velocity at a target (height `tz`) of the equivalent kernel with channels:
/// `u = StokesSource(f, m) + x3 grad Psi - e3 Psi + grad X`, `Psi = a/(4 pi r)`, `X = b/(4 pi r)`.
#[inline(always)]
fn stokes_source_laplace2_velocity_pair(
    dx: f64,
    dy: f64,
    dz: f64,
    tz: f64,
    _sz: f64,
    v: [f64; 6],
) -> [f64; 3] {
    let u = stokes_source_pair(dx, dy, dz, [v[0], v[1], v[2], v[3]]);
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let g = -(tz * v[4] + v[5]) * ri3;
    [
        0.5 * u[0] + dx * g,
        0.5 * u[1] + dy * g,
        0.5 * u[2] + dz * g - v[4] * ri,
    ]
}

/// Traction at a target (height `tz`, normal `n`) of the equivalent kernel with channels:
/// the Stokes part's, plus `-2 d3 Psi n + 2 x3 H(Psi) n` (stress of `x3 grad Psi - e3 Psi`, whose
/// pressure is `2 d3 Psi`) plus `2 H(X) n` (a potential flow).
#[inline(always)]
fn stokes_source_laplace2_traction_pair(
    dx: f64,
    dy: f64,
    dz: f64,
    tz: f64,
    sz: f64,
    n: [f64; 3],
    v: [f64; 6],
) -> [f64; 3] {
    let t = stokes_source_traction_pair(dx, dy, dz, tz, sz, n, [v[0], v[1], v[2], v[3]]);
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let rn = dx * n[0] + dy * n[1] + dz * n[2];
    let w = 2.0 * (tz * v[4] + v[5]);
    let cn = 2.0 * v[4] * dz * ri3 - w * ri3;
    let cx = 3.0 * w * rn * ri5;
    [
        0.5 * t[0] + cn * n[0] + cx * dx,
        0.5 * t[1] + cn * n[1] + cx * dy,
        0.5 * t[2] + cn * n[2] + cx * dz,
    ]
}

/// Fast loops of the channel kernels.
pub mod p2p_split {
    use super::*;
    const S: f64 = 1.0 / (4.0 * PI);
    /// [`super::ImageStokesletSplit`].
    pub mod image_stokeslet {
        use super::*;
        simd_p2p_abs!(eval, 3, 5, S, image_stokeslet_split_pair);
    }
    /// [`super::ImageStressletSplit`].
    pub mod image_stresslet {
        use super::*;
        simd_p2p_abs!(eval, 6, 5, S, image_stresslet_split_pair);
    }
    /// [`super::ImageStokesletStressletSplit`].
    pub mod image_both {
        use super::*;
        simd_p2p_abs!(eval, 9, 5, S, image_both_split_pair);
    }
    /// [`super::ImageStokesletPressureSplit`].
    pub mod image_stokeslet_pressure {
        use super::*;
        simd_p2p_abs!(eval, 3, 6, S, image_stokeslet_pressure_split_pair);
    }
    /// [`super::StokesSourceLaplace2`].
    pub mod equivalent {
        use super::*;
        simd_p2p!(eval, 6, 5, S, stokes_source_laplace2_pair);
    }
    /// [`super::StokesSourcePressureLaplace2`].
    pub mod equivalent_pressure {
        use super::*;
        simd_p2p!(eval, 6, 6, S, stokes_source_pressure_laplace2_pair);
    }
    /// [`super::StokesSourceLaplace2Velocity`].
    pub mod equivalent_velocity {
        use super::*;
        simd_p2p_abs!(eval, 6, 3, S, stokes_source_laplace2_velocity_pair);
    }
    /// [`super::StokesSourceLaplace2Traction`].
    pub mod equivalent_traction {
        use super::*;
        simd_p2p_n!(eval, 6, 3, S, stokes_source_laplace2_traction_pair);
    }
}

macro_rules! split_kernel {
    ($(#[$doc:meta])* $name:ident, $sd:literal, $td:literal, $eval:path) => {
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
            fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
                $eval(s, t, out)
            }
        }
    };
}

split_kernel!(
    /// Check-surface channels `[u(3), Psi, X]` of the Stokeslet image (module docs), for a
    /// source stored at its image point. Source data `f`.
    ImageStokesletSplit, 3, 5, p2p_split::image_stokeslet::eval
);
split_kernel!(
    /// Check-surface channels `[u(3), Psi, X]` of the wall double-layer image. Source data
    /// `[q, n]`.
    ImageStressletSplit, 6, 5, p2p_split::image_stresslet::eval
);
split_kernel!(
    /// Check-surface channels of the Stokeslet plus double-layer image. Source data `[f, q, n]`.
    ImageStokesletStressletSplit, 9, 5, p2p_split::image_both::eval
);
split_kernel!(
    /// Check-surface channels `[u(3), p, Psi, X]` of the Stokeslet image (traction FMM).
    ImageStokesletPressureSplit, 3, 6, p2p_split::image_stokeslet_pressure::eval
);
split_kernel!(
    /// Equivalent kernel of the wall FMM: Stokeslet and point source `[f, m]` (as
    /// [`StokesSource`]) plus two Laplace charges `a`, `b`; outputs `[u(3), a/(4 pi r),
    /// b/(4 pi r)]` on the check surfaces.
    StokesSourceLaplace2, 6, 5, p2p_split::equivalent::eval
);
split_kernel!(
    /// [`StokesSourceLaplace2`] with the Stokes part's pressure: `[u(3), p, Psi, X]` (traction).
    StokesSourcePressureLaplace2, 6, 6, p2p_split::equivalent_pressure::eval
);
split_kernel!(
    /// Velocity at the targets of [`StokesSourceLaplace2`] densities: the Stokes part plus
    /// `x3 grad Psi - e3 Psi + grad X` (L2P and M2P of the wall FMM).
    StokesSourceLaplace2Velocity, 6, 3, p2p_split::equivalent_velocity::eval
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
        p2p_split::equivalent_traction::eval(s, t, out)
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
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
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
