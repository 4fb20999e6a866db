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
//!   from one quadrature pass ([`OwnBlocks`]).
//! - `A_te - P_te`: elements of other cells within `ratio` element radii of a target (or of its
//!   wall image), and elements of the target's own cell within `ratio` element radii of its
//!   wall image, where the point rule is not accurate: adaptive quadrature minus point rule
//!   (of the image part alone for the own cell). `A` uses the dense operator's refinement rule
//!   (`near`), so the two operators agree on these pairs.
//!
//! Everything but the FMM evaluation is assembled once per geometry and reused for every
//! GMRES iteration; so is the FMM plan (tree, lists, operators). Products may ask for fewer
//! FMM digits ([`LinearOperator::apply_within`], inexact GMRES).

use super::{
    integrate_element, integrate_element_cached, integrate_image, integrate_singular,
    DenseOperator, LinearOperator, NearSingular, Pieces, Surface,
};
use crate::geometry::vec3::{dist, mirror, V3};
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
}

impl FarFieldOptions {
    /// Digits matched to a GMRES tolerance: no more than the solve can use.
    pub fn for_tolerance(tol: f64, points: FarPoints, near: NearSingular) -> FarFieldOptions {
        FarFieldOptions {
            digits: ((-tol.log10()).ceil() as u32).clamp(2, 10),
            points,
            correction_ratio: match points {
                FarPoints::Gauss => near.ratio,
                FarPoints::Centre => 3.0 * near.ratio,
            },
        }
    }
}

