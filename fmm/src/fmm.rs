//! The FMM plan: build once for a set of sources/targets, evaluate for many densities.

use crate::kernel::{self, Kernel, NormalTargets, Sources, TargetKernel, Targets};
use crate::ops::{self, M2l, Operators, R_INNER, R_OUTER};
use crate::tree::Octree;
use faer::{Mat, Par};
use rayon::prelude::*;
use std::borrow::Cow;
use std::sync::Arc;

/// An offset index and its M2L pairs `(source box, target box)`, all of them or those left.
type OffsetPairs<'a> = (usize, Cow<'a, [(u32, u32)]>);

/// Which potential to evaluate (normalisation in the crate docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum KernelKind {
    /// `u = q / (4 pi r)`; density 1, output 1. No wall version.
    Laplace,
    /// `u = (I/r + r r^T/r^3) f / (8 pi)`; density `f` (3), output 3.
    Stokeslet,
    /// `u_i = -(3/(4 pi)) r_i r_j r_k / r^5 q_j n_k`; density `q` (3), normals `n` fixed in the plan.
    Stresslet,
    /// Stokeslet plus double layer; density `[f, q]` (6 per source), normals in the plan.
    StokesletStresslet,
    /// Traction of the Stokeslet at targets with a normal each (the adjoint double layer):
    /// `t_i = T_ijk(x, y) n_k(x) f_j / (8 pi) = -(3/(4 pi)) r_i (r.f)(r.n) / r^5`, with the wall
    /// Blake's stress `T^W`; density `f` (3), output 3, target normals fixed in the plan
    /// ([`Fmm::with_target_normals`]).
    StokesletTraction,
}

impl KernelKind {
    /// Density components per source passed to [`Fmm::evaluate`].
    pub fn density_dim(self) -> usize {
        match self {
            KernelKind::Laplace => 1,
            KernelKind::Stokeslet | KernelKind::Stresslet | KernelKind::StokesletTraction => 3,
            KernelKind::StokesletStresslet => 6,
        }
    }
    /// Whether the kernel needs source normals.
    pub fn needs_normals(self) -> bool {
        matches!(self, KernelKind::Stresslet | KernelKind::StokesletStresslet)
    }
    /// Whether the kernel needs a normal at each target ([`Fmm::with_target_normals`]).
    pub fn needs_target_normals(self) -> bool {
        matches!(self, KernelKind::StokesletTraction)
    }
    /// Output components per target.
    pub fn target_dim(self) -> usize {
        match self {
            KernelKind::Laplace => 1,
            _ => 3,
        }
    }
    /// The cost of a near-field pair of this kernel with a real source and with an image
    /// source, in `f64` Stokeslet pairs ([`CostModel`]). Measured 2026-12-22 (`--example
    /// kernel_cost`, one thread, and fitted in the FMM's leaves on 2 threads): the double
    /// layer runs at the Stokeslet's rate, the Stokeslet + double layer at 0.65-0.8 of it;
    /// the images are the longer formulas (Stokeslet 1.6x its free pair, double layer 2.3x,
    /// both 3.3-3.5x).
    pub fn near_pair_cost(self) -> (f64, f64) {
        match self {
            KernelKind::Laplace => (0.5, 1.0),
            KernelKind::Stokeslet => (1.0, 1.6),
            KernelKind::Stresslet => (1.0, 2.3),
            KernelKind::StokesletStresslet => (1.25, 4.2),
            KernelKind::StokesletTraction => (1.0, 2.0),
        }
    }
    /// Name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            KernelKind::Laplace => "laplace",
            KernelKind::Stokeslet => "stokeslet",
            KernelKind::Stresslet => "stresslet",
            KernelKind::StokesletStresslet => "stokeslet+stresslet",
            KernelKind::StokesletTraction => "traction",
        }
    }
    /// Free-space point kernel (source data: density then normals). For the target-side
    /// kernels ([`KernelKind::needs_target_normals`]) this is the kernel their sources present
    /// to the check surfaces in P2M and P2L (Stokeslet velocity and pressure, 4 outputs); the
    /// output at the targets is [`KernelKind::target_kernel`].
    pub fn kernel(self) -> Box<dyn Kernel> {
        match self {
            KernelKind::StokesletTraction => Box::new(kernel::StokesletPressure),
            KernelKind::Laplace => Box::new(kernel::Laplace),
            KernelKind::Stokeslet => Box::new(kernel::Stokeslet),
            KernelKind::Stresslet => Box::new(kernel::Stresslet),
            KernelKind::StokesletStresslet => Box::new(kernel::StokesletStresslet),
        }
    }
    /// Image part of the wall kernel, for sources stored at their mirror points.
    pub fn image_kernel(self) -> Option<Box<dyn Kernel>> {
        match self {
            KernelKind::Laplace => None,
            KernelKind::Stokeslet => Some(Box::new(kernel::BlakeImageStokeslet)),
            KernelKind::StokesletTraction => Some(Box::new(kernel::BlakeImageStokesletPressure)),
            KernelKind::Stresslet => Some(Box::new(kernel::BlakeImageStresslet)),
            KernelKind::StokesletStresslet => Some(Box::new(kernel::BlakeImageStokesletStresslet)),
        }
    }
    /// The image part as the check surfaces see it (P2M, P2L): the Stokes part and the two
    /// harmonic channels of [`crate::kernel::StokesSourceLaplace2`] (see `kernel/split.rs`).
    fn image_check_kernel(self) -> Option<Box<dyn Kernel>> {
        match self {
            KernelKind::Laplace => None,
            KernelKind::Stokeslet => Some(Box::new(kernel::ImageStokesletSplit)),
            KernelKind::StokesletTraction => Some(Box::new(kernel::ImageStokesletPressureSplit)),
            KernelKind::Stresslet => Some(Box::new(kernel::ImageStressletSplit)),
            KernelKind::StokesletStresslet => Some(Box::new(kernel::ImageStokesletStressletSplit)),
        }
    }
    /// Target-side kernels `(free, image part of the wall kernel, equivalent kernel)` of the
    /// kinds that need target normals, `None` for the others.
    pub fn target_kernels(self) -> Option<TargetKernels> {
        match self {
            KernelKind::StokesletTraction => Some((
                Box::new(kernel::StokesletTraction),
                Box::new(kernel::BlakeImageStokesletTraction),
                Box::new(kernel::StokesSourceTraction),
            )),
            _ => None,
        }
    }
    /// The free-space target-side kernel (see [`KernelKind::target_kernels`]).
    pub fn target_kernel(self) -> Option<Box<dyn TargetKernel>> {
        self.target_kernels().map(|k| k.0)
    }
    /// Equivalent-density kernel: name, kernel, homogeneity degree per source component,
    /// extra degree per target component (see [`ops::Operators::target_shifts`]). `split`: a
    /// wall plan whose image far field is carried by two Laplace channels (`kernel/split.rs`).
    fn equivalent(self, split: bool) -> (&'static str, Box<dyn Kernel>, Vec<i32>, Vec<i32>) {
        match (self, split) {
            (KernelKind::Laplace, _) => ("laplace", Box::new(kernel::Laplace), vec![-1], vec![0]),
            // Velocity and pressure on the check surfaces: the traction needs the pressure of
            // the local expansions, which the velocity alone fixes only up to a constant.
            (KernelKind::StokesletTraction, false) => (
                "stokes+source+pressure",
                Box::new(kernel::StokesSourcePressure),
                vec![-1, -1, -1, -2],
                vec![0, 0, 0, 1],
            ),
            (KernelKind::StokesletTraction, true) => (
                "stokes+source+pressure+laplace2",
                Box::new(kernel::StokesSourcePressureLaplace2),
                vec![-1, -1, -1, -2, -1, -1],
                vec![0, 0, 0, 1, 0, 0],
            ),
            (_, false) => (
                "stokes+source",
                Box::new(kernel::StokesSource),
                vec![-1, -1, -1, -2],
                vec![0, 0, 0],
            ),
            (_, true) => (
                "stokes+source+laplace2",
                Box::new(kernel::StokesSourceLaplace2),
                vec![-1, -1, -1, -2, -1, -1],
                vec![0; 5],
            ),
        }
    }
}

/// Target-side kernels of a kind: free space, image part of the wall kernel, equivalent kernel.
pub type TargetKernels = (
    Box<dyn TargetKernel>,
    Box<dyn TargetKernel>,
    Box<dyn TargetKernel>,
);

/// Options of a plan.
#[derive(Clone, Copy, Debug)]
pub struct FmmOptions {
    /// Requested relative accuracy, `10^-digits` (1..=12).
    pub digits: u32,
    /// Surface points per edge; `None`: chosen from `digits` by [`order_for_digits`].
    pub order: Option<usize>,
    /// Maximum number of sources (real + image), or of targets, in a leaf; `None`: default.
    pub max_leaf: Option<usize>,
    /// Whether to add the no-slip wall at `z = 0` (Blake image system).
    pub wall: bool,
    /// Precision of the leaves' near-field pairs (P2P); default [`NearPrecision::Auto`].
    pub near: NearPrecision,
}

