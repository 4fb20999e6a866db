//! The boundary integral operators of many cells with the far field by the FMM (`leuko-fmm`)
//! and the near field by accurate quadrature as a sparse correction: the same operators as
//! [`crate::mobility::assemble_double_layer`] (`1/2 - K`, sign `s = -1`) and
//! [`crate::traction::assemble_adjoint`] (`1/2 + K'`, `s = +1`), without their `O(N^2)` storage:
//!
//! ```text
//! y = s K_pt x  +  sum_cells B_c x_c  +  s sum_{near (t, e)} (A_te - P_te) x_e
//! ```
//!
//! - `K_pt x`: every element's quadrature points as FMM sources of strength `x_e w` (stresslets
//!   with the point's normal for `K`; Stokeslets seen through the target's normal for `K'`;
//!   wall images included), evaluated at all collocation points. A target that coincides with a
//!   source point (the centre point of its own element) skips that pair, as the FMM does.
//! - `B_c`: each cell's own block, dense: the exact free-space self-interaction (singularity
//!   subtraction or singular quadrature, adaptive near-singular quadrature) minus the free
//!   point-rule part `s P_cc` that the FMM added. Its size is `(18 L^2)^2` doubles per cell
//!   (0.66 MB at level 4). The cell's own wall image is regular on the cell, so it is left to
//!   the FMM like any other source: the block does not depend on the height, and costs no Blake
//!   evaluations (they were three quarters of its cost). Both layers' blocks of a geometry come
//!   from one quadrature pass ([`OwnBlocks`]), and a cell whose shape has hardly changed since
//!   (or that has the shape of another cell) reuses earlier blocks, turned into its frame.
//! - `A_te - P_te`: elements of other cells within `ratio` element radii of a target (or of its
//!   wall image), and elements of the target's own cell within `ratio` element radii of its
//!   wall image, where the point rule is not accurate: adaptive quadrature minus point rule
//!   (of the image part alone for the own cell). `A` uses the dense operator's refinement rule
//!   (`near`), so the two operators agree on these pairs.
//!
//! Everything but the FMM evaluation is assembled once per geometry and reused for every
//! GMRES iteration; so is the FMM plan (tree, lists, operators). Products may ask for fewer
//! FMM digits ([`LinearOperator::apply_within`], inexact GMRES).

use super::quadrature::{integrate_element_with, is_regular};
use super::{
    integrate_element_cached, integrate_singular, DenseOperator, LinearOperator, NearSingular,
    Pieces, Surface,
};
use crate::geometry::vec3::{dist, mirror, norm, sub, V3};
use crate::geometry::Mesh;
use crate::green::{
    adjoint_double_layer, adjoint_double_layer_image, double_layer, double_layer_image,
    free_layers, Domain,
};
use crate::mobility::assemble_double_layer;
use crate::traction::{assemble_adjoint, SINGULAR_POINTS};
use leuko_fmm::{CheckedFmm, FmmOptions, KernelKind};
use rayon::prelude::*;

/// Which points of an element are FMM sources.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FarPoints {
    /// The element's 3x3 Gauss points (the regular rule).
    Gauss,
    /// One point per element (its centre, area-weighted): 9x fewer sources, so a larger
    /// near-correction radius is needed for the same accuracy.
    Centre,
}

/// Settings of the FMM operator.
#[derive(Clone, Copy, Debug)]
pub struct FarFieldOptions {
    /// FMM digits (relative accuracy `10^-digits`).
    pub digits: u32,
    pub points: FarPoints,
    /// Elements of other cells closer than this many element radii get the accurate integral.
    /// The Gauss rule needs the quadrature's own `ratio` (3), the centre rule more.
    pub correction_ratio: f64,
    /// A cell's own blocks are reused, turned, while its shape in its body frame changes by at
    /// most this at the element scale ([`OwnBlocks::reusing`]); 0: computed for every geometry.
    pub own_reuse: f64,
}

/// The FMM digits the centre-point rule can use. Beyond the correction radius the one-point
/// rule is itself about 1e-3 from the integral (1.1e-3 / 1.3e-3 on the double-layer product
/// of 8 cells, `tests/many_cells.rs`), so a closer approximation of the point sum buys
/// nothing. Measured on the bench's 200-cell 6.7% suspension (one Heun step, GMRES 1e-7):
/// 3 digits move the cells' disturbance velocities by 2.5e-4 (relative L2, against 7
/// digits), 4 digits by 4.5e-5, where centre points are 9.8e-3 from Gauss points and a
/// 1e-4 solve is 8.8e-4 from a 1e-7 one; a step took 2.5 s against 3.4 s. With the
/// compressed M2L of orders <= 5 (`leuko_fmm::ops::SvdM2l`) 3 digits move them by 4.0e-4.
pub const CENTRE_RULE_DIGITS: u32 = 3;

impl FarFieldOptions {
    /// Digits matched to a GMRES tolerance, `ceil(-log10 tol)`: no more than the solve can
    /// use, nor (centre points) than the point rule can ([`CENTRE_RULE_DIGITS`]).
    pub fn for_tolerance(tol: f64, points: FarPoints, near: NearSingular) -> FarFieldOptions {
        let digits = ((-tol.log10()).ceil() as u32).clamp(2, 10);
        FarFieldOptions {
            digits: match points {
                FarPoints::Gauss => digits,
                FarPoints::Centre => digits.min(CENTRE_RULE_DIGITS),
            },
            points,
            correction_ratio: match points {
                FarPoints::Gauss => near.ratio,
                FarPoints::Centre => 3.0 * near.ratio,
            },
            own_reuse: own_reuse_for(tol),
        }
    }
}

/// The default [`FarFieldOptions::own_reuse`] for a GMRES tolerance: a reused block is then
/// within the tolerance of the exact one, relative to its largest entry
/// ([`OWN_BLOCK_SENSITIVITY`]), which the solve cannot tell apart. Measured on
/// `cases/suspension_200.toml` (10 steps): velocities within 1.8e-7 and angular velocities
/// within 3.2e-6 of the run without reuse (of their largest values), where the solve's own
/// error at that tolerance is 3.7e-4 and 3.9e-3 (against a 1e-6 solve).
pub fn own_reuse_for(tol: f64) -> f64 {
    tol / OWN_BLOCK_SENSITIVITY
}

/// One element's source points: `(position, normal, weight)`.
fn element_points(
    s: &Surface,
    e: usize,
    points: FarPoints,
) -> impl Iterator<Item = (V3, V3, f64)> + '_ {
    let g = &s.elements[e];
    let n = match points {
        FarPoints::Gauss => 9,
        FarPoints::Centre => 1,
    };
    // No allocation: this runs for every near pair.
    (0..n).map(move |q| match points {
        FarPoints::Gauss => (g.points[q], g.normals[q], g.weights[q]),
        FarPoints::Centre => (g.centre, g.normal, g.area),
    })
}

/// The elements of many cells in one numbering: each cell's first global index (and the total
/// last), and each global element's `(cell, element)`.
fn element_index(surfaces: &[Surface]) -> (Vec<usize>, Vec<(usize, usize)>) {
    let mut off = vec![0usize];
    for s in surfaces {
        off.push(off.last().unwrap() + s.len());
    }
    let owner = surfaces
        .iter()
        .enumerate()
        .flat_map(|(c, s)| (0..s.len()).map(move |e| (c, e)))
        .collect();
    (off, owner)
}

/// Which operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layer {
    /// `1/2 - K` of the mobility problem.
    Double,
    /// `1/2 + K'` of the traction problem.
    Adjoint,
}

impl Layer {
    fn sign(self) -> f64 {
        match self {
            Layer::Double => -1.0,
            Layer::Adjoint => 1.0,
        }
    }
    /// The dense operator of this layer on `surfaces`.
    pub fn assemble_dense(
        self,
        surfaces: &[Surface],
        domain: Domain,
        near: NearSingular,
    ) -> DenseOperator {
        match self {
            Layer::Double => assemble_double_layer(surfaces, domain, near),
            Layer::Adjoint => assemble_adjoint(surfaces, domain, near),
        }
    }
    /// The point kernel at target `(x, nx)` of the source point `(y, ny)`.
    #[inline]
    fn kernel(self, domain: Domain, x: V3, nx: V3, y: V3, ny: V3) -> [[f64; 3]; 3] {
        match self {
            Layer::Double => double_layer(domain, x, y, ny),
            Layer::Adjoint => adjoint_double_layer(domain, x, nx, y),
        }
    }
    /// The wall image part of [`Layer::kernel`] alone.
    #[inline]
    fn image_kernel(self, x: V3, nx: V3, y: V3, ny: V3) -> [[f64; 3]; 3] {
        match self {
            Layer::Double => double_layer_image(x, y, ny),
            Layer::Adjoint => adjoint_double_layer_image(x, nx, y),
        }
    }
}