/// One element's source points: `(position, normal, weight)`.
fn element_points(s: &Surface, e: usize, points: FarPoints) -> Vec<(V3, V3, f64)> {
    let g = &s.elements[e];
    match points {
        FarPoints::Gauss => (0..9)
            .map(|q| (g.points[q], g.normals[q], g.weights[q]))
            .collect(),
        FarPoints::Centre => vec![(g.centre, g.normal, g.area)],
    }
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
    pts: &[(V3, V3, f64)],
    skip_coincident: bool,
) -> [[f64; 3]; 3] {
    let mut b = [[0.0; 3]; 3];
    for &(y, n, w) in pts {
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

/// The near correction `A - P` of one element `e` of `s` at the target `(x, nx)`, for the parts
/// of the kernel that are near: the free part if the element is within `ratio` element radii of
/// the target (`direct`), the wall image part if it is within them of the mirrored target
/// (`image`). A part that is not near is left to the FMM's point rule, as for any far pair:
/// correcting the whole Blake kernel whenever one part was near evaluated the costly image
/// kernel 10 times per block for pairs whose image is far (most near pairs between cells).
/// `A` is the dense operator's quadrature (`near`), refined by the distance to the target or
/// to its mirror (the image of `y` is as far from `x` as `y` is from the mirrored target).
#[allow(clippy::too_many_arguments)]
fn near_correction(
    layer: Layer,
    s: &Surface,
    e: usize,
    (x, nx): (V3, V3),
    (direct, image): (bool, bool),
    near: NearSingular,
    points: FarPoints,
    skip_coincident: bool,
) -> [[f64; 3]; 3] {
    let g = &s.elements[e];
    let pts = element_points(s, e, points);
    let mut c = [[0.0; 3]; 3];
    let mut add = |a: [[f64; 3]; 3], p: [[f64; 3]; 3]| {
        for j in 0..3 {
            for i in 0..3 {
                c[j][i] += a[j][i] - p[j][i];
            }
        }
    };
    if direct {
        let free = |y, ny| layer.kernel(Domain::FreeSpace, x, nx, y, ny);
        let a = integrate_element(&s.mesh, e, g, x, Domain::FreeSpace, near, &free);
        add(a, point_block(free, x, &pts, skip_coincident));
    }
    if image {
        let img = |y, ny| layer.image_kernel(x, nx, y, ny);
        let a = integrate_image(&s.mesh, e, g, x, near, &img);
        add(a, point_block(img, x, &pts, skip_coincident));
    }
    c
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
                            BlockPair(kd.map(|r| r.map(|v| v * w)), ka.map(|r| r.map(|v| v * w)))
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

/// Every cell's exact free-space self-interaction for the mobility and traction operators of
/// one geometry, computed in one pass (`self_interaction`) and handed to
/// [`FmmOperator::build_with`] one layer at a time: the traction operator of a step reuses the
/// quadrature of its mobility operator.
pub struct OwnBlocks {
    double: Option<Vec<Vec<f64>>>,
    adjoint: Option<Vec<Vec<f64>>>,
}

impl OwnBlocks {
    /// The blocks of `1/2 - K`, and of `1/2 + K'` too if `adjoint`.
    pub fn new(surfaces: &[Surface], near: NearSingular, adjoint: bool) -> OwnBlocks {
        let _span = tracing::info_span!("own_blocks", adjoint).entered();
        let (double, adj): (Vec<_>, Vec<_>) = surfaces
            .par_iter()
            .map(|s| self_interaction(s, near, true, adjoint))
            .unzip();
        OwnBlocks {
            double: double.into_iter().collect(),
            adjoint: adj.into_iter().collect(),
        }
    }

    /// The blocks of `layer`, if held (each layer's are handed out once).
    pub fn take(&mut self, layer: Layer) -> Option<Vec<Vec<f64>>> {
        match layer {
            Layer::Double => self.double.take(),
            Layer::Adjoint => self.adjoint.take(),
        }
    }
}

/// What a caller already has for the geometry of an [`FmmOperator`], or for a nearby one.
#[derive(Default)]
pub struct Prior {
    /// The cells' exact self-interactions of this layer ([`OwnBlocks::take`]); computed if
    /// `None`.
    pub own: Option<Vec<Vec<f64>>>,
    /// The FMM order accepted on a nearby geometry (the previous time step's): the order check
    /// starts there instead of below the table ([`CheckedFmm::starting_at`]).
    pub order: Option<usize>,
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
    /// Per cell: first element and the dense block `B_c` (row-major, `3 n_c` square).
    blocks: Vec<(usize, usize, Vec<f64>)>,
    /// Near corrections in CSR form over target elements: `(source element, A - P)`.
    near_start: Vec<usize>,
    near: Vec<(u32, [[f64; 3]; 3])>,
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
        prior: Prior,
    ) -> Result<FmmOperator, String> {
        let _span = tracing::info_span!("fmm_operator_setup", layer = ?layer).entered();
        let sign = layer.sign();
        let t0 = std::time::Instant::now();
        let mut off = vec![0usize];
        for s in surfaces {
            off.push(off.last().unwrap() + s.len());
        }
        let ne = *off.last().unwrap();
        let owner: Vec<(usize, usize)> = surfaces
            .iter()
            .enumerate()
            .flat_map(|(c, s)| (0..s.len()).map(move |e| (c, e)))
            .collect();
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
        // taken back. The cell's own wall image is smooth on it: the FMM's point rule carries
        // it, with near corrections below where the image comes close (a cell near the wall).
        let own = prior.own.unwrap_or_else(|| {
            surfaces
                .par_iter()
                .map(|s| {
                    let (d, a) =
                        self_interaction(s, near, layer == Layer::Double, layer == Layer::Adjoint);
                    d.or(a).unwrap()
                })
                .collect()
        });
        if own.len() != surfaces.len() {
            return Err(format!(
                "{} own-cell blocks for {} cells",
                own.len(),
                surfaces.len()
            ));
        }
        let blocks = surfaces
            .par_iter()
            .zip(own)
            .enumerate()
            .map(|(c, (s, mut b))| {
                let m = 3 * s.len();
                let pts: Vec<Vec<(V3, V3, f64)>> = (0..s.len())
                    .map(|e| element_points(s, e, opts.points))
                    .collect();
                for t in 0..s.len() {
                    let (x, nx) = (s.elements[t].centre, s.elements[t].normal);
                    for (e, p) in pts.iter().enumerate() {
                        let free = |y, ny| layer.kernel(Domain::FreeSpace, x, nx, y, ny);
                        let mut pb = point_block(free, x, p, true);
                        if domain == Domain::Wall {
                            // The FMM drops a coincident pair whole, its image too: put the
                            // image back here.
                            for &(y, ny, w) in p.iter().filter(|q| q.0 == x) {
                                let k = layer.image_kernel(x, nx, y, ny);
                                for j in 0..3 {
                                    for i in 0..3 {
                                        pb[j][i] -= w * k[j][i];
                                    }
                                }
                            }
                        }
                        for j in 0..3 {
                            for i in 0..3 {
                                b[(3 * t + j) * m + 3 * e + i] -= sign * pb[j][i];
                            }
                        }
                    }
                }
                (off[c], s.len(), b)
            })
            .collect();

        let t_blocks = t0.elapsed().as_secs_f64() - t_fmm;
        // Cross-cell near corrections.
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
        let rows: Vec<Vec<(u32, [[f64; 3]; 3])>> = owner
            .par_iter()
            .map(|&(ct, et)| {
                let x = surfaces[ct].elements[et].centre;
                let nx = surfaces[ct].elements[et].normal;
                let xi = mirror(x);
                let mut row = Vec::new();
                for (cs, s) in surfaces.iter().enumerate() {
                    // The free part of a target's own cell is in the cell's block; its image
                    // is corrected where it comes close (a cell near the wall).
                    let own = cs == ct;
                    if own && domain == Domain::FreeSpace {
                        continue;
                    }
                    let reach = bounds[cs] + ratio * rho_max[cs];
                    let d = match domain {
                        Domain::FreeSpace => dist(x, s.centre),
                        Domain::Wall => dist(x, s.centre).min(dist(xi, s.centre)),
                    };
                    if d >= reach {
                        continue;
                    }
                    for (e, g) in s.elements.iter().enumerate() {
                        let direct = !own && dist(x, g.centre) < ratio * g.radius;
                        let image = domain == Domain::Wall && dist(xi, g.centre) < ratio * g.radius;
                        if !direct && !image {
                            continue;
                        }
                        let c = near_correction(
                            layer,
                            s,
                            e,
                            (x, nx),
                            (direct, image),
                            near,
                            opts.points,
                            !own,
                        );
                        row.push(((off[cs] + e) as u32, c));
                    }
                }
                row
            })
            .collect();
        let mut near_start = vec![0];
        let mut near_list = Vec::new();
        for r in rows {
            near_list.extend(r);
            near_start.push(near_list.len());
        }
        tracing::debug!(
            fmm_plan_s = t_fmm,
            self_blocks_s = t_blocks,
            near_s = t0.elapsed().as_secs_f64() - t_fmm - t_blocks,
            near_blocks = near_list.len(),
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
            near_start,
            near: near_list,
        })
    }

    /// The FMM order in use (after the first product's check, the accepted one).
    pub fn order(&self) -> usize {
        self.fmm.order()
    }

    /// Number of near-correction blocks (a measure of the near-field cost).
    pub fn near_blocks(&self) -> usize {
        self.near.len()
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
            for (s, c) in &self.near[self.near_start[t]..self.near_start[t + 1]] {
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
        for (first, len, _) in &self.blocks {
            let (_, tail) = rest.split_at_mut(3 * first - done);
            let (mine, tail) = tail.split_at_mut(3 * len);
            chunks.push(mine);
            rest = tail;
            done = 3 * (first + len);
        }
        chunks
            .into_par_iter()
            .zip(&self.blocks)
            .for_each(|(yc, (first, len, b))| {
                let xc = &x[3 * first..3 * (first + len)];
                for (r, yr) in yc.iter_mut().enumerate() {
                    *yr += super::operator::dot(&b[r * 3 * len..(r + 1) * 3 * len], xc);
                }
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