impl Default for FmmOptions {
    fn default() -> Self {
        FmmOptions {
            digits: 6,
            order: None,
            max_leaf: None,
            wall: false,
            near: NearPrecision::Auto,
        }
    }
}

/// Precision of the near field (the P2P of neighbouring leaves; P2M, P2L and the direct sum
/// stay `f64`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NearPrecision {
    /// `f32` pairs ([`kernel::Kernel::p2p_f32`], about 2x the pairs a second) when the request
    /// is at most [`NEAR_F32_MAX_DIGITS`] digits and the points' half-extent is within
    /// [`NEAR_F32_SCALES`] (the `1/r^7` image terms stay within `f32`'s range); `f64`
    /// otherwise.
    #[default]
    Auto,
    /// Always `f64`.
    Double,
    /// Always `f32` (whatever the digits; a block whose pairs overflow is redone in `f64`).
    Single,
}

/// Most digits for which [`NearPrecision::Auto`] takes `f32` pairs. Their relative error is
/// 2e-7 - 5e-7 a block (`kernel_cost`); at the 3-digit order they moved the FMM's output by
/// 4e-8 to 1.1e-6 and its errors against the direct sum by under 2%
/// (`tests/accuracy.rs::single_precision_near_field_keeps_3_digits`). At 4 digits the margin
/// would be 10x less.
pub const NEAR_F32_MAX_DIGITS: u32 = 3;

/// Half-extents of the points (half the largest side of their bounding box, images included)
/// for which [`NearPrecision::Auto`] takes `f32` pairs: near-field distances up to a few times
/// this keep `r^-7` above `f32`'s smallest normal number, and the scales of a few elements
/// keep it below its largest.
pub const NEAR_F32_SCALES: (f64, f64) = (1.0 / 1024.0, 8192.0);

/// Cost of an `f32` near-field pair against an `f64` one in [`CostModel`]: the leaves'
/// P2P phase of the 400-cell run took 6.7-7.1 s against 10.3 s (same trees, 2 threads).
pub const NEAR_F32_PAIR_COST: f64 = 0.7;

/// Half the largest side of the points' bounding box.
fn half_extent<'a>(points: impl Iterator<Item = &'a [f64; 3]>) -> f64 {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in points {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    (0..3).map(|d| hi[d] - lo[d]).fold(0.0, f64::max) / 2.0
}

/// Surface order (points per edge) used for a requested number of digits, from the measured
/// relative L2 errors against the direct sum (table in fmm/README.md), with at least 2x margin
/// on the hardest point set measured (the cube touching the wall). The Stokes kernels need
/// more points per edge than Laplace and the double layer one more. The wall, with the image
/// far field in harmonic channels ([`uses_split`]), needs about one order more than free space
/// up to 6 digits (twice the sources, and near the wall the image field cancels most of the
/// real one). Where a request is beyond what any order reaches (the wall beyond 9 digits, free
/// space beyond 10), the table gives the order that came closest.
///
/// Measured 2026-12-18 with the factored pseudo-inverses (`calibrate`, 20000 cube points and
/// sphere points, `MAXLEAF=100`): free 9 digits Laplace order 11 (5.8e-10 cube), Stokeslet 12
/// (3.0e-10 on 1e5 cube points, 4.6e-10 on 20000), double layer 14 (2.8e-10 cube, 3.8e-10
/// spheres; 13 gives 9.6e-10 / 1.3e-9), traction 12 (5.2e-10); 10 digits Stokeslet 13
/// (5.7e-11 - 8.1e-11); wall 6 digits Stokeslet 9 (2.3e-7 cube), double layer and Stokeslet +
/// double layer 10 (3.9e-7 cube, 1.2e-7 - 1.7e-7 spheres near the wall); 7 digits Stokeslet
/// 11 (5.8e-8), double layer 12 (7.0e-8); 8 digits Stokeslet 13 (2.2e-9; 12 gave 8.3e-9,
/// too close, and was the table's until 2026-12-22). Wall 9 digits
/// (2026-12-22, the channels' cutoffs of [`ops::pinv_cutoff`] from order 14): Stokeslet 14
/// (3.1e-10; 2.2e-9 at 13), double layer 15 (3.0e-10; 1.9e-9 at 14), Stokeslet + double
/// layer 15 (6.5e-10, a margin of 1.5x only; 2.4e-9 at 14), and 8 digits double layer 14.
pub fn order_for_digits(kind: KernelKind, digits: u32, wall: bool) -> usize {
    let d = digits.clamp(1, 12) as usize;
    match (kind, wall) {
        (KernelKind::Laplace, _) => [3, 3, 4, 5, 6, 7, 9, 10, 11, 12, 12, 12][d - 1],
        (KernelKind::Stokeslet, false) => [3, 4, 5, 6, 7, 8, 10, 11, 12, 13, 14, 14][d - 1],
        // Measured (fmm/README.md, `calibrate traction`): free 3 -> 5, 6 -> 8, 8 -> 11, 9 ->
        // 12; wall 3 -> 5, 5 -> 8 (channels), 6 -> 10, 7 -> 12, 8 -> 13 (image field fitted:
        // 1.3e-8 at 12, 4.5e-9 at 13), 9 -> 15 (8.5e-11 cube, 8.7e-11 spheres near the wall,
        // `MAXLEAF=150`; 2.0e-9 at 13 and 4.2e-10 at 14).
        (KernelKind::StokesletTraction, false) => [4, 4, 5, 6, 7, 8, 9, 11, 12, 13, 13, 13][d - 1],
        (KernelKind::StokesletTraction, true) => [4, 4, 5, 6, 8, 10, 12, 13, 15, 15, 15, 15][d - 1],
        (_, false) => [3, 4, 5, 7, 8, 9, 10, 12, 14, 14, 14, 14][d - 1],
        (KernelKind::Stokeslet, true) => [4, 4, 5, 6, 8, 9, 11, 13, 14, 14, 14, 14][d - 1],
        (_, true) => [4, 4, 5, 6, 8, 10, 12, 14, 15, 15, 15, 15][d - 1],
    }
}

/// Whether a wall plan carries the image system's far field as the Stokes part plus two
/// harmonic channels (`kernel/split.rs`) rather than as Blake's image field fitted on the check
/// surfaces. Measured (fmm/README.md): the channels are 3-10x more accurate at orders up to 9
/// for every kind, and stay so above for the velocity kernels; for the traction they reach an
/// error floor near 6e-7 at order 10, where the image field itself gives 1.3e-7, so the
/// traction uses them up to order 9 only.
pub fn uses_split(kind: KernelKind, order: usize) -> bool {
    !(kind == KernelKind::StokesletTraction && order >= 10)
}

/// The most memory the source spectra and target accumulators of one FFT M2L group may take
/// together (`LEUKO_FMM_SPECTRA_MB` overrides, in MB): a whole level's spectra were the peak of
/// wall evaluations. Measured 2026-12-18 (2 threads, 1e6 cube points, 6 digits): with the
/// chunked products of before, the wall Stokeslet (order 9) peaked at 1.78-1.84 GB with 512 MB
/// against 2.70 GB with no budget, 4-7% slower. With the products by parent pairs
/// (`Fmm::m2l_fft`) the wall Stokeslet + double layer (order 10) peaked at 1.98-2.15 GB with
/// 512 MB, 1.81-2.01 GB with 384 and 1.81 GB with 256 (evaluations 32.7, 32.1-32.6 and 35.0 s;
/// 37.2 s and 1.82 GB before), so 256.
pub const M2L_SPECTRA_BYTES: usize = 256 << 20;

fn m2l_spectra_bytes() -> usize {
    std::env::var("LEUKO_FMM_SPECTRA_MB")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
        .map_or(M2L_SPECTRA_BYTES, |mb| mb << 20)
}

/// Default leaf size for points that fill a volume: balances the O(n_leaf^2) near field against
/// the O(order^4) M2L per box (measured on the unit cube). See [`leaf_scale`] for points that
/// do not fill one.
pub fn default_max_leaf(kind: KernelKind, order: usize) -> usize {
    let _ = kind;
    (10 * order * order).clamp(64, 1000)
}

/// How much larger leaves should be than [`default_max_leaf`] for points that fill `k` of the 8
/// children of a split box on average (`k = 8`: a volume, 1; about 4: a surface; about 2:
/// isolated clusters, as cells far apart). A leaf of `n` points costs its translations `C` and
/// `c n` pairs per point with each of its occupied neighbours, about `3^d = k^(log2 3)` of them
/// for points of dimension `d = log2 k`: per point `C / n + c 3^d n`, least at
/// `n ~ (C / (c 3^d))^(1/2)`, so `n` scales as `(8 / k)^(log2(3) / 2)`. Measured (2 threads,
/// 6 digits): 1e5 Stokeslets on sphere surfaces evaluate in 0.8x the time with the leaves this
/// gives as with the cube's 490 points (2.99 against 3.85 s); the products of 200 cells 50 um
/// apart above the wall take 0.6-0.8x the time with 720 points a leaf as with 360 (and the
/// traction kernel's order check accepts one order less). At most 3x.
pub fn leaf_scale(k: f64) -> f64 {
    if k.is_nan() || k <= 0.0 {
        return 1.0;
    }
    (8.0 / k).powf(0.5 * 3f64.log2()).clamp(1.0, 3.0)
}

/// The cost of one evaluation over a tree, in `f64` Stokeslet P2P pairs, to choose between
/// trees over the same points ([`Octree::build_resized`]); only the ratio between two trees
/// matters.
///
/// Refitted 2026-12-22 on 72 plans (`bench -- --repeat 3`, 2 threads, 6 digits: six kernels
/// free and with the wall, cube and sphere points, 1e4 and 1e5, three root widths each;
/// `LEUKO_FMM_TIMING` phases against [`crate::tree::TreeWork`]), a Stokeslet pair 0.64 ns:
/// - near field: a pair of the kernel's own cost ([`KernelKind::near_pair_cost`]); a target
///   against one leaf of its U list about 60 pairs (10-25 ns fitted here, 68 ns on the 400
///   cells above the wall the model was first fitted on);
/// - FFT M2L: 8.6 us a pair at order 8 (free Stokeslet) to 26 us at order 10 (the wall's
///   Stokeslet and double layer), 0.49-0.66 pair a product of its `nf x blocks` spectral
///   products (the first fit, before the products ran by parent pairs, had one pair);
/// - M2P/P2L: one pair per surface point; a box's translations (M2M, L2L, the factored
///   pseudo-inverses) about `(n sd)(n td) / 6` pairs (0.6-0.7 ms a box for the wall's
///   Stokeslet and double layer at order 10).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CostModel {
    /// A near-field pair with a real source.
    pub pair: f64,
    /// A near-field pair with an image source.
    pub image_pair: f64,
    /// A target against one leaf of its U list.
    pub u_entry: f64,
    /// A point against one box's surface (M2P, P2L): a pair per surface point.
    pub surface: f64,
    /// One M2L pair.
    pub m2l_pair: f64,
    /// One box's translations.
    pub box_translations: f64,
}