/// The point-rule block `P_te` of `kernel`, with a point coinciding with the target skipped if
/// `skip_coincident` (as the FMM skips it, wall image included).
fn point_block(
    kernel: impl Fn(V3, V3) -> [[f64; 3]; 3],
    x: V3,
    pts: impl IntoIterator<Item = (V3, V3, f64)>,
    skip_coincident: bool,
) -> [[f64; 3]; 3] {
    let mut b = [[0.0; 3]; 3];
    for (y, n, w) in pts {
        if skip_coincident && y == x {
            continue;
        }
        let k = kernel(y, n);
        for j in 0..3 {
            for i in 0..3 {
                b[j][i] += w * k[j][i];
            }
        }
    }
    b
}

/// The near correction `A - P` of one element `e` of `s` at the target `(x, nx)`, of `K` and
/// (if `adjoint`; zero otherwise) of `K'` from the same quadrature, for the parts of the kernel
/// that are near: the free part if the element is within `ratio` element radii of
/// the target (`direct`), the wall image part if it is within them of the mirrored target
/// (`image`). A part that is not near is left to the FMM's point rule, as for any far pair:
/// correcting the whole Blake kernel whenever one part was near evaluated the costly image
/// kernel 10 times per block for pairs whose image is far (most near pairs between cells).
/// `A` is the dense operator's quadrature (`near`), refined by the distance to the target or
/// to its mirror (the image of `y` is as far from `x` as `y` is from the mirrored target).
#[allow(clippy::too_many_arguments)]
fn near_correction(
    s: &Surface,
    plain: &PlainPoints,
    e: usize,
    (x, nx): (V3, V3),
    (direct, image): (bool, bool),
    near: NearSingular,
    points: FarPoints,
    skip_coincident: bool,
    adjoint: bool,
) -> BlockPair {
    let g = &s.elements[e];
    // `K` and, if asked, `K'` of one part of the kernel.
    let pair = |k: &dyn Fn(Layer) -> M3| {
        BlockPair(
            k(Layer::Double),
            if adjoint {
                k(Layer::Adjoint)
            } else {
                [[0.0; 3]; 3]
            },
        )
    };
    // `P` of a part, and `A` of a part refined by the distance from `target`.
    let points_of = |part: &dyn Fn(Layer, V3, V3) -> M3| {
        pair(&|l| {
            point_block(
                |y, ny| part(l, y, ny),
                x,
                element_points(s, e, points),
                skip_coincident,
            )
        })
    };
    let integral = |target: V3, f: &dyn Fn(V3, V3) -> BlockPair| {
        integrate_element_with(
            &s.mesh,
            e,
            g,
            target,
            Domain::FreeSpace,
            near,
            &|y, ny, _p, w| f(y, ny).scaled(w),
        )
    };
    let mut c = BlockPair::default();
    if direct && is_regular(Domain::FreeSpace, x, g, near) {
        // Beyond the refinement radius `A` is the element's 3x3 rule, both layers in one pass
        // ([`plain_correction`]). Most near pairs are here (between `near.ratio` and the
        // correction ratio).
        c += plain_correction(plain, e, (x, nx), adjoint);
    } else if direct {
        c += integral(x, &|y, ny| {
            if adjoint {
                let (kd, ka) = free_layers(x, nx, y, ny);
                BlockPair(kd, ka)
            } else {
                pair(&|l| l.kernel(Domain::FreeSpace, x, nx, y, ny))
            }
        });
        c -= points_of(&|l, y, ny| l.kernel(Domain::FreeSpace, x, nx, y, ny));
    }
    if image {
        // Refined by the distance to the mirrored target, as `integrate_image` does.
        c += integral(mirror(x), &|y, ny| pair(&|l| l.image_kernel(x, nx, y, ny)));
        c -= points_of(&|l, y, ny| l.image_kernel(x, nx, y, ny));
    }
    c
}

/// Each element's points of [`plain_correction`]: its Gauss points (weights `w`) and its
/// point rule (weights `-w`), structure-of-arrays and padded with zero weights to whole
/// registers, laid out once per geometry (copying them per pair took as long as the sums).
struct PlainPoints {
    /// Points per element (a multiple of [`leuko_fmm::kernel::LANES`]).
    len: usize,
    /// Per element, 7 columns of `len`: `y_1, y_2, y_3, n_1, n_2, n_3, w`.
    cols: Vec<f64>,
}

impl PlainPoints {
    fn new(s: &Surface, points: FarPoints) -> PlainPoints {
        let rule = match points {
            FarPoints::Gauss => 9,
            FarPoints::Centre => 1,
        };
        let lanes = leuko_fmm::kernel::LANES;
        let len = (9usize + rule).div_ceil(lanes) * lanes;
        let mut cols = vec![0.0; s.len() * 7 * len];
        for (e, c) in cols.chunks_mut(7 * len).enumerate() {
            let g = &s.elements[e];
            let gauss = (0..9).map(|q| (g.points[q], g.normals[q], g.weights[q]));
            let rule = element_points(s, e, points).map(|(y, n, w)| (y, n, -w));
            for (m, (y, n, w)) in gauss.chain(rule).enumerate() {
                for d in 0..3 {
                    c[d * len + m] = y[d];
                    c[(3 + d) * len + m] = n[d];
                }
                c[6 * len + m] = w;
            }
        }
        PlainPoints { len, cols }
    }

    fn of(&self, e: usize) -> leuko_fmm::kernel::WeightedPoints<'_> {
        let c = &self.cols[7 * self.len * e..7 * self.len * (e + 1)];
        let col = |k: usize| &c[k * self.len..(k + 1) * self.len];
        leuko_fmm::kernel::WeightedPoints {
            y: [col(0), col(1), col(2)],
            n: [col(3), col(4), col(5)],
            w: col(6),
        }
    }
}

/// `A - P` of the free part of a pair whose `A` is the plain 3x3 rule (no refinement):
/// [`near_correction`]'s `direct` part there (the adjoint's block is zero unless `adjoint`).
/// Both layers are `w c (r . n) r r^T` with `c = -3 / (4 pi r^5)` ([`free_layers`]), so one
/// pass over the element's [`PlainPoints`] sums the two symmetric blocks
/// ([`leuko_fmm::kernel::stresslet_blocks`], four points a register): most near pairs are
/// here, and the generic path took 1.4-2x as long. A point at the target adds nothing, as the
/// FMM skips it.
fn plain_correction(plain: &PlainPoints, e: usize, (x, nx): (V3, V3), adjoint: bool) -> BlockPair {
    let (d, a) = leuko_fmm::kernel::stresslet_blocks(x, nx, &plain.of(e));
    let full = |m: [f64; 6]| [[m[0], m[1], m[2]], [m[1], m[3], m[4]], [m[2], m[4], m[5]]];
    BlockPair(full(d), if adjoint { full(a) } else { [[0.0; 3]; 3] })
}

/// Two 3x3 blocks summed together (the two layers of one quadrature pass).
#[derive(Clone, Copy, Default)]
struct BlockPair([[f64; 3]; 3], [[f64; 3]; 3]);

impl std::ops::AddAssign for BlockPair {
    fn add_assign(&mut self, o: BlockPair) {
        for j in 0..3 {
            for i in 0..3 {
                self.0[j][i] += o.0[j][i];
                self.1[j][i] += o.1[j][i];
            }
        }
    }
}

impl BlockPair {
    /// Both blocks times `w` (a quadrature weight).
    fn scaled(self, w: f64) -> BlockPair {
        let scale = |m: M3| m.map(|r| r.map(|v| v * w));
        BlockPair(scale(self.0), scale(self.1))
    }
}

impl std::ops::SubAssign for BlockPair {
    fn sub_assign(&mut self, o: BlockPair) {
        for j in 0..3 {
            for i in 0..3 {
                self.0[j][i] -= o.0[j][i];
                self.1[j][i] -= o.1[j][i];
            }
        }
    }
}

/// Depth of the refinement pieces kept per element for a cell's own block (`Pieces`: up to 85
/// pieces, evaluated as the targets first need them; deeper ones are not kept). Measured at
/// 200 cells: 0.53 s for both blocks at depth 3 or 4, 0.8 s without pieces, 0.9-1.1 s at 6.
const OWN_PIECES_DEPTH: u32 = 3;

