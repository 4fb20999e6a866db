//! Point kernels behind one trait, with SIMD-friendly P2P loops.
//!
//! All kernels use unit viscosity and `r = x - y` (target minus source); a pair with `r = 0`
//! (the self pair) contributes nothing. Data are structure-of-arrays: source coordinates
//! `x, y, z` (length `m`) and densities `q[c * m + s]` (component `c` of source `s`); outputs
//! `out[i * n + t]` (component `i` of target `t`, `n` targets) are *accumulated*.
//!
//! The hot loops are written over fixed lanes of [`LANES`] sources with one accumulator per lane
//! and a fixed-order lane reduction: LLVM vectorises them (AVX-512/AVX2 chosen at run time),
//! and the result does not depend on the instruction set (no FMA contraction, same order).

use crate::green;
use std::f64::consts::PI;

/// Number of sources processed together in the P2P loops (one SIMD register of 8 doubles).
pub const LANES: usize = 8;

/// A block of sources: coordinates and densities (`q[c * len + s]`).
#[derive(Clone, Copy, Debug)]
pub struct Sources<'a> {
    /// x coordinates.
    pub x: &'a [f64],
    /// y coordinates.
    pub y: &'a [f64],
    /// z coordinates.
    pub z: &'a [f64],
    /// densities, component-major: `q[c * len + s]`.
    pub q: &'a [f64],
}

impl Sources<'_> {
    /// Number of sources.
    pub fn len(&self) -> usize {
        self.x.len()
    }
    /// Whether the block is empty.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}

/// A block of targets.
#[derive(Clone, Copy, Debug)]
pub struct Targets<'a> {
    /// x coordinates.
    pub x: &'a [f64],
    /// y coordinates.
    pub y: &'a [f64],
    /// z coordinates.
    pub z: &'a [f64],
}

impl Targets<'_> {
    /// Number of targets.
    pub fn len(&self) -> usize {
        self.x.len()
    }
    /// Whether the block is empty.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}

/// A linear point kernel `u_i(x_t) += sum_s K_ic(x_t, y_s) q_c(y_s)`.
pub trait Kernel: Send + Sync {
    /// Components per source (including fixed auxiliary data such as normals).
    fn source_dim(&self) -> usize;
    /// Components per target.
    fn target_dim(&self) -> usize;
    /// Accumulate the field of the source block at the target block into `out[i * n + t]`.
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]);
}