impl CostModel {
    /// The model of a plan of `kind` with operators `ops`, its near field in `f32` or not
    /// (a pair then costs [`NEAR_F32_PAIR_COST`] of an `f64` one).
    pub fn new(kind: KernelKind, ops: &ops::Operators, near_f32: bool) -> CostModel {
        let near = if near_f32 { NEAR_F32_PAIR_COST } else { 1.0 };
        let n = ops.n() as f64;
        let translations = (n * ops.sd as f64) * (n * ops.td as f64);
        let m2l_pair = match &ops.m2l {
            ops::M2l::Fft(f) => 0.55 * (f.nf * f.blocks.len()) as f64,
            // A dense matrix product per pair (BLAS-3: several times a pair's rate).
            ops::M2l::Dense(_) => translations / 4.0,
            // Its BLAS-3 products: about a tenth of a pair a product (measured against the FFT).
            ops::M2l::Svd(c) => c.ranks().iter().map(|(t, s)| (t * s) as f64).sum::<f64>() / 10.0,
            ops::M2l::OnTheFly => n * n,
        };
        let (real, image) = kind.near_pair_cost();
        CostModel {
            pair: near * real,
            image_pair: near * image,
            u_entry: 60.0,
            surface: n,
            m2l_pair,
            box_translations: translations / 6.0,
        }
    }

    /// The modelled cost of an evaluation that does the work `w`.
    pub fn cost(&self, w: &crate::tree::TreeWork) -> f64 {
        let n = |v: u64| v as f64;
        self.pair * n(w.p2p_real)
            + self.image_pair * n(w.p2p_image)
            + self.u_entry * n(w.u_entries)
            + self.surface * n(w.m2p_targets + w.p2l_sources)
            + self.m2l_pair * n(w.v_pairs)
            + self.box_translations * n(w.boxes)
    }
}

/// Errors building a plan.
#[derive(Clone, Debug, PartialEq)]
pub enum FmmError {
    /// Bad input, with an explanation.
    Input(String),
}

impl std::fmt::Display for FmmError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FmmError::Input(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for FmmError {}

/// A precomputed FMM: octree, interaction lists and translation operators for fixed source and
/// target points (and source normals). Reuse it for many density vectors.
pub struct Fmm {
    kind: KernelKind,
    wall: bool,
    tree: Octree,
    ops: Arc<Operators>,
    real: Box<dyn Kernel>,
    /// Image part at the targets (P2P).
    image: Option<Box<dyn Kernel>>,
    /// Image part on the check surfaces (P2M, P2L): channels of the wall equivalent kernel.
    image_check: Option<Box<dyn Kernel>>,
    /// Equivalent kernel on the check surfaces (M2L and the operators).
    equiv: Box<dyn Kernel>,
    /// Equivalent kernel at the targets (L2P, M2P) where it differs from `equiv` (the wall).
    equiv_target: Option<Box<dyn Kernel>>,
    sd: usize,
    n_src: usize,
    n_tgt: usize,
    src: [Vec<f64>; 3],
    img: [Vec<f64>; 3],
    tgt: [Vec<f64>; 3],
    normals: Vec<[f64; 3]>,
    /// M2L pairs `(source box, target box)` per offset index.
    v_pairs: Vec<(u16, Vec<(u32, u32)>)>,
    /// `(target, source)` pairs at the same point: their image term is removed (the self pair
    /// is skipped entirely, image part included).
    coincident: Vec<(usize, usize)>,
    /// Unit surface grid as structure of arrays.
    unit: [Vec<f64>; 3],
    /// Target-side kernels and target normals of the traction kinds.
    traction: Option<TargetSide>,
    /// Cap on one FFT M2L group's source spectra ([`Fmm::set_m2l_spectra_bytes`]).
    m2l_spectra_bytes: usize,
    /// Whether the leaves' near field runs in `f32` ([`NearPrecision`]).
    near_f32: bool,
}

/// The target side of a plan whose output depends on a normal at each target: L2P, M2P and
/// P2P evaluate these kernels instead of the velocity kernels (the upward pass, M2L and P2L
/// are those of the source kernel).
struct TargetSide {
    real: Box<dyn TargetKernel>,
    image: Option<Box<dyn TargetKernel>>,
    equiv: Box<dyn TargetKernel>,
    /// Target normals in the tree's (sorted) target order.
    normals: [Vec<f64>; 3],
    /// Target normals in the input order.
    orig: Vec<[f64; 3]>,
}

fn check_points(name: &str, pts: &[[f64; 3]], wall: bool) -> Result<(), FmmError> {
    for (i, p) in pts.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(FmmError::Input(format!(
                "{name}: point {i} is not finite: {p:?}"
            )));
        }
        if wall && p[2] <= 0.0 {
            return Err(FmmError::Input(format!(
                "{name}: point {i} has z = {} <= 0; with the wall at z = 0 all points must have z > 0",
                p[2]
            )));
        }
    }
    Ok(())
}

fn to_soa(pts: &[[f64; 3]], perm: &[usize], mirror: bool) -> [Vec<f64>; 3] {
    std::array::from_fn(|d| {
        perm.iter()
            .map(|&i| {
                if mirror && d == 2 {
                    -pts[i][d]
                } else {
                    pts[i][d]
                }
            })
            .collect()
    })
}

impl Fmm {
    /// Plan an FMM. `targets = None` evaluates at the sources (self pair skipped).
    /// `normals` are required for the double-layer kernels (they are fixed geometry). The
    /// kernels that need target normals ([`KernelKind::StokesletTraction`]) are planned with
    /// [`Fmm::with_target_normals`]; here they are rejected with [`FmmError::Input`].
    pub fn new(
        kind: KernelKind,
        sources: &[[f64; 3]],
        normals: Option<&[[f64; 3]]>,
        targets: Option<&[[f64; 3]]>,
        opts: &FmmOptions,
    ) -> Result<Fmm, FmmError> {
        if kind.needs_target_normals() {
            return Err(FmmError::Input(format!(
                "the {} kernel needs a normal at each target: use Fmm::with_target_normals",
                kind.name()
            )));
        }
        Self::build(kind, sources, normals, targets, None, opts)
    }

    /// Plan an FMM whose output depends on a normal at each target, e.g.
    /// [`KernelKind::StokesletTraction`] (the adjoint double layer): `target_normals` has one
    /// row per target (per source when `targets = None`), finite, used as given (pass unit
    /// normals; the output is linear in them). For kinds without target normals they are
    /// ignored and this is [`Fmm::new`]. Bad lengths or non-finite entries give
    /// [`FmmError::Input`].
    pub fn with_target_normals(
        kind: KernelKind,
        sources: &[[f64; 3]],
        normals: Option<&[[f64; 3]]>,
        targets: Option<&[[f64; 3]]>,
        target_normals: &[[f64; 3]],
        opts: &FmmOptions,
    ) -> Result<Fmm, FmmError> {
        Self::build(kind, sources, normals, targets, Some(target_normals), opts)
    }