/// The exact free-space self-interaction of one cell, `1/2 - K` and/or `1/2 + K'` on its own
/// surface (row-major, `3 n` square): the same matrices as [`Layer::assemble_dense`] on the
/// cell alone, from one adaptive quadrature pass for both layers, since the two kernels share
/// the geometry and `r r^T / r^5` ([`free_layers`]).
///
/// `K` is singularity-subtracted (its own element is skipped, the diagonal block is minus the
/// row's sum, exact for rigid motions); `K'` integrates its own element by Duffy quadrature.
fn self_interaction(
    s: &Surface,
    near: NearSingular,
    double: bool,
    adjoint: bool,
) -> (Option<Vec<f64>>, Option<Vec<f64>>) {
    let n = s.len();
    let m = 3 * n;
    let pieces: Vec<Pieces> = (0..n)
        .map(|e| Pieces::new(&s.mesh, e, OWN_PIECES_DEPTH))
        .collect();
    let rows: Vec<(Vec<f64>, Vec<f64>)> = (0..n)
        .into_par_iter()
        .map(|t| {
            let (x, nx) = (s.elements[t].centre, s.elements[t].normal);
            let mut d = if double { vec![0.0; 3 * m] } else { Vec::new() };
            let mut a = if adjoint {
                vec![0.0; 3 * m]
            } else {
                Vec::new()
            };
            let mut diag = [[0.0; 3]; 3];
            for (e, g) in s.elements.iter().enumerate() {
                let blk = if e == t {
                    if !adjoint {
                        continue;
                    }
                    let k = |y, ny| free_layers(x, nx, y, ny).1;
                    let mut b = integrate_singular(&s.mesh, e, SINGULAR_POINTS, &k);
                    for (i, row) in b.iter_mut().enumerate() {
                        row[i] += 0.5;
                    }
                    BlockPair([[0.0; 3]; 3], b)
                } else {
                    integrate_element_cached(
                        &s.mesh,
                        e,
                        g,
                        x,
                        Domain::FreeSpace,
                        near,
                        Some(&pieces[e]),
                        &|y, ny, _p, w| {
                            let (kd, ka) = free_layers(x, nx, y, ny);
                            BlockPair(kd, ka).scaled(w)
                        },
                    )
                };
                for j in 0..3 {
                    for i in 0..3 {
                        if double && e != t {
                            d[j * m + 3 * e + i] = -blk.0[j][i];
                            diag[j][i] += blk.0[j][i];
                        }
                        if adjoint {
                            a[j * m + 3 * e + i] = blk.1[j][i];
                        }
                    }
                }
            }
            if double {
                for j in 0..3 {
                    for i in 0..3 {
                        d[j * m + 3 * t + i] = diag[j][i];
                    }
                }
            }
            (d, a)
        })
        .collect();
    let (d, a): (Vec<Vec<f64>>, Vec<Vec<f64>>) = rows.into_iter().unzip();
    (double.then(|| d.concat()), adjoint.then(|| a.concat()))
}

/// How much a cell's own blocks change per unit change of its shape (`shape_change`),
/// measured: the largest entry change of either layer's block over its largest entry, against
/// the shape change (`reuse_tests`, level-4 sphere and ellipsoid, changes of 1e-5 to 1e-3,
/// the blocks `B_c` with centre points; Gauss points in brackets): 0.96 (0.40) for independent
/// noise at every node, the worst case, and 0.10-0.18 (0.06-0.10) for smooth strains, shear
/// and bending.
pub const OWN_BLOCK_SENSITIVITY: f64 = 1.0;

/// A cell's block `B_c` of each asked layer (row-major, `3 n` square): its exact free-space
/// self-interaction ([`self_interaction`]) minus the free-space point-rule part `s P_cc` that
/// the FMM adds for the cell's own sources (coincident pairs skipped, as the FMM skips them).
/// With Gauss points the two cancel for every pair the quadrature does not refine.
fn own_blocks(
    s: &Surface,
    near: NearSingular,
    points: FarPoints,
    double: bool,
    adjoint: bool,
) -> LayerBlocks {
    let (d, a) = self_interaction(s, near, double, adjoint);
    let minus_points = |layer: Layer, mut b: Vec<f64>| {
        let (m, sign) = (3 * s.len(), layer.sign());
        b.par_chunks_mut(3 * m).enumerate().for_each(|(t, rows)| {
            let (x, nx) = (s.elements[t].centre, s.elements[t].normal);
            for e in 0..s.len() {
                let pb = point_block(
                    |y, ny| layer.kernel(Domain::FreeSpace, x, nx, y, ny),
                    x,
                    element_points(s, e, points),
                    true,
                );
                for j in 0..3 {
                    for i in 0..3 {
                        rows[j * m + 3 * e + i] -= sign * pb[j][i];
                    }
                }
            }
        });
        b
    };
    (
        d.map(|b| minus_points(Layer::Double, b)),
        a.map(|b| minus_points(Layer::Adjoint, b)),
    )
}

/// A cell's blocks of `1/2 - K` and `1/2 + K'` (row-major), each if asked for.
type LayerBlocks = (Option<Vec<f64>>, Option<Vec<f64>>);

/// One cell's exact free-space self-interactions in its body frame, computed from its shape
/// there (not from the world positions), so that the shape alone determines them, bitwise:
/// a checkpoint keeps the shapes and a resumed run recomputes the same blocks.
#[derive(serde::Serialize, serde::Deserialize)]
struct CellBlocks {
    /// Node positions in the cell's body frame over its size ([`body_shape`]), and the
    /// elements: the shape is compared on the same mesh only.
    shape: Vec<V3>,
    elements: Vec<[usize; 9]>,
    /// Whether the traction layer's block is wanted, and the quadrature of both.
    adjoint: bool,
    near: NearSingular,
    points: FarPoints,
    /// `B_c` of `1/2 - K` and of `1/2 + K'` (if `adjoint`), set by [`OwnBlocks::reusing`].
    #[serde(skip)]
    blocks: std::sync::OnceLock<LayerBlocks>,
}

impl CellBlocks {
    /// The block of `layer` (computed and held: checked when an operator takes it).
    fn layer(&self, layer: Layer) -> &[f64] {
        let b = self.blocks.get().expect("computed by OwnBlocks::reusing");
        match layer {
            Layer::Double => b.0.as_deref(),
            Layer::Adjoint => b.1.as_deref(),
        }
        .expect("the layer's block is held")
    }

    fn compute(&self) -> LayerBlocks {
        let mesh = Mesh {
            nodes: self.shape.clone(),
            elements: self.elements.clone(),
        };
        let s = Surface::new(mesh, [0.0; 3]);
        own_blocks(&s, self.near, self.points, true, self.adjoint)
    }
}

/// A cell's node positions in its body frame over its size, `R^T (x - c) / size` (the largest
/// node distance from the centre): the own blocks are invariant under rotation, translation
/// and scale, so two cells (or two states of one) with the same shape here have the same
/// blocks up to the rotation.
fn body_shape(s: &Surface, frame: &M3) -> Vec<V3> {
    let size = s
        .mesh
        .nodes
        .iter()
        .map(|x| dist(*x, s.centre))
        .fold(0.0, f64::max);
    s.mesh
        .nodes
        .iter()
        .map(|x| {
            let v = sub(*x, s.centre);
            std::array::from_fn(|i| {
                (frame[0][i] * v[0] + frame[1][i] * v[1] + frame[2][i] * v[2]) / size
            })
        })
        .collect()
}

/// How far apart two shapes of one mesh ([`body_shape`]) are at the scale of its elements:
/// the largest change of a node's offset from its element's centre node, over that offset.
/// Scale-free, blind to a common translation, and equal to the strain for a smooth strain,
/// while a change at the mesh scale (nodes moved independently) counts in element sizes,
/// which is what the near-singular pairs of the blocks feel. Infinite if the meshes differ.
fn shape_change(mesh: &Mesh, a: &[V3], b: &[V3]) -> f64 {
    if a.len() != b.len() || a.len() != mesh.nodes.len() {
        return f64::INFINITY;
    }
    let mut worst = 0.0f64;
    for el in &mesh.elements {
        let (ca, cb) = (a[el[4]], b[el[4]]);
        for &k in el {
            if k != el[4] {
                let (va, vb) = (sub(a[k], ca), sub(b[k], cb));
                worst = worst.max(dist(va, vb) / norm(va));
            }
        }
    }
    worst
}

type M3 = [[f64; 3]; 3];

