//! Point kernels behind one trait, with SIMD-friendly P2P loops.
//!
//! All kernels use unit viscosity and `r = x - y` (target minus source); a pair with `r = 0`
//! (the self pair) contributes nothing. Data are structure-of-arrays: source coordinates
//! `x, y, z` (length `m`) and densities `q[c * m + s]` (component `c` of source `s`); outputs
//! `out[i * n + t]` (component `i` of target `t`, `n` targets) are *accumulated*.
//!
//! Each pair formula is written once, generic over [`Arith`] (one `f64` or an AVX2 register of
//! four), and run by one driver in groups of [`LANES`] sources with a fixed-order reduction:
//! the result does not depend on the instruction set chosen at run time (see [`lane`]). The
//! single-precision near field runs the same formulas on `f32` ([`LANES_F32`] a register;
//! [`Kernel::p2p_f32`]).

use crate::green;
use std::f64::consts::PI;

/// Number of sources processed together in the P2P loops (one AVX2 register of doubles).
pub const LANES: usize = 4;

pub mod blocks;
pub mod lane;
pub use blocks::{stresslet_blocks, WeightedPoints};
pub use lane::{Arith, Lane};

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
    /// [`Kernel::p2p`] with the pairs in single precision (relative error about `1e-6`; the
    /// near field of a low-accuracy FMM). By default the `f64` loop.
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        self.p2p(s, t, out)
    }
}

/// A pair formula, unscaled: the field at a target `d = x - y` away from a source of density
/// `q`, given the target's height `tz` and normal `n` and the source's stored height `sz` (the
/// image kernels use the heights; `n` is zero for kernels without target normals).
pub(crate) trait Pair<const SD: usize, const TD: usize>: Copy {
    fn eval<V: Arith>(self, d: [V; 3], tz: V, sz: V, n: [V; 3], q: [V; SD]) -> [V; TD];
    /// `acc + eval(..)`; a formula may fuse the sum into its last multiply-adds.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn add<V: Arith>(
        self,
        d: [V; 3],
        tz: V,
        sz: V,
        n: [V; 3],
        q: [V; SD],
        acc: [V; TD],
    ) -> [V; TD] {
        let v = self.eval(d, tz, sz, n, q);
        let mut sum = acc;
        for c in 0..TD {
            sum[c] = acc[c] + v[c];
        }
        sum
    }
}

/// Targets as the driver reads them: points and, for the traction kernels, normals.
#[derive(Clone, Copy)]
pub(crate) struct TargetView<'a> {
    x: &'a [f64],
    y: &'a [f64],
    z: &'a [f64],
    n: Option<[&'a [f64]; 3]>,
}

impl<'a> From<&Targets<'a>> for TargetView<'a> {
    fn from(t: &Targets<'a>) -> Self {
        TargetView {
            x: t.x,
            y: t.y,
            z: t.z,
            n: None,
        }
    }
}

impl<'a> From<&NormalTargets<'a>> for TargetView<'a> {
    fn from(t: &NormalTargets<'a>) -> Self {
        TargetView {
            x: t.t.x,
            y: t.t.y,
            z: t.t.z,
            n: Some([t.nx, t.ny, t.nz]),
        }
    }
}

impl TargetView<'_> {
    fn normal(&self, i: usize) -> [f64; 3] {
        self.n.map_or([0.0; 3], |n| [n[0][i], n[1][i], n[2][i]])
    }
}