    pub(crate) fn build(
        kind: KernelKind,
        sources: &[[f64; 3]],
        normals: Option<&[[f64; 3]]>,
        targets: Option<&[[f64; 3]]>,
        target_normals: Option<&[[f64; 3]]>,
        opts: &FmmOptions,
    ) -> Result<Fmm, FmmError> {
        let _span =
            tracing::info_span!("fmm_setup", kernel = kind.name(), n = sources.len()).entered();
        if opts.wall && kind == KernelKind::Laplace {
            return Err(FmmError::Input(
                "the Laplace kernel has no wall version".into(),
            ));
        }
        if !(1..=12).contains(&opts.digits) {
            return Err(FmmError::Input(format!(
                "digits must be in 1..=12, got {}",
                opts.digits
            )));
        }
        check_points("sources", sources, opts.wall)?;
        let targets_v = targets.unwrap_or(sources);
        check_points("targets", targets_v, opts.wall)?;
        let normals_v: Vec<[f64; 3]> = match (kind.needs_normals(), normals) {
            (true, Some(n)) => {
                if n.len() != sources.len() {
                    return Err(FmmError::Input(format!(
                        "normals: {} rows but {} sources",
                        n.len(),
                        sources.len()
                    )));
                }
                if let Some(i) = n.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
                    return Err(FmmError::Input(format!("normals: row {i} is not finite")));
                }
                n.to_vec()
            }
            (true, None) => {
                return Err(FmmError::Input(format!(
                    "the {} kernel needs normals",
                    kind.name()
                )))
            }
            (false, _) => Vec::new(),
        };
        let tnormals: Option<Vec<[f64; 3]>> = if kind.needs_target_normals() {
            let tn = target_normals.ok_or_else(|| {
                FmmError::Input(format!(
                    "the {} kernel needs a normal at each target",
                    kind.name()
                ))
            })?;
            if tn.len() != targets_v.len() {
                return Err(FmmError::Input(format!(
                    "target normals: {} rows but {} targets",
                    tn.len(),
                    targets_v.len()
                )));
            }
            if let Some(i) = tn.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
                return Err(FmmError::Input(format!(
                    "target normals: row {i} is not finite"
                )));
            }
            Some(tn.to_vec())
        } else {
            None
        };
        let order = opts
            .order
            .unwrap_or_else(|| order_for_digits(kind, opts.digits, opts.wall));
        if !(2..=20).contains(&order) {
            return Err(FmmError::Input(format!(
                "order must be in 2..=20, got {order}"
            )));
        }
        let max_leaf = opts
            .max_leaf
            .unwrap_or_else(|| default_max_leaf(kind, order));
        let images: Vec<[f64; 3]> = if opts.wall {
            sources.iter().map(|p| [p[0], p[1], -p[2]]).collect()
        } else {
            Vec::new()
        };
        let split = opts.wall && uses_split(kind, order);
        let (name, equiv, degrees, shifts) = kind.equivalent(split);
        let ops = ops::cached_shifted(
            name,
            equiv.as_ref(),
            &degrees,
            &shifts,
            order,
            ops::M2lMethod::for_plan(order, opts.digits),
        );
        // Points that do not fill a volume get larger leaves (see `leaf_scale`), and the
        // leaves land where the modelled cost is least (`CostModel`); a leaf size given in
        // the options is kept.
        let near_f32 = match opts.near {
            NearPrecision::Double => false,
            NearPrecision::Single => true,
            NearPrecision::Auto => {
                let half = half_extent(sources.iter().chain(&images).chain(targets_v));
                opts.digits <= NEAR_F32_MAX_DIGITS
                    && (NEAR_F32_SCALES.0..=NEAR_F32_SCALES.1).contains(&half)
            }
        };
        let model = CostModel::new(kind, &ops, near_f32);
        let cost = |w: &crate::tree::TreeWork| model.cost(w);
        let _tt = PhaseTimer::new("tree_build");
        let tree = Octree::build_resized(
            sources,
            &images,
            targets_v,
            max_leaf,
            |occupancy| {
                let scale = leaf_scale(occupancy);
                (opts.max_leaf.is_none() && scale > 1.1)
                    .then(|| (max_leaf as f64 * scale).round() as usize)
            },
            opts.max_leaf
                .is_none()
                .then_some(&cost as &(dyn Fn(&_) -> f64 + Sync)),
        );
        drop(_tt);
        tracing::debug!(order, work = ?tree.work(), "tree");
        let real = kind.kernel();
        let sd = real.source_dim();
        let image = if opts.wall { kind.image_kernel() } else { None };
        let image_check = if split {
            kind.image_check_kernel()
        } else {
            kind.image_kernel().filter(|_| opts.wall)
        };
        let equiv_target: Option<Box<dyn Kernel>> = if split {
            Some(Box::new(kernel::StokesSourceLaplace2Velocity))
        } else {
            None
        };
        let src = to_soa(sources, &tree.src_perm, false);
        let img = to_soa(sources, &tree.img_perm, true);
        let tgt = to_soa(targets_v, &tree.tgt_perm, false);
        let mut groups: Vec<Vec<(u32, u32)>> = vec![Vec::new(); 343];
        for (b, v) in tree.v.iter().enumerate() {
            for &(a, k) in v {
                groups[k as usize].push((a, b as u32));
            }
        }
        let v_pairs = groups
            .into_iter()
            .enumerate()
            .filter(|(_, g)| !g.is_empty())
            .map(|(k, g)| (k as u16, g))
            .collect();
        let unit = std::array::from_fn(|d| ops.surf.iter().map(|p| p[d]).collect());
        let coincident = if opts.wall {
            coincident_pairs(sources, targets)
        } else {
            Vec::new()
        };
        let traction = match (tnormals, kind.target_kernels()) {
            (Some(orig), Some((real, image, equiv))) => Some(TargetSide {
                real,
                image: opts.wall.then_some(image),
                equiv: if split {
                    Box::new(kernel::StokesSourceLaplace2Traction)
                } else {
                    equiv
                },
                normals: to_soa(&orig, &tree.tgt_perm, false),
                orig,
            }),
            _ => None,
        };
        Ok(Fmm {
            traction,
            coincident,
            kind,
            wall: opts.wall,
            n_src: sources.len(),
            n_tgt: targets_v.len(),
            tree,
            ops,
            real,
            image,
            image_check,
            equiv,
            equiv_target,
            sd,
            src,
            img,
            tgt,
            normals: normals_v,
            v_pairs,
            unit,
            m2l_spectra_bytes: m2l_spectra_bytes(),
            near_f32,
        })
    }

    /// Cap the memory of the FFT M2L's source spectra at `bytes` a group (default
    /// [`M2L_SPECTRA_BYTES`]): less memory, more transforms of the sources at group edges.
    /// The result is bitwise the same whatever the cap.
    pub fn set_m2l_spectra_bytes(&mut self, bytes: usize) {
        self.m2l_spectra_bytes = bytes;
    }

    /// The kernel.
    pub fn kind(&self) -> KernelKind {
        self.kind
    }
    /// Whether the wall is on.
    pub fn wall(&self) -> bool {
        self.wall
    }
    /// Number of sources.
    pub fn n_sources(&self) -> usize {
        self.n_src
    }
    /// Number of targets.
    pub fn n_targets(&self) -> usize {
        self.n_tgt
    }
    /// Surface order in use.
    pub fn order(&self) -> usize {
        self.ops.order
    }
    /// The octree.
    pub fn tree(&self) -> &Octree {
        &self.tree
    }
    /// The cost model that chose the tree (`cost_model().cost(&tree().work())` is the
    /// modelled cost of an evaluation).
    pub fn cost_model(&self) -> CostModel {
        CostModel::new(self.kind, &self.ops, self.near_f32)
    }
    /// The M2L method in use: `"fft"`, `"dense"` or `"on-the-fly"`.
    pub fn m2l_method(&self) -> &'static str {
        match self.ops.m2l {
            M2l::Fft(_) => "fft",
            M2l::Dense(_) => "dense",
            M2l::Svd(_) => "svd",
            M2l::OnTheFly => "on-the-fly",
        }
    }

    /// Targets in the original order.
    fn tgt_points(&self) -> Vec<[f64; 3]> {
        let mut v = vec![[0.0; 3]; self.n_tgt];
        for (s, &o) in self.tree.tgt_perm.iter().enumerate() {
            v[o] = [self.tgt[0][s], self.tgt[1][s], self.tgt[2][s]];
        }
        v
    }

    /// Surface points `center + scale * S` as structure of arrays.
    fn surf_at(&self, center: [f64; 3], scale: f64) -> [Vec<f64>; 3] {
        std::array::from_fn(|d| self.unit[d].iter().map(|u| center[d] + scale * u).collect())
    }

    /// Leaf-blocked source data: for a leaf with sorted range `[a, e)`, component `c` of its
    /// `s`-th source is at `sd * a + c * (e - a) + s`.
    fn blocked(
        &self,
        density: &[f64],
        perm: &[usize],
        range: fn(&crate::tree::OctBox) -> (usize, usize),
    ) -> Vec<f64> {
        let dd = self.kind.density_dim();
        let sd = self.sd;
        let mut q = vec![0.0; sd * perm.len()];
        for &b in &self.tree.src_leaves {
            let (a, e) = range(&self.tree.boxes[b as usize]);
            let m = e - a;
            let blk = &mut q[sd * a..sd * e];
            for s in 0..m {
                let o = perm[a + s];
                for c in 0..dd {
                    blk[c * m + s] = density[o * dd + c];
                }
                for c in dd..sd {
                    blk[c * m + s] = self.normals[o][c - dd];
                }
            }
        }
        q
    }

    fn src_block<'a>(
        &self,
        pts: &'a [Vec<f64>; 3],
        q: &'a [f64],
        r: (usize, usize),
    ) -> Sources<'a> {
        Sources {
            x: &pts[0][r.0..r.1],
            y: &pts[1][r.0..r.1],
            z: &pts[2][r.0..r.1],
            q: &q[self.sd * r.0..self.sd * r.1],
        }
    }

    /// Field of all (real and image) sources of leaf `a` at the targets `t`; `check`: `t` is
    /// a check surface (the image part as channels of the equivalent kernel).
    fn leaf_p2p(
        &self,
        a: usize,
        qs: &[f64],
        qi: &[f64],
        t: &Targets<'_>,
        check: bool,
        out: &mut [f64],
    ) {
        // The check surfaces (P2M, P2L) stay f64: only the leaves' near field may be f32.
        let p2p = |k: &dyn Kernel, s: &Sources<'_>, out: &mut [f64]| {
            if self.near_f32 && !check {
                k.p2p_f32(s, t, out)
            } else {
                k.p2p(s, t, out)
            }
        };
        let image = if check {
            &self.image_check
        } else {
            &self.image
        };
        let (real, img) = self.leaf_blocks(a, qs, qi);
        if let Some(s) = real {
            p2p(self.real.as_ref(), &s, out);
        }
        if let (Some(k), Some(s)) = (image, img) {
            p2p(k.as_ref(), &s, out);
        }
    }

    /// The real and the image sources of leaf `a`, each if it has any.
    fn leaf_blocks<'a>(
        &'a self,
        a: usize,
        qs: &'a [f64],
        qi: &'a [f64],
    ) -> (Option<Sources<'a>>, Option<Sources<'a>>) {
        let bx = &self.tree.boxes[a];
        let block = |pts, q, r: (usize, usize)| (r.1 > r.0).then(|| self.src_block(pts, q, r));
        (block(&self.src, qs, bx.src), block(&self.img, qi, bx.img))
    }

    /// Target-side field (traction) of all sources of leaf `a` at the normal targets `t`.
    fn leaf_p2p_n(
        &self,
        ts: &TargetSide,
        a: usize,
        qs: &[f64],
        qi: &[f64],
        t: &NormalTargets<'_>,
        out: &mut [f64],
    ) {
        let p2p = |k: &dyn TargetKernel, s: &Sources<'_>, out: &mut [f64]| {
            if self.near_f32 {
                k.p2p_f32(s, t, out)
            } else {
                k.p2p(s, t, out)
            }
        };
        let (real, img) = self.leaf_blocks(a, qs, qi);
        if let Some(s) = real {
            p2p(ts.real.as_ref(), &s, out);
        }
        if let (Some(k), Some(s)) = (&ts.image, img) {
            p2p(k.as_ref(), &s, out);
        }
    }

    /// Normalised check potential `w^(1 + shift_i) u_i` of a box of half-width `w`.
    fn normalise_check(&self, u: &mut [f64], w: f64) {
        let n = self.ops.n();
        for (i, &sh) in self.ops.target_shifts.iter().enumerate() {
            let f = w.powi(1 + sh);
            u[i * n..(i + 1) * n].iter_mut().for_each(|v| *v *= f);
        }
    }

    /// Physical equivalent density from the normalised one of a box of half-width `w`.
    fn physical(&self, col: &[f64], w: f64) -> Vec<f64> {
        let n = self.ops.n();
        let mut d = col.to_vec();
        for (c, &deg) in self.ops.degrees.iter().enumerate() {
            let f = w.powi(-(deg + 1));
            if f != 1.0 {
                d[c * n..(c + 1) * n].iter_mut().for_each(|v| *v *= f);
            }
        }
        d
    }

    /// Whether the X list of box `b` is summed directly at its targets instead of through its
    /// local expansion (P2L): when `b` is a leaf with fewer targets than a check surface has
    /// points, the sources' pairs with its targets are fewer than with its check surface. The
    /// dual of [`Fmm::w_direct`].
    /// Measured 2026-12-17 on 1e6 sphere-surface points, 6 digits: P2L 4.1 s of an 18.7 s
    /// evaluation before.
    fn x_direct(&self, b: usize) -> bool {
        let bx = &self.tree.boxes[b];
        bx.is_leaf() && bx.tgt.1 - bx.tgt.0 < self.ops.n()
    }

    /// Whether box `a` of a W list is summed directly at the targets instead of through its
    /// multipole (M2P): when it is a leaf with at most as many sources (real and image) as its
    /// equivalent surface has points.
    fn w_direct(&self, a: usize) -> bool {
        let ab = &self.tree.boxes[a];
        let ns = (ab.src.1 - ab.src.0) + (ab.img.1 - ab.img.0);
        ab.is_leaf() && ns <= self.ops.n()
    }

    /// FFT M2L by parent pairs: the V list of a box pairs it with children of its parent's
    /// neighbours, so grouping a level's interactions by the parents' offset (26 of them)
    /// and then by target, one offset's kernel spectra (at most 64 child offsets) stay in
    /// cache over all its parent pairs, and each target's accumulators stay in registers over
    /// its sources from one neighbour parent ([`crate::fft::FftM2l::accumulate_runs`]). The
    /// products run per block of [`crate::fft::RUN_BLOCK`] frequencies, in parallel over
    /// blocks; each target's sum runs in the same order (parent offset, then source octant)
    /// whatever the threads and the groups (below).
    ///
    /// Groups of consecutive target parents bound the memory: the sources' spectra and the
    /// targets' accumulators of a group take at most `m2l_spectra_bytes` together.
    fn m2l_fft(&self, fft: &crate::fft::FftM2l, mult: &Mat<f64>, uchk: &mut Mat<f64>) {
        use crate::fft::RUN_BLOCK as B;
        /// Sources transformed at a time before their spectra are written by block.
        const SPECTRA_BATCH: usize = 64;
        let tree = &self.tree;
        let nb = tree.boxes.len();
        let n = self.ops.n();
        let (nf, sd, td) = (fft.nf, fft.sd, fft.td);
        debug_assert_eq!(nf % B, 0);
        let nblk = nf / B;
        // Bytes of a group: its sources' spectra and its targets' accumulators.
        let bytes = |ns: usize, nt: usize| 16 * nf * (ns * sd + nt * td);
        let mut slot = vec![usize::MAX; nb];
        for l in 0..tree.levels() {
            let (b0, b1) = (tree.level_start[l], tree.level_start[l + 1]);
            let tgts: Vec<usize> = (b0..b1).filter(|&b| !tree.v[b].is_empty()).collect();
            let mut g0 = 0;
            while g0 < tgts.len() {
                // Whole sibling sets until a budget is passed (at least one set).
                let mut srcs = Vec::new();
                let mut g1 = g0;
                while g1 < tgts.len() {
                    let parent = tree.boxes[tgts[g1]].parent;
                    let mut e = g1;
                    while e < tgts.len() && tree.boxes[tgts[e]].parent == parent {
                        e += 1;
                    }
                    let before = srcs.len();
                    for &b in &tgts[g1..e] {
                        for &(a, _) in &tree.v[b] {
                            if slot[a as usize] == usize::MAX {
                                slot[a as usize] = 0;
                                srcs.push(a as usize);
                            }
                        }
                    }
                    if g1 > g0 && bytes(srcs.len(), e - g0) > self.m2l_spectra_bytes {
                        for &a in &srcs[before..] {
                            slot[a] = usize::MAX;
                        }
                        srcs.truncate(before);
                        break;
                    }
                    g1 = e;
                }
                srcs.sort_unstable();
                for (i, &a) in srcs.iter().enumerate() {
                    slot[a] = i;
                }
                // The sources' spectra by block: `[blk][slot][c][re, im][B]`, transformed a
                // batch at a time.
                let srow = fft.source_row();
                let sstride = srcs.len() * srow;
                let mut spec = vec![0.0; nblk * sstride];
                for (bi, batch) in srcs.chunks(SPECTRA_BATCH).enumerate() {
                    let sp: Vec<(Vec<f64>, Vec<f64>)> = batch
                        .par_iter()
                        .map(|&a| fft.density_spectrum(mult.col_as_slice(a)))
                        .collect();
                    spec.par_chunks_mut(sstride)
                        .enumerate()
                        .for_each(|(blk, out)| {
                            fft.write_source_rows(&sp, blk, &mut out[bi * SPECTRA_BATCH * srow..]);
                        });
                }
                let group = &tgts[g0..g1];
                // (parent offset, target, source octant, offset, source slot), sorted.
                let mut items: Vec<(u8, u32, u8, u16, u32)> = Vec::new();
                for (j, &b) in group.iter().enumerate() {
                    let pb = tree.boxes[tree.boxes[b].parent as usize].anchor;
                    for &(a, k) in &tree.v[b] {
                        let ba = &tree.boxes[a as usize];
                        let pa = tree.boxes[ba.parent as usize].anchor;
                        // In -1..=1 (V lists pair children of neighbour parents); the key
                        // only orders the sums.
                        let d = |x: usize| (pa[x] as i64 - pb[x] as i64 + 1).clamp(0, 2) as u8;
                        let po = (d(0) * 3 + d(1)) * 3 + d(2);
                        items.push((po, j as u32, ba.octant() as u8, k, slot[a as usize] as u32));
                    }
                }
                items.sort_unstable();
                let pairs: Vec<(u16, u32)> = items.iter().map(|it| (it.3, it.4)).collect();
                let mut runs: Vec<(usize, usize, usize)> = Vec::new();
                let mut r0 = 0;
                for r in 1..=items.len() {
                    if r == items.len() || (items[r].0, items[r].1) != (items[r0].0, items[r0].1) {
                        runs.push((items[r0].1 as usize, r0, r));
                        r0 = r;
                    }
                }
                let per = group.len() * td * B;
                let mut acc_r = vec![0.0; nblk * per];
                let mut acc_i = vec![0.0; nblk * per];
                let zero: Vec<u8> = srcs
                    .iter()
                    .map(|&a| fft.zero_components(mult.col_as_slice(a)))
                    .collect();
                fft.accumulate_runs(&runs, &pairs, Some(&zero), &spec, &mut acc_r, &mut acc_i);
                drop(spec);
                let cols: Vec<Vec<f64>> = (0..group.len())
                    .into_par_iter()
                    .map(|j| {
                        let (mut re, mut im) = (vec![0.0; nf], vec![0.0; nf]);
                        let mut u = vec![0.0; td * n];
                        for i in 0..td {
                            fft.gather_target(&acc_r, per, j, i, &mut re);
                            fft.gather_target(&acc_i, per, j, i, &mut im);
                            // Nothing reached this component (a channel of a box whose V
                            // list has no image box).
                            if re.iter().chain(&im).all(|&v| v == 0.0) {
                                continue;
                            }
                            fft.inverse_surface(&re, &im, &mut u[i * n..(i + 1) * n]);
                        }
                        u
                    })
                    .collect();
                for (&b, col) in group.iter().zip(&cols) {
                    add_col(uchk, b, col);
                }
                for &a in &srcs {
                    slot[a] = usize::MAX;
                }
                g0 = g1;
            }
        }
    }

    /// M2L by the compressed matrices ([`ops::SvdM2l`]): per block, the source boxes'
    /// `V^T d~`, per offset one product `C_k X` over a chunk of its pairs (in parallel, each
    /// sequential), summed into the targets in the pairs' order (bitwise the same on any
    /// number of threads), then `u~ += U y`.
    fn m2l_svd(&self, c: &ops::SvdM2l, mult: &Mat<f64>, uchk: &mut Mat<f64>) {
        /// Pairs per product, and per pass (the products' results are held for a pass).
        const CHUNK: usize = 512;
        const PASS: usize = 1 << 16;
        let nb = mult.ncols();
        for blk in &c.blocks {
            let m = mult.as_ref().subrows(blk.cols.start, blk.cols.len());
            // A source whose densities of this block are all zero (a box above the wall in a
            // harmonic channel: only image sources carry the channels) adds nothing: its pairs
            // are left out (the same bits: they would add exact zeros).
            let live: Vec<bool> = (0..nb)
                .map(|a| (0..m.nrows()).any(|r| m[(r, a)] != 0.0))
                .collect();
            let kept: Vec<OffsetPairs<'_>> = self
                .v_pairs
                .iter()
                .map(|(k, pairs)| {
                    let p = if pairs.iter().all(|p| live[p.0 as usize]) {
                        Cow::Borrowed(&pairs[..])
                    } else {
                        pairs
                            .iter()
                            .filter(|p| live[p.0 as usize])
                            .copied()
                            .collect()
                    };
                    (*k as usize, p)
                })
                .filter(|(_, p)| !p.is_empty())
                .collect();
            let items: Vec<(usize, &[(u32, u32)])> = kept
                .iter()
                .flat_map(|(k, pairs)| pairs.chunks(CHUNK).map(move |p| (*k, p)))
                .collect();
            let x = mul_fixed(&blk.vt, m);
            let mut y = Mat::<f64>::zeros(blk.u.ncols(), nb);
            let mut i = 0;
            while i < items.len() {
                let mut j = i;
                let mut count = 0;
                while j < items.len() && (j == i || count + items[j].1.len() <= PASS) {
                    count += items[j].1.len();
                    j += 1;
                }
                let parts: Vec<Mat<f64>> = items[i..j]
                    .par_iter()
                    .map(|&(k, pairs)| {
                        let ck = blk.c[k].as_ref().expect("M2L matrix for a far offset");
                        let xs = gather(&x, pairs.iter().map(|p| p.0 as usize));
                        ops::mul(ck.as_ref(), xs.as_ref(), Par::Seq)
                    })
                    .collect();
                for (&(_, pairs), part) in items[i..j].iter().zip(&parts) {
                    for (col, &(_, t)) in pairs.iter().enumerate() {
                        add_col(&mut y, t as usize, part.col_as_slice(col));
                    }
                }
                i = j;
            }
            let u = mul_fixed(&blk.u, y.as_ref());
            let mut dst = uchk.as_mut().subrows_mut(blk.rows.start, blk.rows.len());
            dst += &u;
        }
    }

    /// Evaluate the potential of `density` (`n_sources x density_dim`, row-major) at the
    /// targets; returns `n_targets x target_dim`, row-major.
    ///
    /// # Panics
    /// If `density.len() != n_sources * density_dim`.
    pub fn evaluate(&self, density: &[f64]) -> Vec<f64> {
        let _span = tracing::info_span!("fmm_evaluate", kernel = self.kind.name()).entered();
        let dd = self.kind.density_dim();
        assert_eq!(
            density.len(),
            self.n_src * dd,
            "density length must be n_sources * {dd}"
        );
        let tree = &self.tree;
        let ops = &*self.ops;
        let nb = tree.boxes.len();
        let (me, mc) = (ops.me(), ops.mc());
        let qs = self.blocked(density, &tree.src_perm, |b| b.src);
        let qi = if self.wall {
            self.blocked(density, &tree.img_perm, |b| b.img)
        } else {
            Vec::new()
        };

        // Upward pass.
        let mut mult = Mat::<f64>::zeros(me, nb);
        {
            let _s = tracing::info_span!("upward").entered();
            let _t = PhaseTimer::new("upward");
            let leaves = &tree.src_leaves;
            let checks: Vec<Vec<f64>> = leaves
                .par_iter()
                .map(|&b| {
                    let bx = &tree.boxes[b as usize];
                    let cp = self.surf_at(bx.center, R_OUTER * bx.half);
                    let t = Targets {
                        x: &cp[0],
                        y: &cp[1],
                        z: &cp[2],
                    };
                    let mut u = vec![0.0; mc];
                    self.leaf_p2p(b as usize, &qs, &qi, &t, true, &mut u);
                    // The w of d~ = w UC2UE u (w^2 for a pressure component).
                    self.normalise_check(&mut u, bx.half);
                    u
                })
                .collect();
            let mut chk = Mat::<f64>::zeros(mc, leaves.len());
            for (j, c) in checks.iter().enumerate() {
                chk.col_as_slice_mut(j).copy_from_slice(c);
            }
            let eq = to_densities(&ops.uc2ue, mul_op(&ops.uc2ue.w, &chk));
            scatter(&mut mult, leaves.iter().map(|&b| b as usize), &eq);
            for l in (0..tree.levels().saturating_sub(1)).rev() {
                let (c0, c1) = (tree.level_start[l + 1], tree.level_start[l + 2]);
                // The parents (level l) in rank space, one column each, then their densities.
                let p0 = tree.level_start[l];
                let pairs: [Vec<(usize, usize)>; 8] = std::array::from_fn(|o| {
                    (c0..c1)
                        .filter(|&c| {
                            let bx = &tree.boxes[c];
                            bx.has_sources() && bx.octant() == o
                        })
                        .map(|c| (c, tree.boxes[c].parent as usize - p0))
                        .collect()
                });
                let mut y = Mat::<f64>::zeros(ops.uc2ue.rank(), c0 - p0);
                let products = level_products(&mult, ops, true, &pairs);
                add_products(&mut y, &pairs, products);
                let mut parents: Vec<usize> = pairs.iter().flatten().map(|q| q.1).collect();
                parents.sort_unstable();
                parents.dedup();
                let eq = to_densities(&ops.uc2ue, gather(&y, parents.iter().copied()));
                scatter(&mut mult, parents.iter().map(|&p| p + p0), &eq);
            }
        }

        // M2L and P2L into the downward check potentials u~ (normalised: w * u), then the
        // downward equivalent densities d~ = DC2DE u~.
        let mut uchk = Mat::<f64>::zeros(mc, nb);
        {
            let _s = tracing::info_span!("m2l").entered();
            let _t = PhaseTimer::new("m2l");
            match &ops.m2l {
                M2l::Fft(fft) => self.m2l_fft(fft, &mult, &mut uchk),
                M2l::Svd(c) => self.m2l_svd(c, &mult, &mut uchk),
                M2l::Dense(mats) => {
                    for (k, pairs) in &self.v_pairs {
                        let m = mats[*k as usize]
                            .as_ref()
                            .expect("M2L matrix for a far offset");
                        for chunk in pairs.chunks(2048) {
                            let x = gather(&mult, chunk.iter().map(|p| p.0 as usize));
                            let y = mul_fixed(m, x.as_ref());
                            for (j, &(_, t)) in chunk.iter().enumerate() {
                                add_col(&mut uchk, t as usize, y.col_as_slice(j));
                            }
                        }
                    }
                }
                M2l::OnTheFly => {
                    let chk = ops::m2l_check_points(&ops.surf);
                    let t = Targets {
                        x: &chk[0],
                        y: &chk[1],
                        z: &chk[2],
                    };
                    let cols: Vec<(usize, Vec<f64>)> = (0..nb)
                        .into_par_iter()
                        .filter(|&b| !tree.v[b].is_empty())
                        .map(|b| {
                            let mut u = vec![0.0; mc];
                            for &(a, k) in &tree.v[b] {
                                let sp = ops::m2l_source_points(
                                    &ops.surf,
                                    crate::tree::offset_from_index(k),
                                );
                                let s = Sources {
                                    x: &sp[0],
                                    y: &sp[1],
                                    z: &sp[2],
                                    q: mult.col_as_slice(a as usize),
                                };
                                self.equiv.p2p(&s, &t, &mut u);
                            }
                            (b, u)
                        })
                        .collect();
                    for (b, u) in cols {
                        add_col(&mut uchk, b, &u);
                    }
                }
            }
        }
        {
            let _s = tracing::info_span!("p2l").entered();
            let _t = PhaseTimer::new("p2l");
            let xb: Vec<usize> = (0..nb)
                .filter(|&b| !tree.x[b].is_empty() && !self.x_direct(b))
                .collect();
            let checks: Vec<Vec<f64>> = xb
                .par_iter()
                .map(|&b| {
                    let bx = &tree.boxes[b];
                    let cp = self.surf_at(bx.center, R_INNER * bx.half);
                    let t = Targets {
                        x: &cp[0],
                        y: &cp[1],
                        z: &cp[2],
                    };
                    let mut u = vec![0.0; mc];
                    for &a in &tree.x[b] {
                        self.leaf_p2p(a as usize, &qs, &qi, &t, true, &mut u);
                    }
                    self.normalise_check(&mut u, bx.half);
                    u
                })
                .collect();
            for (j, &b) in xb.iter().enumerate() {
                add_col(&mut uchk, b, &checks[j]);
            }
        }

        // Downward pass, level by level: the parents' L2L into the rank-space check values,
        // then the level's equivalent densities (formed: the rank space is the densities').
        let mut dens = ops.dc2de.v.as_ref().map(|_| Mat::<f64>::zeros(me, nb));
        let y = {
            let _s = tracing::info_span!("downward").entered();
            let _t = PhaseTimer::new("downward");
            // Only boxes that hold targets need a local expansion (a wall plan's image boxes,
            // half of its boxes, hold none), and only those with a V or X list have check values
            // yet; the others get theirs by L2L below.
            let mut y = Mat::<f64>::zeros(ops.dc2de.rank(), nb);
            let fed: Vec<usize> = (0..nb)
                .filter(|&b| {
                    tree.boxes[b].has_targets() && !(tree.v[b].is_empty() && tree.x[b].is_empty())
                })
                .collect();
            let w = mul_op(&ops.dc2de.w, &gather(&uchk, fed.iter().copied()));
            scatter(&mut y, fed.iter().copied(), &w);
            drop(uchk);
            for l in 0..tree.levels() {
                let (c0, c1) = (tree.level_start[l], tree.level_start[l + 1]);
                if l > 0 {
                    let pairs = std::array::from_fn(|o| {
                        (c0..c1)
                            .filter(|&c| {
                                let bx = &tree.boxes[c];
                                bx.has_targets() && bx.octant() == o
                            })
                            .map(|c| (tree.boxes[c].parent as usize, c))
                            .collect()
                    });
                    let products = level_products(dens.as_ref().unwrap_or(&y), ops, false, &pairs);
                    add_products(&mut y, &pairs, products);
                }
                if let (Some(v), Some(d)) = (&ops.dc2de.v, &mut dens) {
                    let with_targets = || (c0..c1).filter(|&b| tree.boxes[b].has_targets());
                    let x = mul_op(v, &gather(&y, with_targets()));
                    scatter(d, with_targets(), &x);
                }
            }
            y
        };
        let loc = dens.unwrap_or(y);

        // Leaves: L2P + M2P (W) + P2P (U).
        let td = self.kind.target_dim();
        let blocks: Vec<Vec<f64>> = {
            let _s = tracing::info_span!("leaves_p2p").entered();
            let _t = PhaseTimer::new("leaves_p2p");
            tree.tgt_leaves
                .par_iter()
                .map(|&b| {
                    let bx = &tree.boxes[b as usize];
                    let r = bx.tgt;
                    let t = Targets {
                        x: &self.tgt[0][r.0..r.1],
                        y: &self.tgt[1][r.0..r.1],
                        z: &self.tgt[2][r.0..r.1],
                    };
                    let mut out = vec![0.0; td * (r.1 - r.0)];
                    // Target-side evaluation: velocity kernels, or with target normals their
                    // traction.
                    let nt = self.traction.as_ref().map(|ts| {
                        (
                            ts,
                            NormalTargets {
                                t,
                                nx: &ts.normals[0][r.0..r.1],
                                ny: &ts.normals[1][r.0..r.1],
                                nz: &ts.normals[2][r.0..r.1],
                            },
                        )
                    });
                    let equiv_at = |s: &Sources<'_>, out: &mut [f64]| match &nt {
                        Some((ts, n)) => ts.equiv.p2p(s, n, out),
                        None => self
                            .equiv_target
                            .as_ref()
                            .unwrap_or(&self.equiv)
                            .p2p(s, &t, out),
                    };
                    let leaf_at = |a: usize, out: &mut [f64]| match &nt {
                        Some((ts, n)) => self.leaf_p2p_n(ts, a, &qs, &qi, n, out),
                        None => self.leaf_p2p(a, &qs, &qi, &t, false, out),
                    };
                    if bx.level >= 2 {
                        let d = self.physical(loc.col_as_slice(b as usize), bx.half);
                        let ep = self.surf_at(bx.center, R_OUTER * bx.half);
                        let s = Sources {
                            x: &ep[0],
                            y: &ep[1],
                            z: &ep[2],
                            q: &d,
                        };
                        equiv_at(&s, &mut out);
                    }
                    for &a in &tree.w[b as usize] {
                        let ab = &tree.boxes[a as usize];
                        if self.w_direct(a as usize) {
                            leaf_at(a as usize, &mut out);
                        } else {
                            let d = self.physical(mult.col_as_slice(a as usize), ab.half);
                            let ep = self.surf_at(ab.center, R_INNER * ab.half);
                            let s = Sources {
                                x: &ep[0],
                                y: &ep[1],
                                z: &ep[2],
                                q: &d,
                            };
                            equiv_at(&s, &mut out);
                        }
                    }
                    if self.x_direct(b as usize) {
                        for &a in &tree.x[b as usize] {
                            leaf_at(a as usize, &mut out);
                        }
                    }
                    for &a in &tree.u[b as usize] {
                        leaf_at(a as usize, &mut out);
                    }
                    out
                })
                .collect()
        };
        let mut result = vec![0.0; self.n_tgt * td];
        for (&b, blk) in tree.tgt_leaves.iter().zip(&blocks) {
            let r = tree.boxes[b as usize].tgt;
            let m = r.1 - r.0;
            for s in 0..m {
                let o = tree.tgt_perm[r.0 + s];
                for i in 0..td {
                    result[o * td + i] = blk[i * m + s];
                }
            }
        }
        if let Some(ts) = &self.traction {
            if let Some(k) = &ts.image {
                remove_self_images_n(
                    k.as_ref(),
                    &self.coincident,
                    &self.tgt_points(),
                    &ts.orig,
                    density,
                    &mut result,
                );
            }
        } else if let Some(k) = &self.image {
            remove_self_images(
                k.as_ref(),
                &self.coincident,
                &self.tgt_points(),
                density,
                dd,
                &self.normals,
                &mut result,
            );
        }
        result
    }
}