/// The frame of a mesh that does not turn with its cell.
const IDENTITY: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Every cell's exact free-space self-interaction for the mobility and traction operators of
/// one geometry, computed in one pass (`self_interaction`) and handed to
/// [`FmmOperator::build_with`] (through [`Prior::own`]) for both layers: the traction
/// operator of a step reuses the quadrature of its mobility operator.
///
/// The blocks depend only on the cell's shape, not on where it is or how it is turned
/// (free space: the wall image is the FMM's). So a cell whose shape in its body frame changed
/// by at most `tolerance` (`shape_change`) since the blocks of an earlier geometry were
/// computed (or that has the shape of another cell of this geometry: the undeformed cells of a
/// first step) gets those blocks, applied in its orientation, instead of new quadrature. The
/// error is at most [`OWN_BLOCK_SENSITIVITY`] times `tolerance`, relative to the block's
/// largest entry.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct OwnBlocks {
    /// Per cell: its blocks (shared by cells of one shape) and its body-to-world rotation now.
    cells: Vec<(std::sync::Arc<CellBlocks>, M3)>,
    /// Cells' blocks computed for this geometry (shared ones once).
    #[serde(skip)]
    pub computed: usize,
}

impl OwnBlocks {
    /// The blocks of `1/2 - K`, and of `1/2 + K'` too if `adjoint`, all computed.
    pub fn new(
        surfaces: &[Surface],
        near: NearSingular,
        points: FarPoints,
        adjoint: bool,
    ) -> OwnBlocks {
        let frames = vec![IDENTITY; surfaces.len()];
        Self::reusing(surfaces, &frames, near, points, adjoint, None, 0.0)
    }

    /// [`OwnBlocks::new`] reusing the blocks of `earlier` (another geometry of the same cells),
    /// or of another cell here, where a cell's shape differs from theirs by at most `tolerance`
    /// at the element scale (`shape_change`; see the type's docs). `frames`: each cell's
    /// body-to-world rotation (row-major); the identity for a mesh that does not turn with its
    /// cell.
    pub fn reusing(
        surfaces: &[Surface],
        frames: &[M3],
        near: NearSingular,
        points: FarPoints,
        adjoint: bool,
        earlier: Option<&OwnBlocks>,
        tolerance: f64,
    ) -> OwnBlocks {
        let _span = tracing::info_span!("own_blocks", adjoint).entered();
        let shapes: Vec<Vec<V3>> = surfaces
            .par_iter()
            .zip(frames)
            .map(|(s, f)| body_shape(s, f))
            .collect();
        // Decided in cell order, so the same geometry always reuses the same blocks.
        /// Other cells compared with: enough for the few distinct shapes of a first step.
        const MAX_SHARED: usize = 4;
        let mut shared: Vec<std::sync::Arc<CellBlocks>> = Vec::new();
        let fits = |k: &CellBlocks, c: usize| {
            (k.adjoint || !adjoint)
                && k.near == near
                && k.points == points
                && k.elements == surfaces[c].mesh.elements
                && shape_change(&surfaces[c].mesh, &k.shape, &shapes[c]) <= tolerance
        };
        let cells: Vec<std::sync::Arc<CellBlocks>> = (0..surfaces.len())
            .map(|c| {
                if let Some((k, _)) = earlier
                    .and_then(|e| e.cells.get(c))
                    .filter(|(k, _)| fits(k, c))
                {
                    return k.clone();
                }
                if let Some(k) = shared.iter().find(|k| fits(k, c)) {
                    return k.clone();
                }
                let k = std::sync::Arc::new(CellBlocks {
                    shape: shapes[c].clone(),
                    elements: surfaces[c].mesh.elements.clone(),
                    adjoint,
                    near,
                    points,
                    blocks: std::sync::OnceLock::new(),
                });
                if shared.len() < MAX_SHARED {
                    shared.push(k.clone());
                }
                k
            })
            .collect();
        // The blocks not yet computed (new shapes, or shapes read from a checkpoint), each once.
        let mut todo: Vec<&std::sync::Arc<CellBlocks>> = Vec::new();
        for k in &cells {
            if k.blocks.get().is_none() && !todo.iter().any(|t| std::sync::Arc::ptr_eq(t, k)) {
                todo.push(k);
            }
        }
        let done: Vec<_> = todo.par_iter().map(|k| k.compute()).collect();
        for (k, b) in todo.iter().zip(done) {
            let _ = k.blocks.set(b);
        }
        let computed = todo.len();
        tracing::debug!(computed, cells = cells.len(), "own-cell blocks");
        OwnBlocks {
            cells: cells.into_iter().zip(frames.iter().copied()).collect(),
            computed,
        }
    }
}

/// `B -> Q B Q^T` for every 3x3 block of a row-major `3 n` square matrix: a cell's block in its
/// body frame seen in the world (`Q` its body-to-world rotation).
/// The kernels `r_i r_j (r . n) / r^5` turn as rank-2 tensors and `I / 2` is invariant.
fn rotate_blocks(b: &[f64], q: &M3) -> Vec<f64> {
    let m = (b.len() as f64).sqrt().round() as usize;
    let mut out = vec![0.0; b.len()];
    out.par_chunks_mut(3 * m).enumerate().for_each(|(t, rows)| {
        for e in 0..m / 3 {
            let blk: M3 =
                std::array::from_fn(|j| std::array::from_fn(|i| b[(3 * t + j) * m + 3 * e + i]));
            // Q B, then (Q B) Q^T.
            let qb: M3 = std::array::from_fn(|j| {
                std::array::from_fn(|i| (0..3).map(|k| q[j][k] * blk[k][i]).sum())
            });
            for j in 0..3 {
                for i in 0..3 {
                    rows[j * m + 3 * e + i] = (0..3).map(|k| qb[j][k] * q[i][k]).sum();
                }
            }
        }
    });
    out
}

/// What a caller already has for the geometry of an [`FmmOperator`], or for a nearby one.
#[derive(Default)]
pub struct Prior<'a> {
    /// The cells' blocks `B_c` of this geometry ([`OwnBlocks::reusing`] with the same
    /// far-field points, and the adjoint layer's if this is the traction operator); computed
    /// if `None`.
    pub own: Option<&'a OwnBlocks>,
    /// The FMM order accepted on a nearby geometry (the previous time step's): the order check
    /// starts there instead of below the table ([`CheckedFmm::starting_at`]).
    pub order: Option<usize>,
    /// The near corrections of this geometry ([`NearCorrections::new`] with the same options,
    /// the adjoint layer's too if this is the traction operator); computed if `None`.
    pub near: Option<std::sync::Arc<NearCorrections>>,
}

/// `1/2 - K` or `1/2 + K'` on many cells, FMM-accelerated (see the module docs).
pub struct FmmOperator {
    layer: Layer,
    n: usize,
    /// The far field; its order is checked against the direct sum at the first product.
    fmm: CheckedFmm,
    /// Per source: global element index and weight.
    source_element: Vec<u32>,
    source_weight: Vec<f64>,
    /// Per cell: first element, element count, its blocks `B_c` (body frame, row-major,
    /// `3 n_c` square; shared with the cache of the caller) and its body-to-world rotation.
    blocks: Vec<(usize, usize, std::sync::Arc<CellBlocks>, M3)>,
    /// Near corrections `A - P` (shared with the other layer's operator of the geometry).
    near: std::sync::Arc<NearCorrections>,
    /// What the point rule was built with ([`FmmOperator::block_of`] evaluates it directly).
    domain: Domain,
    points: FarPoints,
}

/// The near corrections `A - P` of one geometry (see the module docs), in CSR form over target
/// elements: each pair's source element and its block for `1/2 - K`, and for `1/2 + K'` too if
/// asked, from one quadrature pass (both layers share the refinement and `r r^T / r^5`).
pub struct NearCorrections {
    start: Vec<usize>,
    source: Vec<u32>,
    double: Vec<[[f64; 3]; 3]>,
    adjoint: Option<Vec<[[f64; 3]; 3]>>,
}

/// Block arrays of dropped [`NearCorrections`], kept for the next geometry's. Fresh ones
/// (126 MB each at 400 cells, so `mmap`ed and unmapped by the allocator every time) paid a
/// page fault per 4 kB on every assembly: kept, the fill takes 0.12-0.18 s a call at 400
/// cells against 0.20-0.35 s.
static SPARE_BLOCKS: std::sync::Mutex<Vec<Vec<M3>>> = std::sync::Mutex::new(Vec::new());