#[inline(always)]
fn lane_sum(a: &[f64; LANES]) -> f64 {
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

/// Generic P2P driver: `f(dx, dy, dz, z_target, z_source, q) -> contribution` (unscaled),
/// multiplied by `scale` at the end (the absolute heights serve the wall image kernels). `f`
/// must return 0 for `r = 0` without branching.
#[inline(always)]
fn driver<const SD: usize, const TD: usize, F>(
    s: &Sources<'_>,
    t: &Targets<'_>,
    out: &mut [f64],
    scale: f64,
    f: F,
) where
    F: Fn(f64, f64, f64, f64, f64, [f64; SD]) -> [f64; TD] + Copy,
{
    let ns = s.len();
    let nt = t.len();
    if ns == 0 || nt == 0 {
        return;
    }
    let sx = &s.x[..ns];
    let sy = &s.y[..ns];
    let sz = &s.z[..ns];
    let q: [&[f64]; SD] = std::array::from_fn(|c| &s.q[c * ns..(c + 1) * ns]);
    let out = &mut out[..TD * nt];
    let nch = ns / LANES * LANES;
    for i in 0..nt {
        let (xt, yt, zt) = (t.x[i], t.y[i], t.z[i]);
        let mut acc = [[0.0f64; LANES]; TD];
        let mut j = 0;
        while j < nch {
            let bx: &[f64; LANES] = sx[j..j + LANES].try_into().unwrap();
            let by: &[f64; LANES] = sy[j..j + LANES].try_into().unwrap();
            let bz: &[f64; LANES] = sz[j..j + LANES].try_into().unwrap();
            let bq: [&[f64; LANES]; SD] =
                std::array::from_fn(|c| q[c][j..j + LANES].try_into().unwrap());
            for l in 0..LANES {
                let qq: [f64; SD] = std::array::from_fn(|c| bq[c][l]);
                let v = f(xt - bx[l], yt - by[l], zt - bz[l], zt, bz[l], qq);
                for d in 0..TD {
                    acc[d][l] += v[d];
                }
            }
            j += LANES;
        }
        for j in nch..ns {
            let l = j - nch;
            let qq: [f64; SD] = std::array::from_fn(|c| q[c][j]);
            let v = f(xt - sx[j], yt - sy[j], zt - sz[j], zt, sz[j], qq);
            for d in 0..TD {
                acc[d][l] += v[d];
            }
        }
        for d in 0..TD {
            out[d * nt + i] += scale * lane_sum(&acc[d]);
        }
    }
}

/// `1/r`, or 0 at `r = 0` (a select, not a branch, in the vectorised loop).
#[inline(always)]
fn inv_r(dx: f64, dy: f64, dz: f64) -> f64 {
    let r2 = dx * dx + dy * dy + dz * dz;
    if r2 > 0.0 {
        1.0 / r2.sqrt()
    } else {
        0.0
    }
}

#[inline(always)]
fn laplace_pair(dx: f64, dy: f64, dz: f64, q: [f64; 1]) -> [f64; 1] {
    [q[0] * inv_r(dx, dy, dz)]
}

#[inline(always)]
fn stokeslet_pair(dx: f64, dy: f64, dz: f64, f: [f64; 3]) -> [f64; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rf = (dx * f[0] + dy * f[1] + dz * f[2]) * ri3;
    [
        f[0] * ri + dx * rf,
        f[1] * ri + dy * rf,
        f[2] * ri + dz * rf,
    ]
}

#[inline(always)]
fn stresslet_pair(dx: f64, dy: f64, dz: f64, qn: [f64; 6]) -> [f64; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri5 = ri2 * ri2 * ri;
    let rq = dx * qn[0] + dy * qn[1] + dz * qn[2];
    let rn = dx * qn[3] + dy * qn[4] + dz * qn[5];
    let c = rq * rn * ri5;
    [dx * c, dy * c, dz * c]
}

/// Stokeslet (`/ (8 pi)`) plus a point source of flux `m` (`u = m r / (4 pi r^3)`), both
/// scaled by `1 / (8 pi)` here: the source term is `2 m r / r^3`.
#[inline(always)]
fn stokes_source_pair(dx: f64, dy: f64, dz: f64, fm: [f64; 4]) -> [f64; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rf = (dx * fm[0] + dy * fm[1] + dz * fm[2] + 2.0 * fm[3]) * ri3;
    [
        fm[0] * ri + dx * rf,
        fm[1] * ri + dy * rf,
        fm[2] * ri + dz * rf,
    ]
}

/// Stokeslet `f` plus double layer `(q, n)`, all over `8 pi`: the double layer is
/// `-6 r (r.q)(r.n) / r^5`.
#[inline(always)]
fn stokeslet_stresslet_pair(dx: f64, dy: f64, dz: f64, v: [f64; 9]) -> [f64; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let rq = dx * v[3] + dy * v[4] + dz * v[5];
    let rn = dx * v[6] + dy * v[7] + dz * v[8];
    let c = (dx * v[0] + dy * v[1] + dz * v[2]) * ri3 - 6.0 * rq * rn * ri5;
    [v[0] * ri + dx * c, v[1] * ri + dy * c, v[2] * ri + dz * c]
}

macro_rules! simd_p2p {
    ($name:ident, $sd:literal, $td:literal, $scale:expr, $pair:ident) => {
        #[inline(always)]
        fn imp(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
            driver::<$sd, $td, _>(s, t, out, $scale, |dx, dy, dz, _tz, _sz, q| {
                $pair(dx, dy, dz, q)
            })
        }
        /// Runtime dispatch to the widest available SIMD instruction set.
        pub fn $name(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn w512(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
                    imp(s, t, out)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn w256(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
                    imp(s, t, out)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports the enabled features (checked just above).
                    return unsafe { w512(s, t, out) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: as above.
                    return unsafe { w256(s, t, out) };
                }
            }
            imp(s, t, out)
        }
    };
}

macro_rules! simd_p2p_abs {
    ($name:ident, $sd:literal, $td:literal, $scale:expr, $pair:ident) => {
        #[inline(always)]
        fn imp(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
            driver::<$sd, $td, _>(s, t, out, $scale, $pair)
        }
        /// Runtime dispatch to the widest available SIMD instruction set.
        pub fn $name(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn w512(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
                    imp(s, t, out)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn w256(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
                    imp(s, t, out)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports the enabled features (checked just above).
                    return unsafe { w512(s, t, out) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: as above.
                    return unsafe { w256(s, t, out) };
                }
            }
            imp(s, t, out)
        }
    };
}

/// Blake image Stokeslet for a source stored at its image point (`dz = x3 - y*3`,
/// `h = -y*3`), unscaled (`/ (8 pi)` applied by the driver): see [`BlakeImageStokeslet`].
#[inline(always)]
fn image_stokeslet_pair(dx: f64, dy: f64, dz: f64, _tz: f64, sz: f64, f: [f64; 3]) -> [f64; 3] {
    let h = -sz;
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let ri5 = ri3 * ri * ri;
    let xf = dx * f[0] + dy * f[1] + dz * f[2];
    let fe = [f[0], f[1], -f[2]];
    let xfe = dx * fe[0] + dy * fe[1] + dz * fe[2];
    let x = [dx, dy, dz];
    let mut v = [0.0; 3];
    for a in 0..3 {
        let pd = fe[a] * ri3 - 3.0 * x[a] * xfe * ri5;
        let d3 = if a == 2 { 1.0 } else { 0.0 };
        let sd = dz * pd + (x[a] * fe[2] - d3 * xfe) * ri3;
        v[a] = -(f[a] * ri + x[a] * xf * ri3) + 2.0 * h * h * pd - 2.0 * h * sd;
    }
    v
}

/// Image part of the wall double layer for a source stored at its image point, unscaled
/// (`-1 / (8 pi)` applied by the driver): the formula of [`image_stresslet_p2p_scalar`] with
/// `xi = (-dx, -dy, dz)`, `h = x3`.
#[inline(always)]
fn image_stresslet_pair(dx: f64, dy: f64, dz: f64, tz: f64, _sz: f64, v: [f64; 6]) -> [f64; 3] {
    let h = tz;
    let xi = [-dx, -dy, dz];
    let (q, n) = ([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let ri7 = ri5 * ri2;
    let qdn = q[0] * n[0] + q[1] * n[1] + q[2] * n[2];
    let xq = xi[0] * q[0] + xi[1] * q[1] + xi[2] * q[2];
    let xn = xi[0] * n[0] + xi[1] * n[1] + xi[2] * n[2];
    let trs = 2.0 * qdn;
    let xsx = 2.0 * xq * xn;
    let c3 = trs * ri3 - 3.0 * xsx * ri5;
    let mut u = [0.0; 3];
    for a in 0..3 {
        let sx = n[a] * xq + q[a] * xn;
        let e = if a == 2 { -1.0 } else { 1.0 };
        let d3 = if a == 2 { 1.0 } else { 0.0 };
        let aa = trs * xi[a] * ri3 - 3.0 * xsx * xi[a] * ri5;
        let bb = (-6.0 * sx - 3.0 * trs * xi[a]) * ri5 + 15.0 * xsx * xi[a] * ri7;
        let cc = xi[2] * bb + d3 * c3;
        let pp = -2.0 * xi[a] * ri3 - 2.0 * h * e * (2.0 * d3 * ri3 - 6.0 * xi[2] * xi[a] * ri5);
        u[a] = -qdn * pp - aa + 2.0 * h * h * e * bb - 2.0 * h * e * cc;
    }
    u
}

/// Both image parts, `[f, q, n]`, unscaled (`1 / (8 pi)` by the driver).
#[inline(always)]
fn image_both_pair(dx: f64, dy: f64, dz: f64, tz: f64, sz: f64, v: [f64; 9]) -> [f64; 3] {
    let a = image_stokeslet_pair(dx, dy, dz, tz, sz, [v[0], v[1], v[2]]);
    let b = image_stresslet_pair(dx, dy, dz, tz, sz, [v[3], v[4], v[5], v[6], v[7], v[8]]);
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Stokeslet velocity and pressure `[u, p]`, unscaled (`/ (8 pi)` by the driver):
/// `p = 2 (r.f) / r^3` (`green::stokeslet_pressure`).
#[inline(always)]
fn stokeslet_pressure_pair(dx: f64, dy: f64, dz: f64, f: [f64; 3]) -> [f64; 4] {
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rf = (dx * f[0] + dy * f[1] + dz * f[2]) * ri3;
    [
        f[0] * ri + dx * rf,
        f[1] * ri + dy * rf,
        f[2] * ri + dz * rf,
        2.0 * rf,
    ]
}

/// [`stokes_source_pair`] plus the pressure `2 (r.f) / r^3` (the point source has none).
#[inline(always)]
fn stokes_source_pressure_pair(dx: f64, dy: f64, dz: f64, fm: [f64; 4]) -> [f64; 4] {
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rf = (dx * fm[0] + dy * fm[1] + dz * fm[2]) * ri3;
    let rfm = rf + 2.0 * fm[3] * ri3;
    [
        fm[0] * ri + dx * rfm,
        fm[1] * ri + dy * rfm,
        fm[2] * ri + dz * rfm,
        2.0 * rf,
    ]
}

/// [`image_stokeslet_pair`] plus the image pressure
/// `P^img.f = -2 (X.f) / R^3 - 2 h (2 fe_3 / R^3 - 6 X_3 (X.fe) / R^5)` (`green::blake_image`).
#[inline(always)]
fn image_stokeslet_pressure_pair(
    dx: f64,
    dy: f64,
    dz: f64,
    tz: f64,
    sz: f64,
    f: [f64; 3],
) -> [f64; 4] {
    let v = image_stokeslet_pair(dx, dy, dz, tz, sz, f);
    let h = -sz;
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let ri5 = ri3 * ri * ri;
    let xf = dx * f[0] + dy * f[1] + dz * f[2];
    let xfe = dx * f[0] + dy * f[1] - dz * f[2];
    let p = -2.0 * xf * ri3 - 2.0 * h * (-2.0 * f[2] * ri3 - 6.0 * dz * xfe * ri5);
    [v[0], v[1], v[2], p]
}

/// Fast P2P loops, one module per kernel (each holds its own dispatch wrappers).
pub mod p2p {
    use super::*;
    /// Laplace `q / (4 pi r)`.
    pub mod laplace {
        use super::*;
        simd_p2p!(eval, 1, 1, 1.0 / (4.0 * PI), laplace_pair);
    }
    /// Stokeslet `(I/r + r r^T/r^3) f / (8 pi)`.
    pub mod stokeslet {
        use super::*;
        simd_p2p!(eval, 3, 3, 1.0 / (8.0 * PI), stokeslet_pair);
    }
    /// Double layer `-(3/(4 pi)) r (r.q)(r.n) / r^5`, density `[q, n]`.
    pub mod stresslet {
        use super::*;
        simd_p2p!(eval, 6, 3, -3.0 / (4.0 * PI), stresslet_pair);
    }
    /// Stokeslet plus point source, density `[f, m]`.
    pub mod stokes_source {
        use super::*;
        simd_p2p!(eval, 4, 3, 1.0 / (8.0 * PI), stokes_source_pair);
    }
    /// Stokeslet plus double layer, density `[f, q, n]`.
    pub mod stokeslet_stresslet {
        use super::*;
        simd_p2p!(eval, 9, 3, 1.0 / (8.0 * PI), stokeslet_stresslet_pair);
    }
    /// Blake image Stokeslet (source at the image point).
    pub mod image_stokeslet {
        use super::*;
        simd_p2p_abs!(eval, 3, 3, 1.0 / (8.0 * PI), image_stokeslet_pair);
    }
    /// Wall double-layer image (source at the image point).
    pub mod image_stresslet {
        use super::*;
        simd_p2p_abs!(eval, 6, 3, -1.0 / (8.0 * PI), image_stresslet_pair);
    }
    /// Both image parts.
    pub mod image_both {
        use super::*;
        simd_p2p_abs!(eval, 9, 3, 1.0 / (8.0 * PI), image_both_pair);
    }
    /// Stokeslet velocity and pressure.
    pub mod stokeslet_pressure {
        use super::*;
        simd_p2p!(eval, 3, 4, 1.0 / (8.0 * PI), stokeslet_pressure_pair);
    }
    /// Stokeslet plus point source, velocity and pressure.
    pub mod stokes_source_pressure {
        use super::*;
        simd_p2p!(eval, 4, 4, 1.0 / (8.0 * PI), stokes_source_pressure_pair);
    }
    /// Blake image Stokeslet, velocity and pressure.
    pub mod image_stokeslet_pressure {
        use super::*;
        simd_p2p_abs!(eval, 3, 4, 1.0 / (8.0 * PI), image_stokeslet_pressure_pair);
    }
}

/// Stokeslet velocity and pressure `[u, p]`: `u = S f / (8 pi)`, `p = 2 (r.f) / (8 pi r^3)`.
/// The check-surface kernel of the traction FMM (see [`StokesSourcePressure`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct StokesletPressure;
impl Kernel for StokesletPressure {
    fn source_dim(&self) -> usize {
        3
    }
    fn target_dim(&self) -> usize {
        4
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokeslet_pressure::eval(s, t, out)
    }
}

/// [`StokesSource`] with the pressure as a fourth output (source data `[f, m]`).
///
/// The equivalent kernel of the traction FMM. Matching the velocity alone on a downward check
/// surface fixes the interior flow but not its pressure: a Stokeslet layer `f = n` on a closed
/// surface has zero velocity inside and a constant pressure, so the local expansion's pressure
/// (and with it the traction) would be off by an uncontrolled constant. Matching the pressure
/// on the check surfaces as well (as PVFMM does for its Stokes pressure kernels) removes it.
#[derive(Clone, Copy, Debug, Default)]
pub struct StokesSourcePressure;
impl Kernel for StokesSourcePressure {
    fn source_dim(&self) -> usize {
        4
    }
    fn target_dim(&self) -> usize {
        4
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokes_source_pressure::eval(s, t, out)
    }
}

/// [`BlakeImageStokeslet`] with the image pressure as a fourth output (source at the image
/// point, source data `f`).
#[derive(Clone, Copy, Debug, Default)]
pub struct BlakeImageStokesletPressure;
impl Kernel for BlakeImageStokesletPressure {
    fn source_dim(&self) -> usize {
        3
    }
    fn target_dim(&self) -> usize {
        4
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::image_stokeslet_pressure::eval(s, t, out)
    }
}

/// Laplace single layer `u = q / (4 pi r)`: 1 source component, 1 target component.
#[derive(Clone, Copy, Debug, Default)]
pub struct Laplace;
impl Kernel for Laplace {
    fn source_dim(&self) -> usize {
        1
    }
    fn target_dim(&self) -> usize {
        1
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::laplace::eval(s, t, out)
    }
}

/// Stokeslet velocity `u = (I/r + r r^T / r^3) f / (8 pi)`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Stokeslet;
impl Kernel for Stokeslet {
    fn source_dim(&self) -> usize {
        3
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokeslet::eval(s, t, out)
    }
}

/// Stokes double layer `u_i = -(3/(4 pi)) r_i r_j r_k / r^5 q_j n_k`; source data `[q, n]`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Stresslet;
impl Kernel for Stresslet {
    fn source_dim(&self) -> usize {
        6
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stresslet::eval(s, t, out)
    }
}

/// Stokeslet plus a point source (`u = S f / (8 pi) + m r / (4 pi r^3)`), source data `[f, m]`.
///
/// The equivalent-density kernel of the double layer: a stresslet with `q.n != 0` has a net
/// flux `-(q.n)` through any enclosing surface, which Stokeslets alone cannot represent.
#[derive(Clone, Copy, Debug, Default)]
pub struct StokesSource;
impl Kernel for StokesSource {
    fn source_dim(&self) -> usize {
        4
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokes_source::eval(s, t, out)
    }
}

/// Stokeslet plus double layer in one pass; source data `[f, q, n]`.
#[derive(Clone, Copy, Debug, Default)]
pub struct StokesletStresslet;
impl Kernel for StokesletStresslet {
    fn source_dim(&self) -> usize {
        9
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokeslet_stresslet::eval(s, t, out)
    }
}

/// Image part of Blake's Stokeslet, for a source stored at its image point `y* = (y1, y2, -y3)`.
///
/// `u = (G^W(x, y) - S(x - y)) f / (8 pi)`: a Stokeslet, potential dipole and Stokeslet
/// doublet at `y*` (Blake 1971), regular for `x != y*`. Source data `f`.
#[derive(Clone, Copy, Debug, Default)]
pub struct BlakeImageStokeslet;
impl Kernel for BlakeImageStokeslet {
    fn source_dim(&self) -> usize {
        3
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::image_stokeslet::eval(s, t, out)
    }
}

/// Image part of the wall double layer, for a source stored at its image point `y*`.
///
/// With `T^W_ijk(y; x)` the stress at `y` of Blake's point force at pole `x`, the wall double
/// layer is `u_j(x) = -(1/(8 pi)) T^W_ijk(y; x) n_k q_i` (reciprocity); the image part uses
/// `T^W - T` (free-space stresslet removed), which as a function of `x` is singular only at
/// `x = y*`. Source data `[q, n]`.
#[derive(Clone, Copy, Debug, Default)]
pub struct BlakeImageStresslet;
impl Kernel for BlakeImageStresslet {
    fn source_dim(&self) -> usize {
        6
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::image_stresslet::eval(s, t, out)
    }
}

/// Image parts of the wall Stokeslet plus double layer; source data `[f, q, n]`.
#[derive(Clone, Copy, Debug, Default)]
pub struct BlakeImageStokesletStresslet;
impl Kernel for BlakeImageStokesletStresslet {
    fn source_dim(&self) -> usize {
        9
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::image_both::eval(s, t, out)
    }
}

/// Image part of Blake's Stokeslet as an explicit formula (see [`crate::green`]'s `image`):
/// with `X = x - y*`, `h = y3`, `e = (1, 1, -1)`:
/// `G^img_ij = -S_ij(X) + 2 h^2 e_j PD_ij(X) - 2 h e_j SD_ij(X)`,
/// `PD_ij = d_ij/R^3 - 3 X_i X_j / R^5`, `SD_ij = X_3 PD_ij + (d_j3 X_i - d_i3 X_j) / R^3`.
/// Density components start at `q[c0 * m]`.
pub fn image_stokeslet_p2p_scalar(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64], c0: usize) {
    let ns = s.len();
    let nt = t.len();
    let f: [&[f64]; 3] = std::array::from_fn(|c| &s.q[(c0 + c) * ns..(c0 + c + 1) * ns]);
    let scale = 1.0 / (8.0 * PI);
    for i in 0..nt {
        let mut acc = [0.0f64; 3];
        for j in 0..ns {
            let h = -s.z[j];
            let xr = [t.x[i] - s.x[j], t.y[i] - s.y[j], t.z[i] - s.z[j]];
            let r2 = xr[0] * xr[0] + xr[1] * xr[1] + xr[2] * xr[2];
            let ri = if r2 > 0.0 { 1.0 / r2.sqrt() } else { 0.0 };
            let ri3 = ri * ri * ri;
            let ri5 = ri3 * ri * ri;
            let fv = [f[0][j], f[1][j], f[2][j]];
            // e_j f_j, the mirrored force.
            let fe = [fv[0], fv[1], -fv[2]];
            let xf = xr[0] * fv[0] + xr[1] * fv[1] + xr[2] * fv[2];
            let xfe = xr[0] * fe[0] + xr[1] * fe[1] + xr[2] * fe[2];
            for a in 0..3 {
                // -S(X) f
                let mut v = -(fv[a] * ri + xr[a] * xf * ri3);
                // PD(X) fe = fe/R^3 - 3 X (X.fe)/R^5
                let pd = fe[a] * ri3 - 3.0 * xr[a] * xfe * ri5;
                // SD(X) fe = X3 PD fe + (X_a fe_3 - d_a3 (X.fe)) / R^3
                let d3 = if a == 2 { 1.0 } else { 0.0 };
                let sd = xr[2] * pd + (xr[a] * fe[2] - d3 * xfe) * ri3;
                v += 2.0 * h * h * pd - 2.0 * h * sd;
                acc[a] += v;
            }
        }
        for a in 0..3 {
            out[a * nt + i] += scale * acc[a];
        }
    }
}

/// Image part of the wall double layer, explicit. With the real source `y`, the target (pole)
/// `x`, `h = x3`, `xi = y - x* = (y1 - x1, y2 - x2, y3 + x3)`, `R = |xi|`, `e = (1, 1, -1)` and
/// the symmetric `S = n q^T + q n^T` (`tr S = 2 q.n`, `xi.S.xi = 2 (xi.q)(xi.n)`), contracting
/// `T^img_ijk(y; x) n_k q_i = -(q.n) P_j + S_ki d_k G^img_ij` term by term in Blake's image
/// system (`green::blake_image`) gives
/// - `A_j = tr S xi_j / R^3 - 3 (xi.S.xi) xi_j / R^5` (image Stokeslet),
/// - `B_j = (-6 (S xi)_j - 3 tr S xi_j) / R^5 + 15 (xi.S.xi) xi_j / R^7` (potential dipole),
/// - `C_j = xi_3 B_j + d_j3 (tr S / R^3 - 3 (xi.S.xi) / R^5)` (Stokeslet doublet),
/// - `P_j = -2 xi_j / R^3 - 2 h e_j (2 d_j3 / R^3 - 6 xi_3 xi_j / R^5)`,
///
/// and `u_j = -(1/(8 pi)) (-(q.n) P_j - A_j + 2 h^2 e_j B_j - 2 h e_j C_j)`. Tested against the
/// reference via `green::blake_image` ([`image_stresslet_p2p_reference`]).
pub fn image_stresslet_p2p_scalar(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64], c0: usize) {
    let ns = s.len();
    let nt = t.len();
    let qn: [&[f64]; 6] = std::array::from_fn(|c| &s.q[(c0 + c) * ns..(c0 + c + 1) * ns]);
    let scale = -1.0 / (8.0 * PI);
    for i in 0..nt {
        let (x0, x1, h) = (t.x[i], t.y[i], t.z[i]);
        let mut acc = [0.0f64; 3];
        for j in 0..ns {
            // s.z is the image height -y3, so xi3 = y3 + x3 = h - s.z.
            let xi = [s.x[j] - x0, s.y[j] - x1, h - s.z[j]];
            let q = [qn[0][j], qn[1][j], qn[2][j]];
            let n = [qn[3][j], qn[4][j], qn[5][j]];
            let r2 = xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2];
            let ri = if r2 > 0.0 { 1.0 / r2.sqrt() } else { 0.0 };
            let ri2 = ri * ri;
            let ri3 = ri2 * ri;
            let ri5 = ri3 * ri2;
            let ri7 = ri5 * ri2;
            let qdn = q[0] * n[0] + q[1] * n[1] + q[2] * n[2];
            let xq = xi[0] * q[0] + xi[1] * q[1] + xi[2] * q[2];
            let xn = xi[0] * n[0] + xi[1] * n[1] + xi[2] * n[2];
            let trs = 2.0 * qdn;
            let xsx = 2.0 * xq * xn;
            let c3 = trs * ri3 - 3.0 * xsx * ri5;
            for (a, acc_a) in acc.iter_mut().enumerate() {
                let sx = n[a] * xq + q[a] * xn;
                let e = if a == 2 { -1.0 } else { 1.0 };
                let d3 = if a == 2 { 1.0 } else { 0.0 };
                let aa = trs * xi[a] * ri3 - 3.0 * xsx * xi[a] * ri5;
                let bb = (-6.0 * sx - 3.0 * trs * xi[a]) * ri5 + 15.0 * xsx * xi[a] * ri7;
                let cc = xi[2] * bb + d3 * c3;
                let pp =
                    -2.0 * xi[a] * ri3 - 2.0 * h * e * (2.0 * d3 * ri3 - 6.0 * xi[2] * xi[a] * ri5);
                *acc_a += -qdn * pp - aa + 2.0 * h * h * e * bb - 2.0 * h * e * cc;
            }
        }
        for a in 0..3 {
            out[a * nt + i] += scale * acc[a];
        }
    }
}

/// Reference image part of the wall double layer via reciprocity and [`green::blake_image`]
/// (field `y`, pole `x`), for testing [`BlakeImageStresslet`].
pub fn image_stresslet_p2p_reference(s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64], c0: usize) {
    let ns = s.len();
    let nt = t.len();
    let qn: [&[f64]; 6] = std::array::from_fn(|c| &s.q[(c0 + c) * ns..(c0 + c + 1) * ns]);
    let scale = -1.0 / (8.0 * PI);
    for i in 0..nt {
        let x = [t.x[i], t.y[i], t.z[i]];
        let mut acc = [0.0f64; 3];
        for j in 0..ns {
            let y = [s.x[j], s.y[j], -s.z[j]];
            let (_, grad, p) = green::blake_image(y, x, true);
            let tt = green::stress_from_gradient(&grad, &p);
            for (jj, a) in acc.iter_mut().enumerate() {
                let mut v = 0.0;
                for ii in 0..3 {
                    for k in 0..3 {
                        v += tt[ii][jj][k] * qn[3 + k][j] * qn[ii][j];
                    }
                }
                *a += v;
            }
        }
        for a in 0..3 {
            out[a * nt + i] += scale * acc[a];
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Target-side kernels: the traction `sigma(x) n(x)` at targets carrying a unit normal.
// ---------------------------------------------------------------------------------------------

/// A block of targets with a normal each (structure of arrays). The normals are used as given
/// (the traction is linear in them); pass unit normals.
#[derive(Clone, Copy, Debug)]
pub struct NormalTargets<'a> {
    /// The target points.
    pub t: Targets<'a>,
    /// x components of the normals.
    pub nx: &'a [f64],
    /// y components of the normals.
    pub ny: &'a [f64],
    /// z components of the normals.
    pub nz: &'a [f64],
}

impl NormalTargets<'_> {
    /// Number of targets.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// Whether the block is empty.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// A linear point kernel that also depends on a normal at each target:
/// `u_i(x_t) += sum_s K_ic(x_t, n_t, y_s) q_c(y_s)`.
pub trait TargetKernel: Send + Sync {
    /// Components per source.
    fn source_dim(&self) -> usize;
    /// Components per target.
    fn target_dim(&self) -> usize;
    /// Accumulate the field of the source block at the target block into `out[i * n + t]`.
    fn p2p(&self, s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]);
}

/// P2P driver for target-side kernels: as [`driver`], with the target normal passed to `f`
/// (`f(dx, dy, dz, z_target, z_source, n_target, q)`; 0 at `r = 0` without branching).
#[inline(always)]
fn driver_n<const SD: usize, const TD: usize, F>(
    s: &Sources<'_>,
    t: &NormalTargets<'_>,
    out: &mut [f64],
    scale: f64,
    f: F,
) where
    F: Fn(f64, f64, f64, f64, f64, [f64; 3], [f64; SD]) -> [f64; TD] + Copy,
{
    let ns = s.len();
    let nt = t.len();
    if ns == 0 || nt == 0 {
        return;
    }
    let sx = &s.x[..ns];
    let sy = &s.y[..ns];
    let sz = &s.z[..ns];
    let q: [&[f64]; SD] = std::array::from_fn(|c| &s.q[c * ns..(c + 1) * ns]);
    let (tx, ty, tz) = (&t.t.x[..nt], &t.t.y[..nt], &t.t.z[..nt]);
    let (nx, ny, nz) = (&t.nx[..nt], &t.ny[..nt], &t.nz[..nt]);
    let out = &mut out[..TD * nt];
    let nch = ns / LANES * LANES;
    for i in 0..nt {
        let (xt, yt, zt) = (tx[i], ty[i], tz[i]);
        let n = [nx[i], ny[i], nz[i]];
        let mut acc = [[0.0f64; LANES]; TD];
        let mut j = 0;
        while j < nch {
            let bx: &[f64; LANES] = sx[j..j + LANES].try_into().unwrap();
            let by: &[f64; LANES] = sy[j..j + LANES].try_into().unwrap();
            let bz: &[f64; LANES] = sz[j..j + LANES].try_into().unwrap();
            let bq: [&[f64; LANES]; SD] =
                std::array::from_fn(|c| q[c][j..j + LANES].try_into().unwrap());
            for l in 0..LANES {
                let qq: [f64; SD] = std::array::from_fn(|c| bq[c][l]);
                let v = f(xt - bx[l], yt - by[l], zt - bz[l], zt, bz[l], n, qq);
                for d in 0..TD {
                    acc[d][l] += v[d];
                }
            }
            j += LANES;
        }
        for j in nch..ns {
            let l = j - nch;
            let qq: [f64; SD] = std::array::from_fn(|c| q[c][j]);
            let v = f(xt - sx[j], yt - sy[j], zt - sz[j], zt, sz[j], n, qq);
            for d in 0..TD {
                acc[d][l] += v[d];
            }
        }
        for d in 0..TD {
            out[d * nt + i] += scale * lane_sum(&acc[d]);
        }
    }
}

/// Stokeslet traction, unscaled (`/ (8 pi)` by the driver): `-6 r (r.f)(r.n) / r^5`.
#[inline(always)]
fn stokeslet_traction_pair(
    dx: f64,
    dy: f64,
    dz: f64,
    _tz: f64,
    _sz: f64,
    n: [f64; 3],
    f: [f64; 3],
) -> [f64; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri5 = ri2 * ri2 * ri;
    let rf = dx * f[0] + dy * f[1] + dz * f[2];
    let rn = dx * n[0] + dy * n[1] + dz * n[2];
    let c = -6.0 * rf * rn * ri5;
    [dx * c, dy * c, dz * c]
}

/// Traction of the Stokeslet plus point source `[f, m]` (the equivalent kernel
/// [`StokesSource`]), unscaled (`/ (8 pi)` by the driver). The source velocity
/// `2 m r / r^3` (over `8 pi`) is a potential flow (pressure 0), so its stress is twice the
/// strain: `4 m (d_ik / r^3 - 3 r_i r_k / r^5)`, traction `4 m (n / r^3 - 3 r (r.n) / r^5)`.
#[inline(always)]
fn stokes_source_traction_pair(
    dx: f64,
    dy: f64,
    dz: f64,
    _tz: f64,
    _sz: f64,
    n: [f64; 3],
    fm: [f64; 4],
) -> [f64; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let rf = dx * fm[0] + dy * fm[1] + dz * fm[2];
    let rn = dx * n[0] + dy * n[1] + dz * n[2];
    let c = -6.0 * (rf + 2.0 * fm[3]) * rn * ri5;
    let m4 = 4.0 * fm[3] * ri3;
    [dx * c + m4 * n[0], dy * c + m4 * n[1], dz * c + m4 * n[2]]
}

/// Image part of Blake's stress contracted with the target normal, for a source stored at its
/// image point (`X = x - y* = (dx, dy, dz)`, `h = y3 = -sz`), unscaled (`/ (8 pi)` by the
/// driver). See [`image_traction_p2p_scalar`] for the formula.
#[inline(always)]
fn image_traction_pair(
    dx: f64,
    dy: f64,
    dz: f64,
    _tz: f64,
    sz: f64,
    n: [f64; 3],
    f: [f64; 3],
) -> [f64; 3] {
    let h = -sz;
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri5 = ri2 * ri2 * ri;
    let ri7 = ri5 * ri2;
    let x = [dx, dy, dz];
    let fe = [f[0], f[1], -f[2]];
    let xf = dx * f[0] + dy * f[1] + dz * f[2];
    let xn = dx * n[0] + dy * n[1] + dz * n[2];
    let xfe = dx * fe[0] + dy * fe[1] + dz * fe[2];
    let nfe = n[0] * fe[0] + n[1] * fe[1] + n[2] * fe[2];
    let h2 = 4.0 * h * h;
    let h1 = 2.0 * h;
    // Coefficients of X_i, of fe_i and of n_i.
    let cx = 6.0 * xf * xn * ri5 + h2 * (-3.0 * nfe * ri5 + 15.0 * xfe * xn * ri7)
        - h1 * (-6.0 * (fe[2] * xn + dz * nfe) * ri5 + 30.0 * dz * xn * xfe * ri7);
    let cfe = -3.0 * h2 * xn * ri5 + 6.0 * h1 * dz * xn * ri5;
    let cn = -3.0 * h2 * xfe * ri5;
    [
        cx * x[0] + cfe * fe[0] + cn * n[0],
        cx * x[1] + cfe * fe[1] + cn * n[1],
        cx * x[2] + cfe * fe[2] + cn * n[2],
    ]
}

macro_rules! simd_p2p_n {
    ($name:ident, $sd:literal, $td:literal, $scale:expr, $pair:ident) => {
        #[inline(always)]
        fn imp(s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
            driver_n::<$sd, $td, _>(s, t, out, $scale, $pair)
        }
        /// Runtime dispatch to the widest available SIMD instruction set.
        pub fn $name(s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn w512(s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
                    imp(s, t, out)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn w256(s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
                    imp(s, t, out)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports the enabled features (checked just above).
                    return unsafe { w512(s, t, out) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: as above.
                    return unsafe { w256(s, t, out) };
                }
            }
            imp(s, t, out)
        }
    };
}

/// Fast P2P loops of the target-side (traction) kernels.
pub mod p2p_traction {
    use super::*;
    /// Stokeslet traction `-(3/(4 pi)) r (r.f)(r.n) / r^5`.
    pub mod stokeslet {
        use super::*;
        simd_p2p_n!(eval, 3, 3, 1.0 / (8.0 * PI), stokeslet_traction_pair);
    }
    /// Traction of the Stokeslet plus point source, density `[f, m]`.
    pub mod stokes_source {
        use super::*;
        simd_p2p_n!(eval, 4, 3, 1.0 / (8.0 * PI), stokes_source_traction_pair);
    }
    /// Image part of Blake's traction (source at the image point).
    pub mod image_stokeslet {
        use super::*;
        simd_p2p_n!(eval, 3, 3, 1.0 / (8.0 * PI), image_traction_pair);
    }
}

/// Traction of the Stokeslet at targets with normal `n`:
/// `t_i = T_ijk(x - y) n_k f_j / (8 pi) = -(3/(4 pi)) r_i (r.f)(r.n) / r^5` (the adjoint double
/// layer kernel of the free space). Source data `f`.
#[derive(Clone, Copy, Debug, Default)]
pub struct StokesletTraction;
impl TargetKernel for StokesletTraction {
    fn source_dim(&self) -> usize {
        3
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
        p2p_traction::stokeslet::eval(s, t, out)
    }
}

/// Traction of [`StokesSource`] (Stokeslet `f` plus point source `m`) at targets with normal
/// `n`: `t = [-6 r (r.f)(r.n) / r^5 + 4 m (n / r^3 - 3 r (r.n) / r^5)] / (8 pi)`. Source data
/// `[f, m]`. The target side of the traction FMM (L2P, M2P).
#[derive(Clone, Copy, Debug, Default)]
pub struct StokesSourceTraction;
impl TargetKernel for StokesSourceTraction {
    fn source_dim(&self) -> usize {
        4
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
        p2p_traction::stokes_source::eval(s, t, out)
    }
}

/// Image part of the traction of Blake's Stokeslet, `(T^W_ijk - T_ijk)(x, y) n_k f_j / (8 pi)`,
/// for a source stored at its image point `y*`. Source data `f`.
#[derive(Clone, Copy, Debug, Default)]
pub struct BlakeImageStokesletTraction;
impl TargetKernel for BlakeImageStokesletTraction {
    fn source_dim(&self) -> usize {
        3
    }
    fn target_dim(&self) -> usize {
        3
    }
    fn p2p(&self, s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
        p2p_traction::image_stokeslet::eval(s, t, out)
    }
}

/// Image part of Blake's traction, explicit (one pair at a time, not vectorised; the formula of
/// [`BlakeImageStokesletTraction`]). With `X = x - y*`, `h = y3`, `fe = (f1, f2, -f3)` and the
/// stresses of the three image singularities of [`image_stokeslet_p2p_scalar`]:
/// - `-S(X)`: `+6 X (X.f)(X.n) / R^5` (its pressure `-2 X.f / R^3` included);
/// - potential dipole `PD_ij = d_j (X_i / R^3)` (pressure 0): stress `2 d_k PD_ij fe_j`, traction
///   `2 [-3 ((X.n) fe + (X.fe) n + (n.fe) X) / R^5 + 15 X (X.fe)(X.n) / R^7]`;
/// - Stokeslet doublet `SD_ij = d_j S_i3(X)`: stress `d_j T_i3k(X)`, traction
///   `-6 ((X.n) X_3 fe + (X.n) fe_3 X + X_3 (n.fe) X) / R^5 + 30 X X_3 (X.n)(X.fe) / R^7`;
///
/// weighted `1, 2 h^2, -2 h` and over `8 pi`. Tested against `green::blake_image`'s gradient and
/// pressure through `green::stress_from_gradient`.
pub fn image_traction_p2p_scalar(s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
    let ns = s.len();
    let nt = t.len();
    let scale = 1.0 / (8.0 * PI);
    for i in 0..nt {
        let n = [t.nx[i], t.ny[i], t.nz[i]];
        let mut acc = [0.0f64; 3];
        for j in 0..ns {
            let h = -s.z[j];
            let x = [t.t.x[i] - s.x[j], t.t.y[i] - s.y[j], t.t.z[i] - s.z[j]];
            let f = [s.q[j], s.q[ns + j], s.q[2 * ns + j]];
            let r2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
            let ri = if r2 > 0.0 { 1.0 / r2.sqrt() } else { 0.0 };
            let ri5 = ri.powi(5);
            let ri7 = ri.powi(7);
            let fe = [f[0], f[1], -f[2]];
            let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
            let (xf, xn, xfe, nfe) = (dot(x, f), dot(x, n), dot(x, fe), dot(n, fe));
            for a in 0..3 {
                let stokeslet = 6.0 * x[a] * xf * xn * ri5;
                let dipole = 2.0
                    * (-3.0 * (xn * fe[a] + xfe * n[a] + nfe * x[a]) * ri5
                        + 15.0 * x[a] * xfe * xn * ri7);
                let doublet =
                    -6.0 * (xn * x[2] * fe[a] + xn * fe[2] * x[a] + x[2] * nfe * x[a]) * ri5
                        + 30.0 * x[a] * x[2] * xn * xfe * ri7;
                acc[a] += stokeslet + 2.0 * h * h * dipole - 2.0 * h * doublet;
            }
        }
        for a in 0..3 {
            out[a * nt + i] += scale * acc[a];
        }
    }
}

mod split;
pub use split::{
    p2p_split, ImageStokesletPressureSplit, ImageStokesletSplit, ImageStokesletStressletSplit,
    ImageStressletSplit, StokesSourceLaplace2, StokesSourceLaplace2Traction,
    StokesSourceLaplace2Velocity, StokesSourcePressureLaplace2,
};