/// Pairs `(target, source)` with identical coordinates (`targets = None`: every source), by
/// target and then source index. The sources sorted by their coordinates' bits, each target
/// looked up by bisection (a hash map of per-point lists took 10 ms at 19200 points, on every
/// wall FMM setup).
pub(crate) fn coincident_pairs(
    sources: &[[f64; 3]],
    targets: Option<&[[f64; 3]]>,
) -> Vec<(usize, usize)> {
    match targets {
        None => (0..sources.len()).map(|i| (i, i)).collect(),
        Some(t) => {
            let key = |p: &[f64; 3]| [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()];
            let mut sorted: Vec<([u64; 3], usize)> = sources
                .iter()
                .enumerate()
                .map(|(i, p)| (key(p), i))
                .collect();
            sorted.par_sort_unstable();
            let found: Vec<Vec<(usize, usize)>> = t
                .par_iter()
                .enumerate()
                .map(|(i, p)| {
                    let k = key(p);
                    let lo = sorted.partition_point(|e| e.0 < k);
                    sorted[lo..]
                        .iter()
                        .take_while(|e| e.0 == k)
                        .map(|e| (i, e.1))
                        .collect()
                })
                .collect();
            found.concat()
        }
    }
}

/// Subtract the image term of each coincident (target, source) pair.
pub(crate) fn remove_self_images(
    k: &dyn Kernel,
    pairs: &[(usize, usize)],
    targets: &[[f64; 3]],
    density: &[f64],
    dd: usize,
    normals: &[[f64; 3]],
    out: &mut [f64],
) {
    let sd = k.source_dim();
    subtract_self_images(pairs, k.target_dim(), out, |u, t, s| {
        let p = targets[t];
        let mut q = [0.0; 16];
        q[..dd].copy_from_slice(&density[s * dd..(s + 1) * dd]);
        if sd > dd {
            q[dd..sd].copy_from_slice(&normals[s][..(sd - dd)]);
        }
        let src = Sources {
            x: &[p[0]],
            y: &[p[1]],
            z: &[-p[2]],
            q: &q[..sd],
        };
        let tg = Targets {
            x: &[p[0]],
            y: &[p[1]],
            z: &[p[2]],
        };
        k.p2p(&src, &tg, u);
    });
}