/// Arrays held in [`SPARE_BLOCKS`] at most (a step builds one set of corrections, each with
/// two arrays, while the last step's may still be alive).
const SPARE_ARRAYS: usize = 4;

/// `len` zero blocks, in the largest spare array if one is held (none taken for `len = 0`, a
/// set without the adjoint's blocks, which would hold it idle).
fn spare_blocks(len: usize) -> Vec<M3> {
    if len == 0 {
        return Vec::new();
    }
    let spare = SPARE_BLOCKS.lock().map(|mut s| s.pop()).unwrap_or(None);
    let mut v = spare.unwrap_or_default();
    v.clear();
    v.resize(len, [[0.0; 3]; 3]);
    v
}

impl Drop for NearCorrections {
    fn drop(&mut self) {
        if let Ok(mut s) = SPARE_BLOCKS.lock() {
            let arrays =
                std::iter::once(std::mem::take(&mut self.double)).chain(self.adjoint.take());
            for v in arrays.filter(|v| v.capacity() > 0) {
                s.push(v);
            }
            // The largest last, the first taken; the smallest dropped beyond the limit.
            s.sort_by_key(|v| v.capacity());
            let excess = s.len().saturating_sub(SPARE_ARRAYS);
            s.drain(..excess);
        }
    }
}

/// A benchmarking knob: with `LEUKO_FMM_POINTS=DIR` every FMM operator writes its points to
/// `DIR/K_LAYER_{src,nrm,tgt,tn}.npy` (`K` counts the operators of the process; sources, their
/// normals, targets, their normals; float64 `(n, 3)`), for `leuko fmm` or the FMM bench's
/// `--geometry npy:DIR/K_LAYER` on the points of a run. A file that cannot be written is
/// reported once per operator and skipped.
fn write_points(dir: &std::path::Path, layer: Layer, sets: [&[V3]; 4]) {
    static COUNT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let k = COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    for (name, v) in ["src", "nrm", "tgt", "tn"].into_iter().zip(sets) {
        let flat: Vec<f64> = v.iter().flat_map(|p| [p[0], p[1], p[2]]).collect();
        let path = dir.join(format!("{k}_{layer:?}_{name}.npy"));
        if let Err(e) = leuko_fmm::npy::write(&path, &[v.len(), 3], &flat) {
            tracing::warn!("LEUKO_FMM_POINTS: {e}");
            return;
        }
    }
}

impl NearCorrections {
    /// The corrections of `surfaces` for the operators of `opts` (the adjoint's too if
    /// `adjoint`).
    pub fn new(
        surfaces: &[Surface],
        domain: Domain,
        near: NearSingular,
        opts: FarFieldOptions,
        adjoint: bool,
    ) -> NearCorrections {
        let _span = tracing::info_span!("near_corrections", adjoint).entered();
        let (off, owner) = element_index(surfaces);
        let bounds: Vec<f64> = surfaces
            .iter()
            .map(|s| {
                s.mesh
                    .nodes
                    .iter()
                    .map(|x| dist(*x, s.centre))
                    .fold(0.0, f64::max)
            })
            .collect();
        let rho_max: Vec<f64> = surfaces
            .iter()
            .map(|s| s.elements.iter().map(|g| g.radius).fold(0.0, f64::max))
            .collect();
        // Pairs within `ratio` element radii are corrected; their accurate integral `A` is the
        // dense operator's quadrature (`near`), so that the two operators agree there.
        let ratio = opts.correction_ratio;
        let wall = domain == Domain::Wall;
        // A point's distance to a cell's centre, or on the wall to it or to its mirror.
        let to_cell = |p: V3, centre: V3| match domain {
            Domain::FreeSpace => dist(p, centre),
            Domain::Wall => dist(p, centre).min(dist(mirror(p), centre)),
        };
        // Per target cell, the cells any of its targets may be near (its centre within its
        // own bound of their reach): the targets' checks then scale with the neighbours, not
        // with all cells.
        let candidates: Vec<Vec<usize>> = surfaces
            .par_iter()
            .enumerate()
            .map(|(ct, t)| {
                let c = t.centre;
                (0..surfaces.len())
                    .filter(|&cs| {
                        let reach = bounds[cs] + ratio * rho_max[cs] + bounds[ct];
                        to_cell(c, surfaces[cs].centre) < reach
                    })
                    .collect()
            })
            .collect();
        // The near pairs of target `t` in order, as `(source cell, element, direct, image)`.
        let visit = |t: usize, f: &mut dyn FnMut(usize, usize, bool, bool)| {
            let (ct, et) = owner[t];
            let x = surfaces[ct].elements[et].centre;
            let xi = mirror(x);
            for &cs in &candidates[ct] {
                let s = &surfaces[cs];
                // The free part of a target's own cell is in the cell's block; its image
                // is corrected where it comes close (a cell near the wall).
                let own = cs == ct;
                if own && !wall {
                    continue;
                }
                if to_cell(x, s.centre) >= bounds[cs] + ratio * rho_max[cs] {
                    continue;
                }
                for (e, g) in s.elements.iter().enumerate() {
                    let direct = !own && dist(x, g.centre) < ratio * g.radius;
                    let image = wall && dist(xi, g.centre) < ratio * g.radius;
                    if direct || image {
                        f(cs, e, direct, image);
                    }
                }
            }
        };
        // Two passes: each target's near pairs listed (global element, `direct` and `image`
        // in the low bits), then its rows filled in place from the list (a gather of
        // per-target blocks into the CSR arrays was a quarter of the time, serial or
        // parallel; visiting the elements twice, a sixth).
        assert!(
            owner.len() < 1 << 30,
            "more elements than the near lists encode"
        );
        let lists: Vec<Vec<u32>> = (0..owner.len())
            .into_par_iter()
            .map(|t| {
                let mut l = Vec::new();
                visit(t, &mut |cs, e, direct, image| {
                    l.push(((off[cs] + e) as u32) << 2 | u32::from(direct) << 1 | u32::from(image))
                });
                l
            })
            .collect();
        let mut start = Vec::with_capacity(owner.len() + 1);
        start.push(0);
        for l in &lists {
            // On the wall each row starts with the target's own coincident image.
            start.push(start[start.len() - 1] + usize::from(wall) + l.len());
        }
        let pairs = start[owner.len()];
        let mut source = vec![0u32; pairs];
        let mut double = spare_blocks(pairs);
        let mut adj = spare_blocks(if adjoint { pairs } else { 0 });
        let adj_start = if adjoint {
            start.clone()
        } else {
            vec![0; start.len()]
        };
        let plain: Vec<PlainPoints> = surfaces
            .par_iter()
            .map(|s| PlainPoints::new(s, opts.points))
            .collect();
        let images = std::sync::atomic::AtomicUsize::new(0);
        split_rows(&mut source, &start)
            .into_par_iter()
            .zip(split_rows(&mut double, &start))
            .zip(split_rows(&mut adj, &adj_start))
            .enumerate()
            .for_each(|(t, ((src, dbl), adj))| {
                let (ct, et) = owner[t];
                let x = surfaces[ct].elements[et].centre;
                let nx = surfaces[ct].elements[et].normal;
                let mut k = 0;
                let mut put = |e: usize, c: BlockPair| {
                    src[k] = e as u32;
                    dbl[k] = c.0;
                    if adjoint {
                        adj[k] = c.1;
                    }
                    k += 1;
                };
                if wall {
                    // The FMM drops a coincident pair whole, its image too: put the image back.
                    let mut c = BlockPair::default();
                    for (y, ny, w) in element_points(&surfaces[ct], et, opts.points) {
                        if y == x {
                            let image = |l: Layer| l.image_kernel(x, nx, y, ny);
                            c += BlockPair(image(Layer::Double), image(Layer::Adjoint)).scaled(w);
                        }
                    }
                    put(off[ct] + et, c);
                }
                let mut n_image = 0;
                for &code in &lists[t] {
                    let (cs, e) = owner[(code >> 2) as usize];
                    let (direct, image) = (code & 2 != 0, code & 1 != 0);
                    n_image += usize::from(image);
                    let c = near_correction(
                        &surfaces[cs],
                        &plain[cs],
                        e,
                        (x, nx),
                        (direct, image),
                        near,
                        opts.points,
                        cs != ct,
                        adjoint,
                    );
                    put(off[cs] + e, c);
                }
                images.fetch_add(n_image, std::sync::atomic::Ordering::Relaxed);
            });
        tracing::debug!(
            pairs,
            images = images.into_inner(),
            targets = owner.len(),
            "near corrections"
        );
        NearCorrections {
            start,
            source,
            double,
            adjoint: adjoint.then_some(adj),
        }
    }
}