/// `out[d * n + i] += scale * sum_s P(x_i - y_s, ...)` over a source and a target block.
///
/// Sources go in groups of [`LANES`] into one accumulator per lane, summed `(a0 + a1) + (a2 +
/// a3)`, then the remaining sources one at a time: the same operations in the same order on
/// the AVX2 path and the portable one.
#[inline(always)]
pub(crate) fn run<const SD: usize, const TD: usize, P: Pair<SD, TD>>(
    s: &Sources<'_>,
    t: TargetView<'_>,
    out: &mut [f64],
    scale: f64,
    p: P,
) {
    if s.is_empty() || t.x.is_empty() {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if lane::has_f64x4() {
        // SAFETY: the CPU has the features the function enables (checked just above).
        return unsafe { run_avx(s, t, out, scale, p) };
    }
    run_portable(s, t, out, scale, p)
}

/// The pairs of one target with sources `j..` one at a time, added to `tot`.
#[inline(always)]
fn add_rest<const SD: usize, const TD: usize, P: Pair<SD, TD>>(
    s: &Sources<'_>,
    q: &[&[f64]; SD],
    x: [f64; 3],
    n: [f64; 3],
    from: usize,
    tot: &mut [f64; TD],
    p: P,
) {
    for k in from..s.len() {
        let mut qk = [0.0; SD];
        for c in 0..SD {
            qk[c] = q[c][k];
        }
        let d = [x[0] - s.x[k], x[1] - s.y[k], x[2] - s.z[k]];
        *tot = p.add(d, x[2], s.z[k], n, qk, *tot);
    }
}

fn run_portable<const SD: usize, const TD: usize, P: Pair<SD, TD>>(
    s: &Sources<'_>,
    t: TargetView<'_>,
    out: &mut [f64],
    scale: f64,
    p: P,
) {
    let (ns, nt) = (s.len(), t.x.len());
    let q: [&[f64]; SD] = std::array::from_fn(|c| &s.q[c * ns..(c + 1) * ns]);
    let groups = ns / LANES * LANES;
    for i in 0..nt {
        let x = [t.x[i], t.y[i], t.z[i]];
        let n = t.normal(i);
        let mut acc = [[0.0f64; LANES]; TD];
        for j in (0..groups).step_by(LANES) {
            for l in 0..LANES {
                let k = j + l;
                let mut qk = [0.0; SD];
                for c in 0..SD {
                    qk[c] = q[c][k];
                }
                let d = [x[0] - s.x[k], x[1] - s.y[k], x[2] - s.z[k]];
                let lane = p.add(d, x[2], s.z[k], n, qk, std::array::from_fn(|c| acc[c][l]));
                for c in 0..TD {
                    acc[c][l] = lane[c];
                }
            }
        }
        let mut tot: [f64; TD] = std::array::from_fn(|c| {
            let a = acc[c];
            (a[0] + a[1]) + (a[2] + a[3])
        });
        add_rest(s, &q, x, n, groups, &mut tot, p);
        for c in 0..TD {
            out[c * nt + i] += scale * tot[c];
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_avx<const SD: usize, const TD: usize, P: Pair<SD, TD>>(
    s: &Sources<'_>,
    t: TargetView<'_>,
    out: &mut [f64],
    scale: f64,
    p: P,
) {
    use lane::F64x4;
    let (ns, nt) = (s.len(), t.x.len());
    let q: [&[f64]; SD] = std::array::from_fn(|c| &s.q[c * ns..(c + 1) * ns]);
    let groups = ns / LANES * LANES;
    let zero = F64x4::splat(0.0);
    for i in 0..nt {
        let x = [t.x[i], t.y[i], t.z[i]];
        let n = t.normal(i);
        let (xv, nv) = (x.map(F64x4::splat), n.map(F64x4::splat));
        let mut acc = [zero; TD];
        let mut j = 0;
        while j < groups {
            // SAFETY (all loads): AVX2 and FMA are enabled here, and `j + 4 <= groups <= ns`,
            // the length of every source array.
            let sz = unsafe { F64x4::load(s.z, j) };
            let d = unsafe {
                [
                    xv[0] - F64x4::load(s.x, j),
                    xv[1] - F64x4::load(s.y, j),
                    xv[2] - sz,
                ]
            };
            let mut qv = [zero; SD];
            for c in 0..SD {
                qv[c] = unsafe { F64x4::load(q[c], j) };
            }
            acc = p.add(d, xv[2], sz, nv, qv, acc);
            j += LANES;
        }
        let mut tot: [f64; TD] = std::array::from_fn(|c| {
            let a = acc[c].to_array();
            (a[0] + a[1]) + (a[2] + a[3])
        });
        add_rest(s, &q, x, n, groups, &mut tot, p);
        for c in 0..TD {
            out[c * nt + i] += scale * tot[c];
        }
    }
}

/// Sources a register holds in the single-precision near field ([`Kernel::p2p_f32`]).
pub const LANES_F32: usize = 8;

/// Sources summed in `f32` before the sums move into `f64` accumulators: 16 registers. The
/// single-precision rounding of a sum then grows with 16 terms, not with the block.
const F32_FLUSH: usize = 16 * LANES_F32;

/// A target with a pair closer than the block's extent over this is evaluated in `f64`
/// ([`Kernel::p2p_f32`]).
pub const F32_CLOSE: f64 = 32.0;

/// A source block in single precision: coordinates relative to an origin near the targets,
/// absolute heights (the image formulas use them) and densities.
#[derive(Default)]
struct Block32 {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    h: Vec<f32>,
    q: Vec<f32>,
    out: Vec<f64>,
    /// Targets with a close pair, evaluated in `f64`.
    close_rows: Vec<usize>,
}

thread_local! {
    static BLOCK32: std::cell::RefCell<Block32> = std::cell::RefCell::new(Block32::default());
}

/// [`run`] in single precision: `out += scale * sum_s P(x - y_s)` with the pairs evaluated in
/// `f32` (8 sources a register; the block padded to whole registers with copies of its last source
/// carrying no density), coordinates taken relative to the targets' midpoint, and the
/// sums carried into `f64` every [`F32_FLUSH`] sources.
///
/// Rounding the coordinates moves a pair by up to `2e-7 w` (`w`: the block's extent from the
/// origin), a relative error of `2e-7 w / r` per power of `1/r`. So a target with a pair
/// closer than `w / `[`F32_CLOSE`] (but not coincident: the self pair still gives 0) is
/// evaluated in `f64` (its row as the `f64` loop gives it), and a block whose pairs overflow
/// `f32` (the `1/r^7` image terms) all of it: what is left is a relative error of at most a
/// few `1e-5` a pair, typically `1e-7 - 1e-6`. See `fmm/README.md` for what the near field of
/// an FMM loses.
///
/// Like [`run`], the bits do not depend on the instruction set: the portable path runs the same
/// operations lane by lane.
pub(crate) fn run_f32<const SD: usize, const TD: usize, P: Pair<SD, TD>>(
    s: &Sources<'_>,
    t: TargetView<'_>,
    out: &mut [f64],
    scale: f64,
    p: P,
) {
    run_f32_on(s, t, out, scale, p, false)
}

/// [`run_f32`], on the portable path if `portable` (whatever the CPU).
fn run_f32_on<const SD: usize, const TD: usize, P: Pair<SD, TD>>(
    s: &Sources<'_>,
    t: TargetView<'_>,
    out: &mut [f64],
    scale: f64,
    p: P,
    portable: bool,
) {
    let (ns, nt) = (s.len(), t.x.len());
    if ns == 0 || nt == 0 {
        return;
    }
    let o = [
        0.5 * (t.x[0] + t.x[nt - 1]),
        0.5 * (t.y[0] + t.y[nt - 1]),
        0.5 * (t.z[0] + t.z[nt - 1]),
    ];
    let good = BLOCK32.with(|b| {
        let b = &mut *b.borrow_mut();
        let fill = |v: &mut Vec<f32>, src: &[f64], o: f64| {
            v.clear();
            v.extend(src.iter().map(|&a| (a - o) as f32));
        };
        fill(&mut b.x, s.x, o[0]);
        fill(&mut b.y, s.y, o[1]);
        fill(&mut b.z, s.z, o[2]);
        fill(&mut b.h, s.z, 0.0);
        // Padded to whole registers with copies of the last source carrying no density: their
        // pairs add zero, and no target runs a one-source-at-a-time tail.
        let padded = ns.next_multiple_of(LANES_F32);
        for v in [&mut b.x, &mut b.y, &mut b.z, &mut b.h] {
            let last = v[ns - 1];
            v.resize(padded, last);
        }
        b.q.clear();
        for c in 0..SD {
            b.q.extend(s.q[c * ns..(c + 1) * ns].iter().map(|&a| a as f32));
            b.q.resize((c + 1) * padded, 0.0);
        }
        // The block's extent from the origin, sources and targets (max-norm).
        let reach = |v: &[f64], o: f64| v.iter().fold(0.0f64, |m, &a| m.max((a - o).abs()));
        let w = (0..3)
            .map(|d| {
                let (sv, tv) = [(s.x, t.x), (s.y, t.y), (s.z, t.z)][d];
                reach(sv, o[d]) + reach(tv, o[d])
            })
            .fold(0.0, f64::max);
        let close = ((w / F32_CLOSE) * (w / F32_CLOSE)) as f32;
        let mut tmp = std::mem::take(&mut b.out);
        tmp.clear();
        tmp.resize(TD * nt, 0.0);
        let mut rows = std::mem::take(&mut b.close_rows);
        rows.clear();
        #[cfg(target_arch = "x86_64")]
        if !portable && lane::has_f64x4() {
            // SAFETY: the CPU has the features the function enables (checked just above).
            unsafe { run_f32_avx(b, t, o, close, &mut tmp, &mut rows, p) }
        } else {
            run_f32_portable(b, t, o, close, &mut tmp, &mut rows, p)
        }
        #[cfg(not(target_arch = "x86_64"))]
        run_f32_portable(b, t, o, close, &mut tmp, &mut rows, p);
        // A target with a close pair: its row in f64, as the f64 loop gives it.
        for &i in &rows {
            let one = TargetView {
                x: &t.x[i..i + 1],
                y: &t.y[i..i + 1],
                z: &t.z[i..i + 1],
                n: t.n.map(|n| n.map(|v| &v[i..i + 1])),
            };
            let mut row = [0.0; TD];
            run(s, one, &mut row, 1.0, p);
            for c in 0..TD {
                tmp[c * nt + i] = row[c];
            }
        }
        b.close_rows = rows;
        let finite = tmp.iter().all(|v| v.is_finite());
        if finite {
            for (o, v) in out.iter_mut().zip(&tmp) {
                *o += scale * v;
            }
        }
        b.out = tmp;
        finite
    });
    if !good {
        run(s, t, out, scale, p);
    }
}

/// A target of [`run_f32`] in single precision.
#[derive(Clone, Copy)]
struct Target32 {
    /// Position relative to the origin.
    x: [f32; 3],
    /// Height.
    z: f32,
    normal: [f32; 3],
}

impl Target32 {
    #[inline(always)]
    fn new(t: &TargetView<'_>, o: [f64; 3], i: usize) -> Self {
        Target32 {
            x: [t.x[i] - o[0], t.y[i] - o[1], t.z[i] - o[2]].map(|v| v as f32),
            z: t.z[i] as f32,
            normal: t.normal(i).map(|v| v as f32),
        }
    }
}

/// Whether `d` is a close pair of [`run_f32`]: `0 < r^2 < close` (the `r^2` of [`inv_r`],
/// so that the compiler shares it).
#[inline(always)]
fn is_close(d: [lane::F32; 3], close: f32) -> bool {
    let r2 = r2(d[0], d[1], d[2]).0;
    r2 > 0.0 && r2 < close
}

/// `x - y_k` on the portable path.
#[inline(always)]
fn d_at(b: &Block32, x: &Target32, k: usize) -> [lane::F32; 3] {
    use lane::F32;
    [
        F32(x.x[0]) - F32(b.x[k]),
        F32(x.x[1]) - F32(b.y[k]),
        F32(x.x[2]) - F32(b.z[k]),
    ]
}

/// The pair of target `x` and source `k` on the portable path, added to `acc`.
#[inline(always)]
fn add_one_f32<const SD: usize, const TD: usize, P: Pair<SD, TD>>(
    b: &Block32,
    x: &Target32,
    k: usize,
    p: P,
    acc: [lane::F32; TD],
) -> [lane::F32; TD] {
    use lane::F32;
    let ns = b.x.len();
    let q: [F32; SD] = std::array::from_fn(|c| F32(b.q[c * ns + k]));
    p.add(
        d_at(b, x, k),
        F32(x.z),
        F32(b.h[k]),
        x.normal.map(F32),
        q,
        acc,
    )
}

/// The eight lanes' sums of [`run_f32`] in their fixed order.
#[inline(always)]
fn sum8(a: [f64; 8]) -> f64 {
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

/// The portable path of [`run_f32`]; targets with a close pair (`0 < r^2 < close`) are left
/// out and listed in `rows`.
fn run_f32_portable<const SD: usize, const TD: usize, P: Pair<SD, TD>>(
    b: &Block32,
    t: TargetView<'_>,
    o: [f64; 3],
    close: f32,
    out: &mut [f64],
    rows: &mut Vec<usize>,
    p: P,
) {
    use lane::F32;
    // The block is padded to whole registers (`run_f32_on`).
    let (ns, nt) = (b.x.len(), t.x.len());
    for i in 0..nt {
        let x = Target32::new(&t, o, i);
        if (0..ns).any(|k| is_close(d_at(b, &x, k), close)) {
            rows.push(i);
            continue;
        }
        let mut wide = [[0.0f64; LANES_F32]; TD];
        let mut j = 0;
        while j < ns {
            let end = (j + F32_FLUSH).min(ns);
            let mut acc = [[F32(0.0); LANES_F32]; TD];
            while j < end {
                for l in 0..LANES_F32 {
                    let v = add_one_f32(b, &x, j + l, p, std::array::from_fn(|c| acc[c][l]));
                    for c in 0..TD {
                        acc[c][l] = v[c];
                    }
                }
                j += LANES_F32;
            }
            for c in 0..TD {
                for l in 0..LANES_F32 {
                    wide[c][l] += acc[c][l].0 as f64;
                }
            }
        }
        for c in 0..TD {
            out[c * nt + i] = sum8(wide[c]);
        }
    }
}

/// The AVX2 path of [`run_f32`]; targets with a close pair are listed in `rows` (their
/// output is then replaced), as on the portable path.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_f32_avx<const SD: usize, const TD: usize, P: Pair<SD, TD>>(
    b: &Block32,
    t: TargetView<'_>,
    o: [f64; 3],
    close: f32,
    out: &mut [f64],
    rows: &mut Vec<usize>,
    p: P,
) {
    use lane::{F32x8, F64x4};
    let (ns, nt) = (b.x.len(), t.x.len());
    let q: [&[f32]; SD] = std::array::from_fn(|c| &b.q[c * ns..(c + 1) * ns]);
    // The block is padded to whole registers (`run_f32_on`).
    let zero = F32x8::splat(0.0);
    for i in 0..nt {
        let x = Target32::new(&t, o, i);
        let splat = |v: [f32; 3]| v.map(|v| F32x8::splat(v as f64));
        let (xv, nv) = (splat(x.x), splat(x.normal));
        let tz = F32x8::splat(x.z as f64);
        let mut near = F32x8::splat(0.0);
        let mut wide = [[F64x4::splat(0.0); 2]; TD];
        let mut j = 0;
        while j < ns {
            let end = (j + F32_FLUSH).min(ns);
            let mut acc = [zero; TD];
            while j < end {
                // SAFETY (all loads): AVX2 and FMA are enabled here, and `j + 8 <= ns`,
                // the length of every source array.
                let d = unsafe {
                    [
                        xv[0] - F32x8::load(&b.x, j),
                        xv[1] - F32x8::load(&b.y, j),
                        xv[2] - F32x8::load(&b.z, j),
                    ]
                };
                near = near.or(r2(d[0], d[1], d[2]).positive_below(close));
                let mut qv = [zero; SD];
                for c in 0..SD {
                    qv[c] = unsafe { F32x8::load(q[c], j) };
                }
                let sz = unsafe { F32x8::load(&b.h, j) };
                acc = p.add(d, tz, sz, nv, qv, acc);
                j += LANES_F32;
            }
            for c in 0..TD {
                let (lo, hi) = acc[c].widen();
                wide[c] = [wide[c][0] + lo, wide[c][1] + hi];
            }
        }
        if near.any() {
            rows.push(i);
            continue;
        }
        for c in 0..TD {
            let (a, h) = (wide[c][0].to_array(), wide[c][1].to_array());
            out[c * nt + i] = sum8([a[0], a[1], a[2], a[3], h[0], h[1], h[2], h[3]]);
        }
    }
}

/// A module's `eval(s, t, out)`: the pair formula `$pair` through [`run`], over `$scale`.
/// `plain` formulas take `(dx, dy, dz, q)`, `heights` ones `(dx, dy, dz, tz, sz, q)`, `normal`
/// ones `(dx, dy, dz, tz, sz, n, q)` and targets with normals.
macro_rules! p2p_eval {
    (@def $targets:ident, $sd:literal, $td:literal, $scale:expr,
     |$d:ident, $tz:ident, $sz:ident, $n:ident, $q:ident| $call:expr) => {
        #[derive(Clone, Copy)]
        struct P;
        impl Pair<$sd, $td> for P {
            #[inline(always)]
            fn eval<V: Arith>(self, $d: [V; 3], $tz: V, $sz: V, $n: [V; 3], $q: [V; $sd]) -> [V; $td] {
                $call
            }
        }
        /// The P2P loop of this kernel (AVX2 and FMA when the CPU has them).
        pub fn eval(s: &Sources<'_>, t: &$targets<'_>, out: &mut [f64]) {
            run::<$sd, $td, P>(s, t.into(), out, $scale, P)
        }
        /// [`eval`] on the portable path whatever the CPU (to test that both agree).
        #[cfg(test)]
        pub fn eval_portable(s: &Sources<'_>, t: &$targets<'_>, out: &mut [f64]) {
            run_portable::<$sd, $td, P>(s, t.into(), out, $scale, P)
        }
        /// [`eval`] in single precision (`run_f32`).
        #[allow(dead_code)]
        pub fn eval_f32(s: &Sources<'_>, t: &$targets<'_>, out: &mut [f64]) {
            run_f32::<$sd, $td, P>(s, t.into(), out, $scale, P)
        }
        /// [`eval_f32`] on the portable path whatever the CPU.
        #[cfg(test)]
        pub fn eval_f32_portable(s: &Sources<'_>, t: &$targets<'_>, out: &mut [f64]) {
            run_f32_on::<$sd, $td, P>(s, t.into(), out, $scale, P, true)
        }
    };
    (@fused $targets:ident, $sd:literal, $td:literal, $scale:expr,
     |$d:ident, $tz:ident, $sz:ident, $n:ident, $q:ident, $acc:ident| $call:expr, $add:expr) => {
        #[derive(Clone, Copy)]
        struct P;
        impl Pair<$sd, $td> for P {
            #[inline(always)]
            fn eval<V: Arith>(self, $d: [V; 3], $tz: V, $sz: V, $n: [V; 3], $q: [V; $sd]) -> [V; $td] {
                $call
            }
            #[inline(always)]
            fn add<V: Arith>(
                self,
                $d: [V; 3],
                $tz: V,
                $sz: V,
                $n: [V; 3],
                $q: [V; $sd],
                $acc: [V; $td],
            ) -> [V; $td] {
                $add
            }
        }
        /// The P2P loop of this kernel (AVX2 and FMA when the CPU has them).
        pub fn eval(s: &Sources<'_>, t: &$targets<'_>, out: &mut [f64]) {
            run::<$sd, $td, P>(s, t.into(), out, $scale, P)
        }
        /// [`eval`] on the portable path whatever the CPU (to test that both agree).
        #[cfg(test)]
        pub fn eval_portable(s: &Sources<'_>, t: &$targets<'_>, out: &mut [f64]) {
            run_portable::<$sd, $td, P>(s, t.into(), out, $scale, P)
        }
        /// [`eval`] in single precision (`run_f32`).
        #[allow(dead_code)]
        pub fn eval_f32(s: &Sources<'_>, t: &$targets<'_>, out: &mut [f64]) {
            run_f32::<$sd, $td, P>(s, t.into(), out, $scale, P)
        }
        /// [`eval_f32`] on the portable path whatever the CPU.
        #[cfg(test)]
        pub fn eval_f32_portable(s: &Sources<'_>, t: &$targets<'_>, out: &mut [f64]) {
            run_f32_on::<$sd, $td, P>(s, t.into(), out, $scale, P, true)
        }
    };
    (fused, $sd:literal, $td:literal, $scale:expr, $pair:ident, $add:ident) => {
        p2p_eval!(@fused Targets, $sd, $td, $scale, |d, _tz, _sz, _n, q, acc|
            $pair(d[0], d[1], d[2], q), $add(d[0], d[1], d[2], q, acc));
    };
    (fused_heights, $sd:literal, $td:literal, $scale:expr, $pair:ident, $add:ident) => {
        p2p_eval!(@fused Targets, $sd, $td, $scale, |d, tz, sz, _n, q, acc|
            $pair(d[0], d[1], d[2], tz, sz, q), $add(d[0], d[1], d[2], tz, sz, q, acc));
    };
    (fused_normal, $sd:literal, $td:literal, $scale:expr, $pair:ident, $add:ident) => {
        p2p_eval!(@fused NormalTargets, $sd, $td, $scale, |d, tz, sz, n, q, acc|
            $pair(d[0], d[1], d[2], tz, sz, n, q), $add(d[0], d[1], d[2], tz, sz, n, q, acc));
    };
    (plain, $sd:literal, $td:literal, $scale:expr, $pair:ident) => {
        p2p_eval!(@def Targets, $sd, $td, $scale, |d, _tz, _sz, _n, q| $pair(d[0], d[1], d[2], q));
    };
    (heights, $sd:literal, $td:literal, $scale:expr, $pair:ident) => {
        p2p_eval!(@def Targets, $sd, $td, $scale, |d, tz, sz, _n, q| $pair(d[0], d[1], d[2], tz, sz, q));
    };
    (normal, $sd:literal, $td:literal, $scale:expr, $pair:ident) => {
        p2p_eval!(@def NormalTargets, $sd, $td, $scale, |d, tz, sz, n, q| $pair(d[0], d[1], d[2], tz, sz, n, q));
    };
}

/// `r^2`, summed as every pair formula sums it ([`inv_r`]).
#[inline(always)]
fn r2<V: Arith>(dx: V, dy: V, dz: V) -> V {
    dz.mul_add(dz, dy.mul_add(dy, dx * dx))
}

/// `1/r`, or 0 at `r = 0` (a select, not a branch, in the vectorised loop).
#[inline(always)]
fn inv_r<V: Arith>(dx: V, dy: V, dz: V) -> V {
    r2(dx, dy, dz).inv_sqrt_or_zero()
}

#[inline(always)]
fn laplace_pair<V: Arith>(dx: V, dy: V, dz: V, q: [V; 1]) -> [V; 1] {
    [q[0] * inv_r(dx, dy, dz)]
}

#[inline(always)]
fn stokeslet_pair<V: Arith>(dx: V, dy: V, dz: V, f: [V; 3]) -> [V; 3] {
    stokeslet_add(dx, dy, dz, f, [V::splat(0.0); 3])
}

/// `acc + ` the Stokeslet pair, the sum fused into the last multiply-adds (the direct sum's
/// and the free-space near field's kernel).
#[inline(always)]
fn stokeslet_add<V: Arith>(dx: V, dy: V, dz: V, f: [V; 3], acc: [V; 3]) -> [V; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rf = dz.mul_add(f[2], dy.mul_add(f[1], dx * f[0])) * ri3;
    [
        dx.mul_add(rf, f[0].mul_add(ri, acc[0])),
        dy.mul_add(rf, f[1].mul_add(ri, acc[1])),
        dz.mul_add(rf, f[2].mul_add(ri, acc[2])),
    ]
}

/// `r.a` with multiply-adds.
#[inline(always)]
fn dot<V: Arith>(dx: V, dy: V, dz: V, a: [V; 3]) -> V {
    dz.mul_add(a[2], dy.mul_add(a[1], dx * a[0]))
}

/// `acc + r c`, fused.
#[inline(always)]
fn add_along_r<V: Arith>(dx: V, dy: V, dz: V, c: V, acc: [V; 3]) -> [V; 3] {
    [
        dx.mul_add(c, acc[0]),
        dy.mul_add(c, acc[1]),
        dz.mul_add(c, acc[2]),
    ]
}

#[inline(always)]
fn stresslet_pair<V: Arith>(dx: V, dy: V, dz: V, qn: [V; 6]) -> [V; 3] {
    stresslet_add(dx, dy, dz, qn, [V::splat(0.0); 3])
}

/// `acc + ` [`stresslet_pair`], fused.
#[inline(always)]
fn stresslet_add<V: Arith>(dx: V, dy: V, dz: V, qn: [V; 6], acc: [V; 3]) -> [V; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri5 = ri2 * ri2 * ri;
    let rq = dot(dx, dy, dz, [qn[0], qn[1], qn[2]]);
    let rn = dot(dx, dy, dz, [qn[3], qn[4], qn[5]]);
    add_along_r(dx, dy, dz, rq * rn * ri5, acc)
}

/// Stokeslet (`/ (8 pi)`) plus a point source of flux `m` (`u = m r / (4 pi r^3)`), both
/// scaled by `1 / (8 pi)` here: the source term is `2 m r / r^3`.
#[inline(always)]
fn stokes_source_pair<V: Arith>(dx: V, dy: V, dz: V, fm: [V; 4]) -> [V; 3] {
    stokes_source_add(dx, dy, dz, fm, [V::splat(0.0); 3])
}

/// `acc + ` [`stokes_source_pair`], fused.
#[inline(always)]
fn stokes_source_add<V: Arith>(dx: V, dy: V, dz: V, fm: [V; 4], acc: [V; 3]) -> [V; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rf = fm[3].mul_add(V::splat(2.0), dot(dx, dy, dz, [fm[0], fm[1], fm[2]])) * ri3;
    let base = [
        fm[0].mul_add(ri, acc[0]),
        fm[1].mul_add(ri, acc[1]),
        fm[2].mul_add(ri, acc[2]),
    ];
    add_along_r(dx, dy, dz, rf, base)
}

/// Stokeslet `f` plus double layer `(q, n)`, all over `8 pi`: the double layer is
/// `-6 r (r.q)(r.n) / r^5`.
#[inline(always)]
fn stokeslet_stresslet_pair<V: Arith>(dx: V, dy: V, dz: V, v: [V; 9]) -> [V; 3] {
    stokeslet_stresslet_add(dx, dy, dz, v, [V::splat(0.0); 3])
}

/// `acc + ` [`stokeslet_stresslet_pair`], fused.
#[inline(always)]
fn stokeslet_stresslet_add<V: Arith>(dx: V, dy: V, dz: V, v: [V; 9], acc: [V; 3]) -> [V; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let rq = dot(dx, dy, dz, [v[3], v[4], v[5]]);
    let rn = dot(dx, dy, dz, [v[6], v[7], v[8]]);
    let rf = dot(dx, dy, dz, [v[0], v[1], v[2]]);
    let c = (rq * rn * ri5).mul_add(V::splat(-6.0), rf * ri3);
    let base = [
        v[0].mul_add(ri, acc[0]),
        v[1].mul_add(ri, acc[1]),
        v[2].mul_add(ri, acc[2]),
    ];
    add_along_r(dx, dy, dz, c, base)
}

/// Blake image Stokeslet for a source stored at its image point (`dz = x3 - y*3`,
/// `h = -y*3`), unscaled (`/ (8 pi)` applied by the driver): see [`BlakeImageStokeslet`].
#[inline(always)]
fn image_stokeslet_pair<V: Arith>(dx: V, dy: V, dz: V, tz: V, sz: V, f: [V; 3]) -> [V; 3] {
    image_stokeslet_add(dx, dy, dz, tz, sz, f, [V::splat(0.0); 3])
}

/// `acc + ` [`image_stokeslet_pair`], collected by vector: with `h = -sz`, `g = 2 h (h - X3) =
/// -2 h x3` (the target height, exact) and `fe = (f1, f2, -f3)`,
/// `v = -f/R + X [-(X.f + 2 h fe3)/R^3 - 3 g (X.fe)/R^5] + fe g/R^3 + e3 2 h (X.fe)/R^3`,
/// the terms of [`image_stokeslet_p2p_scalar`] regrouped (tested against it).
#[inline(always)]
fn image_stokeslet_add<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    tz: V,
    sz: V,
    f: [V; 3],
    acc: [V; 3],
) -> [V; 3] {
    let h = -sz;
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let ri5 = ri3 * ri * ri;
    let xf = dot(dx, dy, dz, f);
    let xfe = dot(dx, dy, dz, [f[0], f[1], -f[2]]);
    let g = h * -2.0 * tz;
    let gr = g * ri3;
    let cx = (h * 2.0).mul_add(-f[2], xf) * -ri3 - g * 3.0 * xfe * ri5;
    // fe_a g / R^3 - f_a / R: f_a (g/R^3 - 1/R) for a = 1, 2 and -f_3 (g/R^3 + 1/R).
    let (c12, c3) = (gr - ri, -(gr + ri));
    let h3 = h * 2.0 * xfe * ri3;
    [
        cx.mul_add(dx, c12.mul_add(f[0], acc[0])),
        cx.mul_add(dy, c12.mul_add(f[1], acc[1])),
        cx.mul_add(dz, c3.mul_add(f[2], acc[2] + h3)),
    ]
}

/// Image part of the wall double layer for a source stored at its image point, unscaled
/// (`-1 / (8 pi)` applied by the driver): the formula of [`image_stresslet_p2p_scalar`] with
/// `xi = (-dx, -dy, dz)`, `h = x3`.
#[inline(always)]
fn image_stresslet_pair<V: Arith>(dx: V, dy: V, dz: V, tz: V, sz: V, v: [V; 6]) -> [V; 3] {
    image_stresslet_add(dx, dy, dz, tz, sz, v, [V::splat(0.0); 3])
}

/// `acc + ` [`image_stresslet_pair`], collected by vector. With `y3 = -sz` (the source height),
/// `xi3 = h + y3`, `S xi = n (xi.q) + q (xi.n)`, `xsx = 2 (xi.q)(xi.n)` and
/// `beta = -6 (q.n)/R^5 + 15 xsx/R^7`, the terms of [`image_stresslet_p2p_scalar`] regroup to
/// `u = A xi + e (B xi + C S xi + e3 D)` (`e = (1, 1, -1)` componentwise) with
/// `A = 3 xsx/R^5`, `B = -12 h (q.n) xi3/R^5 - 2 h y3 beta`, `C = 12 h y3/R^5`,
/// `D = 6 h xsx/R^5` (the `h - xi3 = -y3` difference taken exactly; tested against it).
#[inline(always)]
fn image_stresslet_add<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    tz: V,
    sz: V,
    v: [V; 6],
    acc: [V; 3],
) -> [V; 3] {
    let (h, y3) = (tz, -sz);
    let (q, n) = ([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri5 = ri2 * ri2 * ri;
    let ri7 = ri5 * ri2;
    let qdn = q[2].mul_add(n[2], q[1].mul_add(n[1], q[0] * n[0]));
    // xi = (-dx, -dy, dz).
    let xq = dz.mul_add(q[2], -dy.mul_add(q[1], dx * q[0]));
    let xn = dz.mul_add(n[2], -dy.mul_add(n[1], dx * n[0]));
    let xsx = xq * 2.0 * xn;
    let beta = (qdn * -6.0).mul_add(ri5, xsx * 15.0 * ri7);
    let a = xsx * 3.0 * ri5;
    let b = (h * -12.0 * qdn * dz).mul_add(ri5, h * -2.0 * y3 * beta);
    let c = h * 12.0 * y3 * ri5;
    let d = h * 6.0 * xsx * ri5;
    let sx = |k: usize| n[k].mul_add(xq, q[k] * xn);
    // Components 1, 2: -(A + B) d_k + C (S xi)_k; component 3: (A - B) dz - C (S xi)_3 - D.
    let ab = -(a + b);
    [
        ab.mul_add(dx, c.mul_add(sx(0), acc[0])),
        ab.mul_add(dy, c.mul_add(sx(1), acc[1])),
        (a - b).mul_add(dz, (-c).mul_add(sx(2), acc[2] - d)),
    ]
}

/// Both image parts, `[f, q, n]`, unscaled (`1 / (8 pi)` by the driver).
#[inline(always)]
fn image_both_pair<V: Arith>(dx: V, dy: V, dz: V, tz: V, sz: V, v: [V; 9]) -> [V; 3] {
    image_both_add(dx, dy, dz, tz, sz, v, [V::splat(0.0); 3])
}

/// `acc + ` [`image_both_pair`], fused: the double layer is linear in `q`, so its `-1` goes on
/// `q` (a sign flip) and both parts accumulate into `acc`.
#[inline(always)]
fn image_both_add<V: Arith>(dx: V, dy: V, dz: V, tz: V, sz: V, v: [V; 9], acc: [V; 3]) -> [V; 3] {
    let acc = image_stokeslet_add(dx, dy, dz, tz, sz, [v[0], v[1], v[2]], acc);
    let qn = [-v[3], -v[4], -v[5], v[6], v[7], v[8]];
    image_stresslet_add(dx, dy, dz, tz, sz, qn, acc)
}

/// Stokeslet velocity and pressure `[u, p]`, unscaled (`/ (8 pi)` by the driver):
/// `p = 2 (r.f) / r^3` (`green::stokeslet_pressure`).
#[inline(always)]
fn stokeslet_pressure_pair<V: Arith>(dx: V, dy: V, dz: V, f: [V; 3]) -> [V; 4] {
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rf = (dx * f[0] + dy * f[1] + dz * f[2]) * ri3;
    [
        f[0] * ri + dx * rf,
        f[1] * ri + dy * rf,
        f[2] * ri + dz * rf,
        rf * 2.0,
    ]
}

/// [`stokes_source_pair`] plus the pressure `2 (r.f) / r^3` (the point source has none).
#[inline(always)]
fn stokes_source_pressure_pair<V: Arith>(dx: V, dy: V, dz: V, fm: [V; 4]) -> [V; 4] {
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let rf = (dx * fm[0] + dy * fm[1] + dz * fm[2]) * ri3;
    let rfm = rf + fm[3] * 2.0 * ri3;
    [
        fm[0] * ri + dx * rfm,
        fm[1] * ri + dy * rfm,
        fm[2] * ri + dz * rfm,
        rf * 2.0,
    ]
}

/// [`image_stokeslet_pair`] plus the image pressure
/// `P^img.f = -2 (X.f) / R^3 - 2 h (2 fe_3 / R^3 - 6 X_3 (X.fe) / R^5)` (`green::blake_image`).
#[inline(always)]
fn image_stokeslet_pressure_pair<V: Arith>(dx: V, dy: V, dz: V, tz: V, sz: V, f: [V; 3]) -> [V; 4] {
    let v = image_stokeslet_pair(dx, dy, dz, tz, sz, f);
    let h = -sz;
    let ri = inv_r(dx, dy, dz);
    let ri3 = ri * ri * ri;
    let ri5 = ri3 * ri * ri;
    let xf = dx * f[0] + dy * f[1] + dz * f[2];
    let xfe = dx * f[0] + dy * f[1] - dz * f[2];
    let p = xf * -2.0 * ri3 - h * 2.0 * (f[2] * -2.0 * ri3 - dz * 6.0 * xfe * ri5);
    [v[0], v[1], v[2], p]
}

/// Fast P2P loops, one module per kernel (each holds its own dispatch wrappers).
pub mod p2p {
    use super::*;
    /// Laplace `q / (4 pi r)`.
    pub mod laplace {
        use super::*;
        p2p_eval!(plain, 1, 1, 1.0 / (4.0 * PI), laplace_pair);
    }
    /// Stokeslet `(I/r + r r^T/r^3) f / (8 pi)`.
    pub mod stokeslet {
        use super::*;
        p2p_eval!(fused, 3, 3, 1.0 / (8.0 * PI), stokeslet_pair, stokeslet_add);
    }
    /// Double layer `-(3/(4 pi)) r (r.q)(r.n) / r^5`, density `[q, n]`.
    pub mod stresslet {
        use super::*;
        p2p_eval!(
            fused,
            6,
            3,
            -3.0 / (4.0 * PI),
            stresslet_pair,
            stresslet_add
        );
    }
    /// Stokeslet plus point source, density `[f, m]`.
    pub mod stokes_source {
        use super::*;
        p2p_eval!(
            fused,
            4,
            3,
            1.0 / (8.0 * PI),
            stokes_source_pair,
            stokes_source_add
        );
    }
    /// Stokeslet plus double layer, density `[f, q, n]`.
    pub mod stokeslet_stresslet {
        use super::*;
        p2p_eval!(
            fused,
            9,
            3,
            1.0 / (8.0 * PI),
            stokeslet_stresslet_pair,
            stokeslet_stresslet_add
        );
    }
    /// Blake image Stokeslet (source at the image point).
    pub mod image_stokeslet {
        use super::*;
        p2p_eval!(
            fused_heights,
            3,
            3,
            1.0 / (8.0 * PI),
            image_stokeslet_pair,
            image_stokeslet_add
        );
    }
    /// Wall double-layer image (source at the image point).
    pub mod image_stresslet {
        use super::*;
        p2p_eval!(
            fused_heights,
            6,
            3,
            -1.0 / (8.0 * PI),
            image_stresslet_pair,
            image_stresslet_add
        );
    }
    /// Both image parts.
    pub mod image_both {
        use super::*;
        p2p_eval!(
            fused_heights,
            9,
            3,
            1.0 / (8.0 * PI),
            image_both_pair,
            image_both_add
        );
    }
    /// Stokeslet velocity and pressure.
    pub mod stokeslet_pressure {
        use super::*;
        p2p_eval!(plain, 3, 4, 1.0 / (8.0 * PI), stokeslet_pressure_pair);
    }
    /// Stokeslet plus point source, velocity and pressure.
    pub mod stokes_source_pressure {
        use super::*;
        p2p_eval!(plain, 4, 4, 1.0 / (8.0 * PI), stokes_source_pressure_pair);
    }
    /// Blake image Stokeslet, velocity and pressure.
    pub mod image_stokeslet_pressure {
        use super::*;
        p2p_eval!(
            heights,
            3,
            4,
            1.0 / (8.0 * PI),
            image_stokeslet_pressure_pair
        );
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokeslet_pressure::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokes_source_pressure::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::image_stokeslet_pressure::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::laplace::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokeslet::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stresslet::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokes_source::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::stokeslet_stresslet::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::image_stokeslet::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::image_stresslet::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
        p2p::image_both::eval_f32(s, t, out)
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
                let cc = xi[2] * bb + c3 * d3;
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
    /// [`TargetKernel::p2p`] with the pairs in single precision (see [`Kernel::p2p_f32`]).
    fn p2p_f32(&self, s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
        self.p2p(s, t, out)
    }
}

/// Stokeslet traction, unscaled (`/ (8 pi)` by the driver): `-6 r (r.f)(r.n) / r^5`.
#[inline(always)]
fn stokeslet_traction_pair<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    _tz: V,
    _sz: V,
    n: [V; 3],
    f: [V; 3],
) -> [V; 3] {
    stokeslet_traction_add(dx, dy, dz, _tz, _sz, n, f, [V::splat(0.0); 3])
}

/// `acc + ` [`stokeslet_traction_pair`], fused.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn stokeslet_traction_add<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    _tz: V,
    _sz: V,
    n: [V; 3],
    f: [V; 3],
    acc: [V; 3],
) -> [V; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri5 = ri2 * ri2 * ri;
    let (rf, rn) = (dot(dx, dy, dz, f), dot(dx, dy, dz, n));
    add_along_r(dx, dy, dz, rf * -6.0 * rn * ri5, acc)
}

/// Traction of the Stokeslet plus point source `[f, m]` (the equivalent kernel
/// [`StokesSource`]), unscaled (`/ (8 pi)` by the driver). The source velocity
/// `2 m r / r^3` (over `8 pi`) is a potential flow (pressure 0), so its stress is twice the
/// strain: `4 m (d_ik / r^3 - 3 r_i r_k / r^5)`, traction `4 m (n / r^3 - 3 r (r.n) / r^5)`.
#[inline(always)]
fn stokes_source_traction_pair<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    _tz: V,
    _sz: V,
    n: [V; 3],
    fm: [V; 4],
) -> [V; 3] {
    stokes_source_traction_add(dx, dy, dz, _tz, _sz, n, fm, [V::splat(0.0); 3])
}

/// `acc + ` [`stokes_source_traction_pair`], fused.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn stokes_source_traction_add<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    _tz: V,
    _sz: V,
    n: [V; 3],
    fm: [V; 4],
    acc: [V; 3],
) -> [V; 3] {
    let ri = inv_r(dx, dy, dz);
    let ri2 = ri * ri;
    let ri3 = ri2 * ri;
    let ri5 = ri3 * ri2;
    let rf = dot(dx, dy, dz, [fm[0], fm[1], fm[2]]);
    let rn = dot(dx, dy, dz, n);
    let c = fm[3].mul_add(V::splat(2.0), rf) * -6.0 * rn * ri5;
    let m4 = fm[3] * 4.0 * ri3;
    let base = [
        m4.mul_add(n[0], acc[0]),
        m4.mul_add(n[1], acc[1]),
        m4.mul_add(n[2], acc[2]),
    ];
    add_along_r(dx, dy, dz, c, base)
}

/// Image part of Blake's stress contracted with the target normal, for a source stored at its
/// image point (`X = x - y* = (dx, dy, dz)`, `h = y3 = -sz`), unscaled (`/ (8 pi)` by the
/// driver). See [`image_traction_p2p_scalar`] for the formula.
#[inline(always)]
fn image_traction_pair<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    tz: V,
    sz: V,
    n: [V; 3],
    f: [V; 3],
) -> [V; 3] {
    image_traction_add(dx, dy, dz, tz, sz, n, f, [V::splat(0.0); 3])
}