/// Subtract the image term of each coincident (target, source) pair, target-side kernel
/// (density `f` only, the normal at the target).
pub(crate) fn remove_self_images_n(
    k: &dyn TargetKernel,
    pairs: &[(usize, usize)],
    targets: &[[f64; 3]],
    target_normals: &[[f64; 3]],
    density: &[f64],
    out: &mut [f64],
) {
    let sd = k.source_dim();
    subtract_self_images(pairs, k.target_dim(), out, |u, t, s| {
        let p = targets[t];
        let n = target_normals[t];
        let src = Sources {
            x: &[p[0]],
            y: &[p[1]],
            z: &[-p[2]],
            q: &density[s * sd..(s + 1) * sd],
        };
        let tg = NormalTargets {
            t: Targets {
                x: &[p[0]],
                y: &[p[1]],
                z: &[p[2]],
            },
            nx: &[n[0]],
            ny: &[n[1]],
            nz: &[n[2]],
        };
        k.p2p(&src, &tg, u);
    });
}

/// `out[t] -= term(t, s)` for each pair: the terms (`td` values, `term` accumulates into a
/// zeroed slice) evaluated in parallel, subtracted in the pairs' order (the same bits on any
/// number of threads).
fn subtract_self_images(
    pairs: &[(usize, usize)],
    td: usize,
    out: &mut [f64],
    term: impl Fn(&mut [f64], usize, usize) + Sync,
) {
    let mut terms = vec![0.0; pairs.len() * td];
    terms
        .par_chunks_mut(td)
        .zip(pairs.par_iter())
        .for_each(|(u, &(t, s))| term(u, t, s));
    for (u, &(t, _)) in terms.chunks(td).zip(pairs) {
        for i in 0..td {
            out[t * td + i] -= u[i];
        }
    }
}