/// `v` cut into the rows `start[t]..start[t + 1]`.
fn split_rows<'a, T>(mut v: &'a mut [T], start: &[usize]) -> Vec<&'a mut [T]> {
    let mut rows = Vec::with_capacity(start.len().saturating_sub(1));
    for w in start.windows(2) {
        let (row, rest) = std::mem::take(&mut v).split_at_mut(w[1] - w[0]);
        rows.push(row);
        v = rest;
    }
    rows
}

/// The mobility problem's `1/2 - K`.
pub type FmmDoubleLayer = FmmOperator;

impl FmmOperator {
    /// `1/2 - K` (the mobility problem).
    pub fn new(
        surfaces: &[Surface],
        domain: Domain,
        near: NearSingular,
        opts: FarFieldOptions,
    ) -> Result<FmmOperator, String> {
        Self::build(Layer::Double, surfaces, domain, near, opts)
    }

    /// `1/2 + K'` (the traction problem).
    pub fn adjoint(
        surfaces: &[Surface],
        domain: Domain,
        near: NearSingular,
        opts: FarFieldOptions,
    ) -> Result<FmmOperator, String> {
        Self::build(Layer::Adjoint, surfaces, domain, near, opts)
    }

    /// The operator of either layer.
    pub fn build(
        layer: Layer,
        surfaces: &[Surface],
        domain: Domain,
        near: NearSingular,
        opts: FarFieldOptions,
    ) -> Result<FmmOperator, String> {
        Self::build_with(layer, surfaces, domain, near, opts, Prior::default())
    }

    /// [`FmmOperator::build`] reusing what the caller has ([`Prior`]).
    pub fn build_with(
        layer: Layer,
        surfaces: &[Surface],
        domain: Domain,
        near: NearSingular,
        opts: FarFieldOptions,
        prior: Prior<'_>,
    ) -> Result<FmmOperator, String> {
        let _span = tracing::info_span!("fmm_operator_setup", layer = ?layer).entered();
        let t0 = std::time::Instant::now();
        let (off, owner) = element_index(surfaces);
        let ne = owner.len();
        let mut src = Vec::new();
        let mut nrm = Vec::new();
        let mut source_element = Vec::new();
        let mut source_weight = Vec::new();
        for (k, &(c, e)) in owner.iter().enumerate() {
            for (y, n, w) in element_points(&surfaces[c], e, opts.points) {
                src.push(y);
                nrm.push(n);
                source_element.push(k as u32);
                source_weight.push(w);
            }
        }
        // Collocation points: the element centres (the Gauss rule's centre point, bitwise).
        let targets: Vec<V3> = owner
            .iter()
            .map(|&(c, e)| surfaces[c].elements[e].centre)
            .collect();
        let target_normals: Vec<V3> = owner
            .iter()
            .map(|&(c, e)| surfaces[c].elements[e].normal)
            .collect();
        if let Some(dir) = std::env::var_os("LEUKO_FMM_POINTS") {
            write_points(
                std::path::Path::new(&dir),
                layer,
                [&src, &nrm, &targets, &target_normals],
            );
        }
        let fmm_opts = FmmOptions {
            digits: opts.digits,
            wall: domain == Domain::Wall,
            ..FmmOptions::default()
        };
        let fmm = match layer {
            Layer::Double => CheckedFmm::starting_at(
                KernelKind::Stresslet,
                &src,
                Some(&nrm),
                Some(&targets),
                None,
                &fmm_opts,
                prior.order,
            ),
            Layer::Adjoint => CheckedFmm::starting_at(
                KernelKind::StokesletTraction,
                &src,
                None,
                Some(&targets),
                Some(&target_normals),
                &fmm_opts,
                prior.order,
            ),
        }
        .map_err(|e| format!("FMM setup: {e}"))?;
        let t_fmm = t0.elapsed().as_secs_f64();

        // Own-cell blocks: the exact free-space self-interaction with the FMM's free point part
        // taken back ([`own_blocks`]). The cell's own wall image is smooth on it: the FMM's
        // point rule carries it, with near corrections below where the image comes close (a
        // cell near the wall).
        let computed;
        let own = match prior.own {
            Some(o) => o,
            None => {
                computed = OwnBlocks::new(surfaces, near, opts.points, layer == Layer::Adjoint);
                &computed
            }
        };
        if own.cells.len() != surfaces.len() {
            return Err(format!(
                "{} own-cell blocks for {} cells",
                own.cells.len(),
                surfaces.len()
            ));
        }
        let mut blocks = Vec::with_capacity(surfaces.len());
        for (c, (s, (k, frame))) in surfaces.iter().zip(&own.cells).enumerate() {
            let held = k.blocks.get().is_some_and(|b| match layer {
                Layer::Double => b.0.is_some(),
                Layer::Adjoint => b.1.is_some(),
            });
            if !held || k.points != opts.points || k.near != near {
                return Err(format!(
                    "cells[{c}]'s own blocks were made for another operator"
                ));
            }
            blocks.push((off[c], s.len(), k.clone(), *frame));
        }

        let t_blocks = t0.elapsed().as_secs_f64() - t_fmm;
        let near_list = match prior.near {
            Some(n)
                if n.start.len() == ne + 1 && (layer == Layer::Double || n.adjoint.is_some()) =>
            {
                n
            }
            _ => std::sync::Arc::new(NearCorrections::new(
                surfaces,
                domain,
                near,
                opts,
                layer == Layer::Adjoint,
            )),
        };
        tracing::debug!(
            fmm_plan_s = t_fmm,
            self_blocks_s = t_blocks,
            near_s = t0.elapsed().as_secs_f64() - t_fmm - t_blocks,
            near_blocks = near_list.source.len(),
            sources = src.len(),
            "operator assembled"
        );
        Ok(FmmOperator {
            layer,
            n: 3 * ne,
            fmm,
            source_element,
            source_weight,
            blocks,
            near: near_list,
            domain,
            points: opts.points,
        })
    }

    /// The operator restricted to the elements of `cells` (rows and columns in their order,
    /// `3 n` square), as its products apply it: the point rule among them (wall images
    /// included, evaluated directly instead of by the FMM), their own blocks and the near
    /// corrections among them. `surfaces`: the geometry the operator was built on. For a
    /// preconditioner of strongly coupled cells (a close pair).
    pub fn block_of(&self, surfaces: &[Surface], cells: &[usize]) -> faer::Mat<f64> {
        let elements: Vec<(usize, usize)> = cells
            .iter()
            .flat_map(|&c| (0..surfaces[c].len()).map(move |e| (c, e)))
            .collect();
        // Global element -> row/column of the block.
        let at: std::collections::HashMap<usize, usize> = elements
            .iter()
            .enumerate()
            .map(|(j, &(c, e))| (self.blocks[c].0 + e, j))
            .collect();
        let n = 3 * elements.len();
        let sign = self.layer.sign();
        let layer = self.layer;
        let domain = self.domain;
        // Rows in parallel: the point rule, then the near corrections of the row.
        let rows: Vec<Vec<[f64; 3]>> = elements
            .par_iter()
            .map(|&(ct, et)| {
                let g = &surfaces[ct].elements[et];
                let (x, nx) = (g.centre, g.normal);
                let mut row = vec![[0.0; 3]; n];
                for (j, &(cs, es)) in elements.iter().enumerate() {
                    let b = point_block(
                        |y, ny| layer.kernel(domain, x, nx, y, ny),
                        x,
                        element_points(&surfaces[cs], es, self.points),
                        true,
                    );
                    for r in 0..3 {
                        for c in 0..3 {
                            row[3 * j + c][r] += sign * b[r][c];
                        }
                    }
                }
                let t = self.blocks[ct].0 + et;
                let blocks = match layer {
                    Layer::Double => &self.near.double,
                    Layer::Adjoint => self.near.adjoint.as_ref().expect("held: checked at build"),
                };
                let range = self.near.start[t]..self.near.start[t + 1];
                for (s, b) in self.near.source[range.clone()].iter().zip(&blocks[range]) {
                    if let Some(&j) = at.get(&(*s as usize)) {
                        for r in 0..3 {
                            for c in 0..3 {
                                row[3 * j + c][r] += sign * b[r][c];
                            }
                        }
                    }
                }
                row
            })
            .collect();
        let mut m = faer::Mat::<f64>::zeros(n, n);
        for (i, row) in rows.iter().enumerate() {
            for (j, col) in row.iter().enumerate() {
                for r in 0..3 {
                    m[(3 * i + r, j)] = col[r];
                }
            }
        }
        // The own blocks, turned into the world.
        let mut o = 0;
        for &c in cells {
            let (_, l, blk, frame) = &self.blocks[c];
            let w = rotate_blocks(blk.layer(layer), frame);
            let m3 = 3 * l;
            for i in 0..m3 {
                for j in 0..m3 {
                    m[(o + i, o + j)] += w[i * m3 + j];
                }
            }
            o += m3;
        }
        m
    }