/// `acc + ` [`image_traction_pair`], fused.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn image_traction_add<V: Arith>(
    dx: V,
    dy: V,
    dz: V,
    _tz: V,
    sz: V,
    n: [V; 3],
    f: [V; 3],
    acc: [V; 3],
) -> [V; 3] {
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
    let h2 = h * 4.0 * h;
    let h1 = h * 2.0;
    // Coefficients of X_i, of fe_i and of n_i.
    let cx = xf * 6.0 * xn * ri5 + h2 * (nfe * -3.0 * ri5 + xfe * 15.0 * xn * ri7)
        - h1 * ((fe[2] * xn + dz * nfe) * -6.0 * ri5 + dz * 30.0 * xn * xfe * ri7);
    let cfe = h2 * -3.0 * xn * ri5 + h1 * 6.0 * dz * xn * ri5;
    let cn = h2 * -3.0 * xfe * ri5;
    let along = |k: usize| cx.mul_add(x[k], cfe.mul_add(fe[k], cn.mul_add(n[k], acc[k])));
    [along(0), along(1), along(2)]
}

/// Fast P2P loops of the target-side (traction) kernels.
pub mod p2p_traction {
    use super::*;
    /// Stokeslet traction `-(3/(4 pi)) r (r.f)(r.n) / r^5`.
    pub mod stokeslet {
        use super::*;
        p2p_eval!(
            fused_normal,
            3,
            3,
            1.0 / (8.0 * PI),
            stokeslet_traction_pair,
            stokeslet_traction_add
        );
    }
    /// Traction of the Stokeslet plus point source, density `[f, m]`.
    pub mod stokes_source {
        use super::*;
        p2p_eval!(
            fused_normal,
            4,
            3,
            1.0 / (8.0 * PI),
            stokes_source_traction_pair,
            stokes_source_traction_add
        );
    }
    /// Image part of Blake's traction (source at the image point).
    pub mod image_stokeslet {
        use super::*;
        p2p_eval!(
            fused_normal,
            3,
            3,
            1.0 / (8.0 * PI),
            image_traction_pair,
            image_traction_add
        );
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
        p2p_traction::stokeslet::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
        p2p_traction::stokes_source::eval_f32(s, t, out)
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
    fn p2p_f32(&self, s: &Sources<'_>, t: &NormalTargets<'_>, out: &mut [f64]) {
        p2p_traction::image_stokeslet::eval_f32(s, t, out)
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

#[cfg(test)]
mod lane_tests {
    use super::*;

    /// The AVX2 path and the portable one give the same bits (same operations, same order),
    /// also for a source count that is not a multiple of [`LANES`] and for the self pair.
    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        let mut seed = 7u64;
        let mut r = move || crate::test_rng::uniform(&mut seed);
        let (ns, nt) = (37, 23);
        let mut p: [Vec<f64>; 3] = std::array::from_fn(|_| (0..ns).map(|_| r()).collect());
        p[2].iter_mut().for_each(|z| *z = -0.1 - *z);
        let mut x: [Vec<f64>; 3] = std::array::from_fn(|_| (0..nt).map(|_| r()).collect());
        // One target on a source (in free space: the self pair) and the rest above the wall.
        x[2].iter_mut().for_each(|z| *z += 0.05);
        let q: Vec<f64> = (0..9 * ns).map(|_| r() - 0.5).collect();
        let n: [Vec<f64>; 3] = std::array::from_fn(|_| (0..nt).map(|_| r() - 0.5).collect());
        let s = |z: &[f64], dim: usize| -> (Vec<f64>, Vec<f64>) {
            (z.to_vec(), q[..dim * ns].to_vec())
        };
        type Eval = fn(&Sources<'_>, &Targets<'_>, &mut [f64]);
        type EvalN = fn(&Sources<'_>, &NormalTargets<'_>, &mut [f64]);
        // (fast, portable, source dim, target dim, image kernel) of each P2P loop.
        macro_rules! both {
            ($t:ty; $m:path, $($rest:expr),*) => {{
                use $m as m;
                (m::eval as $t, m::eval_portable as $t, $($rest),*)
            }};
        }
        let plain: [(Eval, Eval, usize, usize, bool); 6] = [
            both!(Eval; p2p::stokeslet, 3, 3, false),
            both!(Eval; p2p::stresslet, 6, 3, false),
            both!(Eval; p2p::stokeslet_stresslet, 9, 3, false),
            both!(Eval; p2p::image_stresslet, 6, 3, true),
            both!(Eval; p2p::image_stokeslet, 3, 3, true),
            both!(Eval; p2p::image_both, 9, 3, true),
        ];
        for (k, (fast, portable, sd, td, image)) in plain.into_iter().enumerate() {
            let mut sx = p.clone();
            if !image {
                sx[2].iter_mut().for_each(|z| *z = -*z);
                sx[0][5] = x[0][3];
                sx[1][5] = x[1][3];
                sx[2][5] = x[2][3];
            }
            let (z, qq) = s(&sx[2], sd);
            let src = Sources {
                x: &sx[0],
                y: &sx[1],
                z: &z,
                q: &qq,
            };
            let tgt = Targets {
                x: &x[0],
                y: &x[1],
                z: &x[2],
            };
            let (mut a, mut b) = (vec![0.0; td * nt], vec![0.0; td * nt]);
            fast(&src, &tgt, &mut a);
            portable(&src, &tgt, &mut b);
            assert!(a.iter().all(|v| v.is_finite()), "kernel {k}");
            assert_eq!(a, b, "kernel {k}");
        }
        let normal: [(EvalN, EvalN, usize); 3] = [
            both!(EvalN; p2p_traction::stokeslet, 3),
            both!(EvalN; p2p_traction::stokes_source, 4),
            both!(EvalN; p2p_traction::image_stokeslet, 3),
        ];
        for (k, (fast, portable, sd)) in normal.into_iter().enumerate() {
            let (z, qq) = s(&p[2], sd);
            let src = Sources {
                x: &p[0],
                y: &p[1],
                z: &z,
                q: &qq,
            };
            let tgt = NormalTargets {
                t: Targets {
                    x: &x[0],
                    y: &x[1],
                    z: &x[2],
                },
                nx: &n[0],
                ny: &n[1],
                nz: &n[2],
            };
            let (mut a, mut b) = (vec![0.0; 3 * nt], vec![0.0; 3 * nt]);
            fast(&src, &tgt, &mut a);
            portable(&src, &tgt, &mut b);
            assert_eq!(a, b, "traction kernel {k}");
        }
    }

    /// The single-precision near field: the AVX2 path and the portable one give the same bits
    /// (also for a source count that is not a multiple of 8, and the self pair); every loop is
    /// within 1e-5 of the `f64` one (relative L2; its pairs are a few `f32` roundings), also
    /// at the scale 1e-6 (where the image double layer's `1/r^7` overflows `f32` and its blocks
    /// are redone in `f64`); and a target with a pair closer than the block's extent over
    /// [`F32_CLOSE`] gets its `f64` row.
    #[test]
    fn single_precision_near_field() {
        let mut seed = 11u64;
        let mut r = move || crate::test_rng::uniform(&mut seed);
        let (ns, nt) = (45, 29);
        let p: [Vec<f64>; 3] = std::array::from_fn(|_| (0..ns).map(|_| r()).collect());
        let mut x: [Vec<f64>; 3] = std::array::from_fn(|_| (0..nt).map(|_| r()).collect());
        x[2].iter_mut().for_each(|z| *z += 0.05);
        let q: Vec<f64> = (0..9 * ns).map(|_| r() - 0.5).collect();
        let n: [Vec<f64>; 3] = std::array::from_fn(|_| (0..nt).map(|_| r() - 0.5).collect());
        type Eval = fn(&Sources<'_>, &Targets<'_>, &mut [f64]);
        type EvalN = fn(&Sources<'_>, &NormalTargets<'_>, &mut [f64]);
        macro_rules! three {
            ($t:ty; $m:path, $($rest:expr),*) => {{
                use $m as m;
                (m::eval as $t, m::eval_f32 as $t, m::eval_f32_portable as $t, $($rest),*)
            }};
        }
        let rel = |a: &[f64], b: &[f64]| {
            let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
            (d / b.iter().map(|y| y * y).sum::<f64>()).sqrt()
        };
        let plain: [(Eval, Eval, Eval, usize, usize, bool); 7] = [
            three!(Eval; p2p::laplace, 1, 1, false),
            three!(Eval; p2p::stokeslet, 3, 3, false),
            three!(Eval; p2p::stresslet, 6, 3, false),
            three!(Eval; p2p::stokeslet_stresslet, 9, 3, false),
            three!(Eval; p2p::image_stresslet, 6, 3, true),
            three!(Eval; p2p::image_stokeslet, 3, 3, true),
            three!(Eval; p2p::image_both, 9, 3, true),
        ];
        // The field of sources `s` (density dim `sd`) at targets `t` (`td` outputs).
        let field = |f: Eval, s: &[Vec<f64>; 3], t: &[Vec<f64>; 3], sd: usize, td: usize| {
            let src = Sources {
                x: &s[0],
                y: &s[1],
                z: &s[2],
                q: &q[..sd * s[0].len()],
            };
            let tgt = Targets {
                x: &t[0],
                y: &t[1],
                z: &t[2],
            };
            let mut u = vec![0.0; td * t[0].len()];
            f(&src, &tgt, &mut u);
            u
        };
        let scaled = |v: &[Vec<f64>; 3], c: f64| -> [Vec<f64>; 3] {
            std::array::from_fn(|d| v[d].iter().map(|a| a * c).collect())
        };
        for (k, (exact, fast, portable, sd, td, image)) in plain.into_iter().enumerate() {
            let mut sx = p.clone();
            if image {
                sx[2].iter_mut().for_each(|z| *z = -0.1 - *z);
            } else {
                sx[0][5] = x[0][3];
                sx[1][5] = x[1][3];
                sx[2][5] = x[2][3];
            }
            let a = field(fast, &sx, &x, sd, td);
            assert_eq!(a, field(portable, &sx, &x, sd, td), "kernel {k}");
            let err = rel(&a, &field(exact, &sx, &x, sd, td));
            assert!(err < 1e-5 && err > 0.0, "kernel {k}: {err:e}");
            // A target 1e-4 from a source (free space) or from an image point (the wall), in
            // a unit block: closer than the block over F32_CLOSE, so that target runs in f64.
            let mut t2 = x.clone();
            for d in 0..3 {
                t2[d][0] = sx[d][2];
            }
            t2[2][0] += 1e-4;
            let (a, e) = (
                field(fast, &sx, &t2, sd, td),
                field(exact, &sx, &t2, sd, td),
            );
            for c in 0..td {
                assert_eq!(a[c * nt], e[c * nt], "kernel {k}: the close target in f64");
            }
            assert_ne!(a, e, "kernel {k}: the other targets stay in f32");
            assert_eq!(a, field(portable, &sx, &t2, sd, td), "kernel {k}");
            assert!(rel(&a, &e) < 1e-5, "kernel {k}");
            // At the scale 1e-6 the image double layer's 1/r^7 overflows f32 (its blocks are
            // redone in f64); the other kernels stay within f32's range.
            if image {
                let (s6, t6) = (scaled(&sx, 1e-6), scaled(&x, 1e-6));
                let e = field(exact, &s6, &t6, sd, td);
                assert!(e.iter().all(|v| v.is_finite()), "kernel {k}");
                let err = rel(&field(fast, &s6, &t6, sd, td), &e);
                assert!(err < 1e-5, "kernel {k} at 1e-6 scale: {err:e}");
            }
        }
        let normal: [(EvalN, EvalN, EvalN, usize); 3] = [
            three!(EvalN; p2p_traction::stokeslet, 3),
            three!(EvalN; p2p_traction::stokes_source, 4),
            three!(EvalN; p2p_traction::image_stokeslet, 3),
        ];
        for (k, (exact, fast, portable, sd)) in normal.into_iter().enumerate() {
            let mut sz = p[2].clone();
            if k == 2 {
                sz.iter_mut().for_each(|z| *z = -0.1 - *z);
            }
            let src = Sources {
                x: &p[0],
                y: &p[1],
                z: &sz,
                q: &q[..sd * ns],
            };
            let tgt = NormalTargets {
                t: Targets {
                    x: &x[0],
                    y: &x[1],
                    z: &x[2],
                },
                nx: &n[0],
                ny: &n[1],
                nz: &n[2],
            };
            let (mut e, mut a, mut b) = (vec![0.0; 3 * nt], vec![0.0; 3 * nt], vec![0.0; 3 * nt]);
            exact(&src, &tgt, &mut e);
            fast(&src, &tgt, &mut a);
            portable(&src, &tgt, &mut b);
            assert_eq!(a, b, "traction kernel {k}");
            let err = rel(&a, &e);
            assert!(err < 1e-5 && err > 0.0, "traction kernel {k}: {err:e}");
        }
    }
}