/// Wall-clock phase timing printed to stderr when `LEUKO_FMM_TIMING` is set (the tracing
/// spans carry the same names for a subscriber).
struct PhaseTimer(&'static str, std::time::Instant, bool);
impl PhaseTimer {
    fn new(name: &'static str) -> Self {
        PhaseTimer(
            name,
            std::time::Instant::now(),
            std::env::var_os("LEUKO_FMM_TIMING").is_some(),
        )
    }
}
impl Drop for PhaseTimer {
    fn drop(&mut self) {
        if self.2 {
            eprintln!(
                "fmm phase {}: {:.3} s",
                self.0,
                self.1.elapsed().as_secs_f64()
            );
        }
    }
}

/// `op * b` block by block ([`ops::BlockOp`]).
fn mul_op(op: &ops::BlockOp, b: &Mat<f64>) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(op.nrows, b.ncols());
    mul_op_into(out.as_mut(), op, b.as_ref());
    out
}

/// `out = op * b` block by block, each block's product written in place ([`mul_fixed_into`]);
/// rows no block covers are left as they are.
fn mul_op_into(mut out: faer::MatMut<'_, f64>, op: &ops::BlockOp, b: faer::MatRef<'_, f64>) {
    for (r0, c0, a) in &op.parts {
        let rows = out.as_mut().subrows_mut(*r0, a.nrows());
        mul_fixed_into(rows, a, b.subrows(*c0, a.ncols()));
    }
}