    /// The FMM order in use (after the first product's check, the accepted one).
    pub fn order(&self) -> usize {
        self.fmm.order()
    }

    /// Number of near-correction blocks (a measure of the near-field cost).
    pub fn near_blocks(&self) -> usize {
        self.near.source.len()
    }
    /// Number of FMM sources.
    pub fn sources(&self) -> usize {
        self.source_weight.len()
    }
}

impl LinearOperator for FmmOperator {
    fn dim(&self) -> usize {
        self.n
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.apply_within(x, y, 0.0)
    }
    /// The far field to `ceil(-log10 accuracy)` digits if fewer than the operator's
    /// ([`CheckedFmm::evaluate_to`]); the near field and the blocks are always exact.
    fn apply_within(&self, x: &[f64], y: &mut [f64], accuracy: f64) {
        let full = self.fmm.digits();
        let digits = if accuracy > 0.0 {
            ((-accuracy.log10()).ceil().max(1.0) as u32).min(full)
        } else {
            full
        };
        let density: Vec<f64> = self
            .source_element
            .par_iter()
            .zip(&self.source_weight)
            .flat_map_iter(|(&e, &w)| {
                let e = e as usize;
                [w * x[3 * e], w * x[3 * e + 1], w * x[3 * e + 2]]
            })
            .collect();
        let t0 = std::time::Instant::now();
        let far = self.fmm.evaluate_to(&density, digits);
        let t_fmm = t0.elapsed().as_secs_f64();
        // y = s (far + near corrections), then the own-cell blocks.
        let sign = self.layer.sign();
        y.par_chunks_mut(3).enumerate().for_each(|(t, yt)| {
            let mut acc = [far[3 * t], far[3 * t + 1], far[3 * t + 2]];
            let n = &self.near;
            let blocks = match self.layer {
                Layer::Double => &n.double,
                Layer::Adjoint => n.adjoint.as_ref().expect("held: checked at build"),
            };
            let range = n.start[t]..n.start[t + 1];
            for (s, c) in n.source[range.clone()].iter().zip(&blocks[range]) {
                let s = *s as usize;
                for j in 0..3 {
                    acc[j] += c[j][0] * x[3 * s] + c[j][1] * x[3 * s + 1] + c[j][2] * x[3 * s + 2];
                }
            }
            let acc = acc.map(|v| sign * v);
            yt.copy_from_slice(&acc);
        });
        let mut rest: &mut [f64] = y;
        let mut done = 0;
        let mut chunks = Vec::with_capacity(self.blocks.len());
        for (first, len, _, _) in &self.blocks {
            let (_, tail) = rest.split_at_mut(3 * first - done);
            let (mine, tail) = tail.split_at_mut(3 * len);
            chunks.push(mine);
            rest = tail;
            done = 3 * (first + len);
        }
        chunks
            .into_par_iter()
            .zip(&self.blocks)
            .for_each(|(yc, (first, len, k, frame))| {
                let b = k.layer(self.layer);
                let xc = &x[3 * first..3 * (first + len)];
                let bx = super::operator::apply_turned(b, frame, xc);
                yc.iter_mut().zip(bx).for_each(|(y, v)| *y += v);
            });
        tracing::trace!(
            digits,
            fmm_s = t_fmm,
            total_s = t0.elapsed().as_secs_f64(),
            "operator applied"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The near correction of a pair beyond the refinement radius ([`plain_correction`], one
    /// pass for both layers) is the generic path's: the element's 3x3 rule of each layer's
    /// kernel minus its point rule.
    #[test]
    fn plain_correction_is_the_generic_rule() {
        let a = Surface::sphere(3, 1.0, [0.0, 0.0, 3.0]);
        let b = Surface::sphere(3, 1.0, [2.6, 0.3, 3.2]);
        let near = NearSingular::default();
        let mut checked = 0;
        for points in [FarPoints::Centre, FarPoints::Gauss] {
            let plain = PlainPoints::new(&b, points);
            for t in a.elements.iter().step_by(5) {
                let (x, nx) = (t.centre, t.normal);
                for (e, g) in b.elements.iter().enumerate() {
                    if !is_regular(Domain::FreeSpace, x, g, near)
                        || dist(x, g.centre) > 9.0 * g.radius
                    {
                        continue;
                    }
                    let fast = plain_correction(&plain, e, (x, nx), true);
                    let full = integrate_element_with(
                        &b.mesh,
                        e,
                        g,
                        x,
                        Domain::FreeSpace,
                        near,
                        &|y, ny, _p, w| {
                            BlockPair(
                                Layer::Double.kernel(Domain::FreeSpace, x, nx, y, ny),
                                Layer::Adjoint.kernel(Domain::FreeSpace, x, nx, y, ny),
                            )
                            .scaled(w)
                        },
                    );
                    for (l, got, full) in [
                        (Layer::Double, fast.0, full.0),
                        (Layer::Adjoint, fast.1, full.1),
                    ] {
                        let p = point_block(
                            |y, ny| l.kernel(Domain::FreeSpace, x, nx, y, ny),
                            x,
                            element_points(&b, e, points),
                            true,
                        );
                        let scale = full.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
                        for j in 0..3 {
                            for i in 0..3 {
                                let want = full[j][i] - p[j][i];
                                assert!(
                                    (got[j][i] - want).abs() <= 1e-12 * scale,
                                    "{l:?} {points:?} element {e}: {} against {want}",
                                    got[j][i]
                                );
                            }
                        }
                    }
                    checked += 1;
                }
            }
        }
        assert!(checked >= 50, "only {checked} pairs in range");
    }

    /// Corrections assembled in a dropped set's arrays ([`SPARE_BLOCKS`], here seeded with
    /// non-finite blocks too) are bitwise those assembled in fresh ones.
    #[test]
    fn corrections_in_reused_arrays_equal_fresh_ones() {
        let cells = [
            Surface::sphere(3, 1.0, [0.0, 0.0, 1.15]),
            Surface::sphere(3, 1.0, [2.1, 0.2, 1.3]),
        ];
        let opts = FarFieldOptions::for_tolerance(1e-6, FarPoints::Centre, NearSingular::default());
        let build =
            || NearCorrections::new(&cells, Domain::Wall, NearSingular::default(), opts, true);
        let first = build();
        let (double, adjoint) = (first.double.clone(), first.adjoint.clone());
        assert!(
            first.source.len() > cells[0].len(),
            "few near pairs: {}",
            first.source.len()
        );
        SPARE_BLOCKS
            .lock()
            .unwrap()
            .push(vec![[[f64::NAN; 3]; 3]; 2 * double.len()]);
        drop(first);
        let again = build();
        assert!(again.double == double && again.adjoint == adjoint);
    }

    /// The one-pass self-interaction of both layers is the dense assembly of each layer on the
    /// cell alone, on a non-spherical cell (an ellipsoid, so no symmetry hides an error).
    #[test]
    fn self_interaction_equals_dense_assembly() {
        let sphere = Surface::sphere(3, 1.0, [0.3, -0.2, 2.0]);
        let mut mesh = sphere.mesh.clone();
        for x in &mut mesh.nodes {
            x[0] = 0.3 + 1.3 * (x[0] - 0.3);
            x[2] = 2.0 + 0.8 * (x[2] - 2.0);
        }
        let s = Surface::new(mesh, sphere.centre);
        let near = NearSingular::default();
        let (d, a) = self_interaction(&s, near, true, true);
        for (layer, got) in [(Layer::Double, d.unwrap()), (Layer::Adjoint, a.unwrap())] {
            let want = layer.assemble_dense(std::slice::from_ref(&s), Domain::FreeSpace, near);
            let scale = want.a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let err = got
                .iter()
                .zip(&want.a)
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
            assert!(err <= 1e-13 * scale, "{layer:?}: {err:e} of {scale:e}");
        }
        // One layer alone is the same matrix.
        let (_, alone) = self_interaction(&s, near, false, true);
        let (_, both) = self_interaction(&s, near, true, true);
        assert_eq!(alone, both);
    }
}

#[cfg(test)]
mod reuse_tests {
    use super::*;
    use crate::geometry::vec3::{add, scale};
    use rand::{Rng, SeedableRng};

    /// Every cell's block of `layer` in the world frame.
    fn world(b: &OwnBlocks, layer: Layer) -> Vec<Vec<f64>> {
        b.cells
            .iter()
            .map(|(k, frame)| rotate_blocks(k.layer(layer), frame))
            .collect()
    }

    /// The largest entry change of either layer's blocks over the layer's largest entry.
    fn block_change(a: &OwnBlocks, b: &OwnBlocks) -> f64 {
        [Layer::Double, Layer::Adjoint]
            .iter()
            .map(|&l| {
                let (x, y) = (world(a, l).concat(), world(b, l).concat());
                let scale = y.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let d = x
                    .iter()
                    .zip(&y)
                    .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
                d / scale
            })
            .fold(0.0, f64::max)
    }

    fn moved(s: &Surface, f: impl Fn(usize, V3) -> V3) -> Surface {
        let mut mesh = s.mesh.clone();
        for (k, x) in mesh.nodes.iter_mut().enumerate() {
            *x = f(k, *x);
        }
        Surface::new(mesh, s.centre)
    }

    fn ellipsoid() -> Surface {
        moved(&Surface::sphere(4, 1.0, [0.0; 3]), |_, x| {
            [1.2 * x[0], x[1], 0.85 * x[2]]
        })
    }

    /// The measured sensitivity behind [`OWN_BLOCK_SENSITIVITY`]: over smooth strains,
    /// bending and independent node noise of several sizes, on a sphere and an ellipsoid, the
    /// blocks change by at most the constant times [`shape_change`], and by more than half
    /// of it in the worst case (the constant is neither unsafe nor loose).
    #[test]
    fn block_change_is_bounded_by_the_shape_change() {
        let near = NearSingular::default();
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(7);
        let noise: Vec<V3> = (0..Surface::sphere(4, 1.0, [0.0; 3]).mesh.nodes.len())
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let mut worst = 0.0f64;
        let bases = [Surface::sphere(4, 1.0, [0.0; 3]), ellipsoid()];
        for (base, points) in bases
            .iter()
            .flat_map(|b| [(b, FarPoints::Centre), (b, FarPoints::Gauss)])
        {
            let b0 = OwnBlocks::new(std::slice::from_ref(base), near, points, true);
            let s0 = body_shape(base, &IDENTITY);
            for eps in [1e-5, 1e-4, 1e-3] {
                let cases: [(&str, Surface); 4] = [
                    (
                        "strain",
                        moved(base, |_, x| [(1.0 + eps) * x[0], (1.0 - eps) * x[1], x[2]]),
                    ),
                    ("shear", moved(base, |_, x| [x[0] + eps * x[2], x[1], x[2]])),
                    (
                        "bend",
                        moved(base, |_, x| {
                            [x[0], x[1], x[2] + eps * (x[0] * x[0] - x[1] * x[1])]
                        }),
                    ),
                    ("noise", moved(base, |k, x| add(x, scale(noise[k], eps)))),
                ];
                for (name, s) in cases {
                    let b = OwnBlocks::new(std::slice::from_ref(&s), near, points, true);
                    let change = shape_change(&s.mesh, &s0, &body_shape(&s, &IDENTITY));
                    let ratio = block_change(&b, &b0) / change;
                    println!(
                        "{points:?} {name} {eps:e}: shape change {change:.3e}, ratio {ratio:.3}"
                    );
                    worst = worst.max(ratio);
                }
            }
        }
        assert!(worst <= OWN_BLOCK_SENSITIVITY, "worst ratio {worst}");
        assert!(worst > 0.5 * OWN_BLOCK_SENSITIVITY, "worst ratio {worst}");
    }

    /// A rotation about a unit axis (Rodrigues).
    fn rotation(axis: V3, angle: f64) -> M3 {
        let (s, c) = angle.sin_cos();
        std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                let k = [
                    [0.0, -axis[2], axis[1]],
                    [axis[2], 0.0, -axis[0]],
                    [-axis[1], axis[0], 0.0],
                ];
                let kk: f64 = (0..3).map(|m| k[i][m] * k[m][j]).sum();
                IDENTITY[i][j] + s * k[i][j] + (1.0 - c) * kk
            })
        })
    }

    /// The blocks of a cell turned, moved and scaled are the first blocks turned: reusing them
    /// gives the blocks computed anew, to rounding, without any quadrature.
    #[test]
    fn a_turned_moved_scaled_cell_reuses_its_blocks_exactly() {
        let near = NearSingular::default();
        let first = ellipsoid();
        let f0 = rotation([0.6, 0.0, 0.8], 0.4);
        let f1 = rotation([0.0, 0.6, 0.8], -1.1);
        // The same body shape in two orientations: world = R (body) scaled, moved.
        let place = |r: &M3, a: f64, c: V3| {
            moved(&first, |_, x| {
                add(c, scale(crate::geometry::vec3::matvec(r, x), a))
            })
        };
        let (s0, s1) = (place(&f0, 1.0, [0.0; 3]), place(&f1, 2.5, [3.0, -1.0, 7.0]));
        let s1 = Surface::new(s1.mesh, [3.0, -1.0, 7.0]);
        let b0 = OwnBlocks::reusing(&[s0], &[f0], near, FarPoints::Centre, true, None, 1e-9);
        let again = |frame: M3, tolerance: f64| {
            let s = std::slice::from_ref(&s1);
            OwnBlocks::reusing(
                s,
                &[frame],
                near,
                FarPoints::Centre,
                true,
                Some(&b0),
                tolerance,
            )
        };
        let b1 = again(f1, 1e-9);
        assert_eq!(b1.computed, 0);
        let fresh = OwnBlocks::new(std::slice::from_ref(&s1), near, FarPoints::Centre, true);
        assert_eq!(fresh.computed, 1);
        let err = block_change(&b1, &fresh);
        assert!(err < 1e-11, "{err:e}");
        // A wrong frame makes the shapes differ, so the blocks are computed, not misused.
        let wrong = again(f0, 1e-3);
        assert_eq!(wrong.computed, 1);
        assert!(block_change(&wrong, &fresh) < 1e-11);
    }

    /// Reuse happens exactly when the shape change is within the tolerance, from an earlier
    /// geometry or from another cell of this one, and the reused blocks are then within
    /// [`OWN_BLOCK_SENSITIVITY`] times the tolerance of the exact ones.
    #[test]
    fn blocks_are_reused_within_the_tolerance_only() {
        let near = NearSingular::default();
        let tol = 1e-4;
        let base = ellipsoid();
        let strained = |eps: f64, c: V3| {
            let s = moved(&base, |_, x| {
                add(c, [(1.0 + eps) * x[0], x[1], (1.0 - eps) * x[2]])
            });
            Surface::new(s.mesh, c)
        };
        let frames = [IDENTITY; 3];
        // Three cells: two of one shape, one strained beyond the tolerance.
        let first = [
            strained(0.0, [0.0; 3]),
            strained(0.0, [5.0, 0.0, 0.0]),
            strained(4e-4, [0.0, 5.0, 0.0]),
        ];
        let b0 = OwnBlocks::reusing(&first, &frames, near, FarPoints::Centre, true, None, tol);
        assert_eq!(b0.computed, 2, "the second cell shares the first's blocks");
        // Then each cell strained a little more: within the tolerance for the first two
        // (a change of about 2 eps), beyond it for the third.
        let next = [
            strained(3e-5, [0.0; 3]),
            strained(4.5e-5, [5.0, 0.0, 0.0]),
            strained(5e-4, [0.0, 5.0, 0.0]),
        ];
        let after = |tolerance: f64| {
            OwnBlocks::reusing(
                &next,
                &frames,
                near,
                FarPoints::Centre,
                true,
                Some(&b0),
                tolerance,
            )
        };
        let b1 = after(tol);
        assert_eq!(b1.computed, 1);
        let fresh = OwnBlocks::new(&next, near, FarPoints::Centre, true);
        for c in 0..3 {
            let pick = |b: &OwnBlocks| OwnBlocks {
                cells: vec![b.cells[c].clone()],
                computed: 0,
            };
            let err = block_change(&pick(&b1), &pick(&fresh));
            assert!(err <= OWN_BLOCK_SENSITIVITY * tol, "cell {c}: {err:e}");
            assert_eq!(err == 0.0, c == 2, "cell {c}: {err:e}");
        }
        // Without reuse everything is computed.
        assert_eq!(after(0.0).computed, 3);
    }
}