/// Equivalent densities from rank-space values `y`: `V y`, or `y` itself when the inverse is
/// formed ([`ops::Factored`]).
fn to_densities(f: &ops::Factored, y: Mat<f64>) -> Mat<f64> {
    match &f.v {
        Some(v) => mul_op(v, &y),
        None => y,
    }
}

/// `a * b`, [`mul_fixed_into`] a new matrix.
fn mul_fixed(a: &Mat<f64>, b: faer::MatRef<'_, f64>) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(a.nrows(), b.ncols());
    mul_fixed_into(out.as_mut(), a, b);
    out
}

/// `out = a * b` in parallel over fixed chunks of 32 columns of `b`, each product sequential:
/// the result does not depend on the number of threads (bitwise). Written in place: the
/// chunks gathered and copied doubled the downward pass's largest matrices for a moment (the
/// peak of a 1e6-point wall evaluation).
fn mul_fixed_into(out: faer::MatMut<'_, f64>, a: &Mat<f64>, b: faer::MatRef<'_, f64>) {
    const CH: usize = 32;
    out.par_col_chunks_mut(CH)
        .zip(b.par_col_chunks(CH))
        .for_each(|(o, bc)| {
            faer::linalg::matmul::matmul(o, faer::Accum::Replace, a.as_ref(), bc, 1.0, Par::Seq)
        });
}

/// The products of one level's translations (`up`: M2M, else L2L) with `src[from]`, per
/// octant, to be added by [`add_products`]: `ops.m2m[o]`, or octant 0's reflected ([`ops::Reflections::to_octant0`],
/// [`ops::Factored::from_octant0`]). The eight octants' products run in parallel (one level's
/// are small: one after another they kept one thread busy, a third of the upward pass at 200
/// cells).
fn level_products(
    src: &Mat<f64>,
    ops: &Operators,
    up: bool,
    pairs: &[Vec<(usize, usize)>; 8],
) -> Vec<Option<Mat<f64>>> {
    let (t, f) = if up {
        (&ops.m2m, &ops.uc2ue)
    } else {
        (&ops.l2l, &ops.dc2de)
    };
    pairs
        .par_iter()
        .enumerate()
        .map(|(o, p)| {
            (!p.is_empty()).then(|| {
                let x = gather(src, p.iter().map(|q| q.0));
                match &ops.refl {
                    Some(r) if o > 0 => f.from_octant0(r, o, mul_op(&t[0], &r.to_octant0(o, &x))),
                    _ => mul_op(&t[o], &x),
                }
            })
        })
        .collect()
}

/// `dst[to] += products`, in octant and pair order (as one after another: the same bits).
fn add_products(
    dst: &mut Mat<f64>,
    pairs: &[Vec<(usize, usize)>; 8],
    products: Vec<Option<Mat<f64>>>,
) {
    for (p, y) in pairs.iter().zip(&products) {
        if let Some(y) = y {
            for (j, &(_, to)) in p.iter().enumerate() {
                add_col(dst, to, y.col_as_slice(j));
            }
        }
    }
}

fn gather(m: &Mat<f64>, cols: impl Iterator<Item = usize>) -> Mat<f64> {
    let cols: Vec<usize> = cols.collect();
    let mut x = Mat::<f64>::zeros(m.nrows(), cols.len());
    for (j, &c) in cols.iter().enumerate() {
        x.col_as_slice_mut(j).copy_from_slice(m.col_as_slice(c));
    }
    x
}

/// `m[:, cols[j]] = x[:, j]`.
fn scatter(m: &mut Mat<f64>, cols: impl Iterator<Item = usize>, x: &Mat<f64>) {
    for (j, c) in cols.enumerate() {
        m.col_as_slice_mut(c).copy_from_slice(x.col_as_slice(j));
    }
}

fn add_col(m: &mut Mat<f64>, c: usize, v: &[f64]) {
    m.col_as_slice_mut(c)
        .iter_mut()
        .zip(v)
        .for_each(|(a, b)| *a += b);
}
