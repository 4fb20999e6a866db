//! Kernel-independent translation operators (Ying, Biros & Zorin 2004), precomputed on a
//! reference box of half-width 1 and cached per (kernel, order, M2L tolerance).
//!
//! Surfaces are the `n = 6 (p - 1)^2 + 2` grid points on the surface of the cube `[-1, 1]^3`
//! with `p` points per edge, scaled by `r_ue = r_dc = 1.05` (upward equivalent, downward check)
//! and `r_uc = r_de = 2.95` (upward check, downward equivalent).
//!
//! Level scaling: the equivalent kernel `E` is translation invariant and homogeneous per source
//! component, `E(w a, w b)[:, c] = w^deg_c E(a, b)[:, c]`. Storing the *normalised* density
//! `d~_c = w^(deg_c + 1) d_c` of a box of half-width `w`, the field is `E(w a, w b) d =
//! w^-1 E(a, b) d~`, so one set of reference operators serves every level:
//! - P2M: `d~ = w * UC2UE * u_check` (`UC2UE = pinv(E(r_uc S, r_ue S))`);
//! - M2M (child octant `o`): `d~_parent += 2 UC2UE E(2 r_uc S - o, r_ue S) d~_child`;
//! - M2L (offset `k` in box widths): `u~_check += E(r_dc S, 2 k + r_ue S) d~_source`, with the
//!   downward density `d~ = DC2DE u~` and `u~ = w * u_check` for P2L contributions;
//! - L2L: `d~_child += (1/2) DC2DE E((o + r_dc S) / 2, r_de S) d~_parent`.
//!
//! A kernel whose target component `i` carries an extra degree `shift_i` (a pressure output:
//! `E(w a, w b)[i, c] = w^(deg_c - shift_i) E(a, b)[i, c]`) uses `u~_i = w^(1 + shift_i) u_i`,
//! and the factors `2` (M2M) and `1/2` (L2L) become `2^(1 + shift_i)` and `2^-(1 + shift_i)`
//! on the rows of component `i` ([`Operators::build_shifted`]).

use crate::kernel::{Kernel, Sources, Targets};
use faer::{linalg::matmul::matmul, Accum, Mat, Par};
use rayon::prelude::*;
use std::collections::HashMap;
use std::ops::Range;
use std::sync::{Arc, Mutex, OnceLock};

/// Radius of the upward equivalent and downward check surfaces.
pub const R_INNER: f64 = 1.05;
/// Radius of the upward check and downward equivalent surfaces.
pub const R_OUTER: f64 = 2.95;

/// Unit cube surface grid with `p` points per edge (`p >= 2`).
pub fn surface(p: usize) -> Vec<[f64; 3]> {
    let mut pts = Vec::new();
    let c = |i: usize| -1.0 + 2.0 * i as f64 / (p - 1) as f64;
    for i in 0..p {
        for j in 0..p {
            for k in 0..p {
                if i == 0 || j == 0 || k == 0 || i == p - 1 || j == p - 1 || k == p - 1 {
                    pts.push([c(i), c(j), c(k)]);
                }
            }
        }
    }
    pts
}

fn soa(pts: &[[f64; 3]], scale: f64, shift: [f64; 3]) -> [Vec<f64>; 3] {
    std::array::from_fn(|d| pts.iter().map(|p| shift[d] + scale * p[d]).collect())
}

/// Dense matrix of a kernel: row `i * nt + t`, column `c * ns + s`.
pub fn kernel_matrix(k: &dyn Kernel, src: &[Vec<f64>; 3], tgt: &[Vec<f64>; 3]) -> Mat<f64> {
    let ns = src[0].len();
    let nt = tgt[0].len();
    let (sd, td) = (k.source_dim(), k.target_dim());
    let mut m = Mat::<f64>::zeros(td * nt, sd * ns);
    let cols: Vec<Vec<f64>> = (0..sd * ns)
        .into_par_iter()
        .map(|col| {
            let (c, s) = (col / ns, col % ns);
            let mut q = vec![0.0; sd];
            q[c] = 1.0;
            let src = Sources {
                x: &src[0][s..s + 1],
                y: &src[1][s..s + 1],
                z: &src[2][s..s + 1],
                q: &q,
            };
            let t = Targets {
                x: &tgt[0],
                y: &tgt[1],
                z: &tgt[2],
            };
            let mut out = vec![0.0; td * nt];
            k.p2p(&src, &t, &mut out);
            out
        })
        .collect();
    for (j, col) in cols.iter().enumerate() {
        m.col_as_slice_mut(j).copy_from_slice(col);
    }
    m
}

/// Pseudo-inverse by thin SVD, dropping singular values below `rel * sigma_max`.
pub fn pinv(a: &Mat<f64>, rel: f64) -> Mat<f64> {
    let svd = a.thin_svd().expect("SVD did not converge");
    let (u, s, v) = (svd.U(), svd.S().column_vector(), svd.V());
    let smax = s[0];
    let r = (0..s.nrows()).filter(|&i| s[i] > rel * smax).count();
    // V_r diag(1/s) U_r^T
    let mut vs = Mat::<f64>::zeros(v.nrows(), r);
    for j in 0..r {
        for i in 0..v.nrows() {
            vs[(i, j)] = v[(i, j)] / s[j];
        }
    }
    let mut out = Mat::<f64>::zeros(v.nrows(), u.nrows());
    matmul(
        &mut out,
        Accum::Replace,
        &vs,
        u.subcols(0, r).transpose(),
        1.0,
        Par::rayon(0),
    );
    out
}

/// Groups of `(target components, source components)` that a kernel couples: the connected
/// components of its nonzero `(i, c)` blocks, probed at three generic points (the wall's
/// equivalent kernel: the Stokes part and two Laplace channels).
pub fn coupled_blocks(e: &dyn Kernel) -> Vec<(Vec<usize>, Vec<usize>)> {
    let (sd, td) = (e.source_dim(), e.target_dim());
    let probe: [Vec<f64>; 3] = [
        vec![0.31, 2.13, -1.37],
        vec![0.72, -0.41, 1.74],
        vec![-1.93, 0.62, 2.25],
    ];
    // Union-find over target components 0..td and source components td..td+sd.
    let mut parent: Vec<usize> = (0..td + sd).collect();
    fn root(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            i = p[i];
        }
        i
    }
    for c in 0..sd {
        let mut q = vec![0.0; sd];
        q[c] = 1.0;
        let mut out = vec![0.0; td * 3];
        e.p2p(
            &Sources {
                x: &[0.0],
                y: &[0.0],
                z: &[0.0],
                q: &q,
            },
            &Targets {
                x: &probe[0],
                y: &probe[1],
                z: &probe[2],
            },
            &mut out,
        );
        for i in 0..td {
            if out[3 * i..3 * i + 3].iter().any(|v| *v != 0.0) {
                let (a, b) = (root(&mut parent, i), root(&mut parent, td + c));
                parent[a] = b;
            }
        }
    }
    let mut groups: Vec<(usize, Vec<usize>, Vec<usize>)> = Vec::new();
    for k in 0..td + sd {
        let r = root(&mut parent, k);
        let g = match groups.iter().position(|g| g.0 == r) {
            Some(g) => g,
            None => {
                groups.push((r, Vec::new(), Vec::new()));
                groups.len() - 1
            }
        };
        if k < td {
            groups[g].1.push(k);
        } else {
            groups[g].2.push(k - td);
        }
    }
    groups.into_iter().map(|g| (g.1, g.2)).collect()
}

/// A translation operator that is block diagonal in components (the wall's equivalent kernel
/// couples its Stokes part and its Laplace channels with nothing else): the nonzero blocks
/// `(first row, first column, block)`, applied block by block (at order 11 the wall's M2M is
/// 18 of 36 `n x n` blocks).
pub struct BlockOp {
    /// Rows of the whole operator.
    pub nrows: usize,
    /// Columns of the whole operator.
    pub ncols: usize,
    /// The blocks.
    pub parts: Vec<(usize, usize, Mat<f64>)>,
}

impl BlockOp {
    /// [`pinv`] of a kernel matrix one coupled block `rows[b] x cols[b]` at a time, each with
    /// its own cutoff (one range pair: the whole matrix). The blocks a kernel does not couple
    /// stay exactly zero (one SVD of the whole matrix mixes them at round-off times the
    /// condition number), and the SVDs are of blocks (setup of the wall operators at order 10:
    /// 16 s against 28 s).
    pub fn pinv(a: &Mat<f64>, rows: &[Range<usize>], cols: &[Range<usize>], rel: f64) -> BlockOp {
        let parts = if rows.len() <= 1 {
            vec![(0, 0, pinv(a, rel))]
        } else {
            rows.iter()
                .zip(cols)
                .map(|(r, c)| {
                    let sub = a.as_ref().submatrix(r.start, c.start, r.len(), c.len());
                    (c.start, r.start, pinv(&sub.to_owned(), rel))
                })
                .collect()
        };
        BlockOp {
            nrows: a.ncols(),
            ncols: a.nrows(),
            parts,
        }
    }

    /// `self * k` for a kernel matrix `k` with the transposed block pattern: square blocks on
    /// this operator's rows (M2M = UC2UE K, L2L = DC2DE K).
    pub fn times(&self, k: &Mat<f64>) -> BlockOp {
        let parts = self
            .parts
            .iter()
            .map(|(r0, c0, p)| {
                let kb = k.as_ref().submatrix(*c0, *r0, p.ncols(), p.nrows());
                (*r0, *r0, mul(p.as_ref(), kb, Par::rayon(0)))
            })
            .collect();
        BlockOp {
            nrows: self.nrows,
            ncols: k.ncols(),
            parts,
        }
    }
}

/// `a * b`.
pub fn mul(a: faer::MatRef<'_, f64>, b: faer::MatRef<'_, f64>, par: Par) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(a.nrows(), b.ncols());
    matmul(&mut out, Accum::Replace, a, b, 1.0, par);
    out
}

/// How M2L is applied.
///
/// SVD compression of the 316 M2L matrices (a shared basis from the stacked matrices, as in
/// Fong & Darve 2009 / exafmm-t) was measured first: for the Stokes kernels at 6 or more digits
/// the ranks came out above 95% of full (456 x 607 of 456 x 608 at order 6), so it saved no
/// work and cost seconds of setup. The dense matrices are used instead while they fit in
/// [`DENSE_M2L_BYTES`]; beyond that (high orders) M2L is evaluated on the fly with the fast
/// P2P kernel, which needs no storage.
pub enum M2l {
    /// FFT on the surface lattice (default): see [`crate::fft`].
    Fft(crate::fft::FftM2l),
    /// `u~_check += K_k d~_source`, `K_k = E(r_dc S, 2 k + r_ue S)` indexed by
    /// [`crate::tree::offset_index`] (None for adjacent offsets); applied as one matrix product
    /// per offset over all (source, target) pairs with that offset.
    Dense(Vec<Option<Mat<f64>>>),
    /// Kernel evaluations between the two surfaces for every pair.
    OnTheFly,
}

/// M2L method requested when building operators.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum M2lMethod {
    /// FFT on the surface lattice.
    Fft,
    /// Dense matrices per offset (on the fly when they would exceed [`DENSE_M2L_BYTES`]).
    Dense,
}

impl M2lMethod {
    /// The method for an order: dense matrices up to order 4, FFT above. Since the FFT groups
    /// each chunk's interactions by offset it is the faster from order 5 on (wall Stokeslet,
    /// 1e5 cube points: order 5 0.88 vs 0.95 s, 6 1.12 vs 1.62 s, 7 1.51 vs 2.43 s; free,
    /// 1e6 points, order 5: 15.6 vs 16.8 s; 200 cells at order 6: 0.20 vs 0.28 s) and needs a
    /// third to a fifth of the memory below 1e6 points (order 7: 0.38 vs 1.63 GB; at 1e6 and
    /// order 5 it is 1.4 vs 0.7 GB). `LEUKO_FMM_M2L=dense|fft` overrides (a benchmarking knob).
    pub fn for_order(order: usize) -> M2lMethod {
        match std::env::var("LEUKO_FMM_M2L").as_deref() {
            Ok("dense") => M2lMethod::Dense,
            Ok("fft") => M2lMethod::Fft,
            _ if order <= 4 => M2lMethod::Dense,
            _ => M2lMethod::Fft,
        }
    }
}

/// Memory limit for the dense M2L matrices of one operator set.
pub const DENSE_M2L_BYTES: usize = 2_800_000_000;

/// The precomputed operators of one (kernel, order).
pub struct Operators {
    /// Points per edge.
    pub order: usize,
    /// Unit surface grid.
    pub surf: Vec<[f64; 3]>,
    /// Equivalent kernel source dim.
    pub sd: usize,
    /// Equivalent kernel target dim.
    pub td: usize,
    /// Homogeneity degree of each equivalent-density component.
    pub degrees: Vec<i32>,
    /// Extra degree of each target component: `E(w a, w b)[i, c] = w^(deg_c - shift_i)
    /// E(a, b)[i, c]` (0 for velocities, 1 for a pressure output); the normalised check
    /// potential of component `i` of a box of half-width `w` is `w^(1 + shift_i) u_i`.
    pub target_shifts: Vec<i32>,
    /// `pinv(E(r_uc S, r_ue S))`.
    pub uc2ue: BlockOp,
    /// `pinv(E(r_dc S, r_de S))`.
    pub dc2de: BlockOp,
    /// M2M per child octant (bit d set: child on the + side of axis d).
    pub m2m: Vec<BlockOp>,
    /// L2L per child octant.
    pub l2l: Vec<BlockOp>,
    /// M2L.
    pub m2l: M2l,
}

impl Operators {
    /// Number of surface points.
    pub fn n(&self) -> usize {
        self.surf.len()
    }
    /// Length of an equivalent density vector.
    pub fn me(&self) -> usize {
        self.sd * self.n()
    }
    /// Length of a check potential vector.
    pub fn mc(&self) -> usize {
        self.td * self.n()
    }

    /// Build all operators for the equivalent kernel `e` (degrees per source component).
    pub fn build(e: &dyn Kernel, degrees: &[i32], order: usize, method: M2lMethod) -> Operators {
        Self::build_shifted(e, degrees, &vec![0; e.target_dim()], order, method)
    }

    /// [`Operators::build`] for a kernel whose target components scale differently
    /// (`target_shifts`, see [`Operators::target_shifts`]).
    pub fn build_shifted(
        e: &dyn Kernel,
        degrees: &[i32],
        target_shifts: &[i32],
        order: usize,
        method: M2lMethod,
    ) -> Operators {
        assert_eq!(target_shifts.len(), e.target_dim());
        let _span = tracing::info_span!("precompute_operators", order).entered();
        let surf = surface(order);
        let (sd, td) = (e.source_dim(), e.target_dim());
        let pinv_eps: f64 = std::env::var("FMM_PINV")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1e-10);
        let z = [0.0; 3];
        let nsurf = surf.len();
        // Multiply the rows of target component i by base^(1 + shift_i).
        let scale_rows = |k: &mut Mat<f64>, base: f64| {
            for (i, &sh) in target_shifts.iter().enumerate() {
                let f = base.powi(1 + sh);
                for r in i * nsurf..(i + 1) * nsurf {
                    for c in 0..k.ncols() {
                        k[(r, c)] *= f;
                    }
                }
            }
        };
        // Row ranges of each coupled block: check (target) and equivalent (source) components
        // times the surface points.
        let blocks = coupled_blocks(e);
        let span = |comps: &[usize]| {
            assert!(
                comps.windows(2).all(|w| w[1] == w[0] + 1),
                "a coupled block's components must be consecutive"
            );
            comps[0] * nsurf..(comps[comps.len() - 1] + 1) * nsurf
        };
        let chk_rows: Vec<_> = blocks.iter().map(|b| span(&b.0)).collect();
        let eq_rows: Vec<_> = blocks.iter().map(|b| span(&b.1)).collect();
        let uc2ue = BlockOp::pinv(
            &kernel_matrix(e, &soa(&surf, R_INNER, z), &soa(&surf, R_OUTER, z)),
            &chk_rows,
            &eq_rows,
            pinv_eps,
        );
        let dc2de = BlockOp::pinv(
            &kernel_matrix(e, &soa(&surf, R_OUTER, z), &soa(&surf, R_INNER, z)),
            &chk_rows,
            &eq_rows,
            pinv_eps,
        );
        let oct = |o: usize| -> [f64; 3] {
            std::array::from_fn(|d| if (o >> d) & 1 == 1 { 1.0 } else { -1.0 })
        };
        let mut m2m = Vec::new();
        let mut l2l = Vec::new();
        for o in 0..8 {
            let c = oct(o);
            // M2M: check points 2 r_uc S - o relative to the child (child half-width units).
            let chk = soa(&surf, 2.0 * R_OUTER, [-c[0], -c[1], -c[2]]);
            let mut k = kernel_matrix(e, &soa(&surf, R_INNER, z), &chk);
            scale_rows(&mut k, 2.0);
            m2m.push(uc2ue.times(&k));
            // L2L: child check points (o + r_dc S) / 2 in parent units.
            let chk = soa(&surf, 0.5 * R_INNER, [0.5 * c[0], 0.5 * c[1], 0.5 * c[2]]);
            let mut k = kernel_matrix(e, &soa(&surf, R_OUTER, z), &chk);
            scale_rows(&mut k, 0.5);
            l2l.push(dc2de.times(&k));
        }
        let m2l = match method {
            M2lMethod::Fft => M2l::Fft(crate::fft::FftM2l::new(e, &surf, order, R_INNER)),
            M2lMethod::Dense => build_m2l(e, &surf),
        };
        Operators {
            order,
            surf,
            sd,
            td,
            degrees: degrees.to_vec(),
            target_shifts: target_shifts.to_vec(),
            uc2ue,
            dc2de,
            m2m,
            l2l,
            m2l,
        }
    }
}

/// All 316 non-adjacent offsets `k in [-3, 3]^3`, `max |k_i| >= 2`.
pub fn m2l_offsets() -> Vec<[i64; 3]> {
    let mut v = Vec::new();
    for a in -3i64..=3 {
        for b in -3i64..=3 {
            for c in -3i64..=3 {
                if a.abs().max(b.abs()).max(c.abs()) >= 2 {
                    v.push([a, b, c]);
                }
            }
        }
    }
    v
}

fn m2l_matrix(e: &dyn Kernel, surf: &[[f64; 3]], k: [i64; 3]) -> Mat<f64> {
    let src = soa(
        surf,
        R_INNER,
        [2.0 * k[0] as f64, 2.0 * k[1] as f64, 2.0 * k[2] as f64],
    );
    kernel_matrix(e, &src, &soa(surf, R_INNER, [0.0; 3]))
}

fn build_m2l(e: &dyn Kernel, surf: &[[f64; 3]]) -> M2l {
    let _span = tracing::info_span!("precompute_m2l").entered();
    let n = surf.len();
    let (sd, td) = (e.source_dim(), e.target_dim());
    let bytes = 316 * sd * td * n * n * 8;
    if bytes > DENSE_M2L_BYTES {
        return M2l::OnTheFly;
    }
    let mut v: Vec<Option<Mat<f64>>> = (0..343).map(|_| None).collect();
    for k in m2l_offsets() {
        v[crate::tree::offset_index(k) as usize] = Some(m2l_matrix(e, surf, k));
    }
    M2l::Dense(v)
}

/// Normalised source equivalent points of an M2L offset `k` (target box at the origin).
pub fn m2l_source_points(surf: &[[f64; 3]], k: [i64; 3]) -> [Vec<f64>; 3] {
    soa(
        surf,
        R_INNER,
        [2.0 * k[0] as f64, 2.0 * k[1] as f64, 2.0 * k[2] as f64],
    )
}

/// Normalised downward check points (target box at the origin).
pub fn m2l_check_points(surf: &[[f64; 3]]) -> [Vec<f64>; 3] {
    soa(surf, R_INNER, [0.0; 3])
}

type Key = (&'static str, usize, M2lMethod);
static CACHE: OnceLock<Mutex<HashMap<Key, Arc<Operators>>>> = OnceLock::new();

/// Cached operators for a named equivalent kernel.
pub fn cached(
    name: &'static str,
    e: &dyn Kernel,
    degrees: &[i32],
    order: usize,
    method: M2lMethod,
) -> Arc<Operators> {
    cached_shifted(name, e, degrees, &vec![0; e.target_dim()], order, method)
}

/// [`cached`] with per-target-component shifts ([`Operators::build_shifted`]).
pub fn cached_shifted(
    name: &'static str,
    e: &dyn Kernel,
    degrees: &[i32],
    target_shifts: &[i32],
    order: usize,
    method: M2lMethod,
) -> Arc<Operators> {
    let key = (name, order, method);
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(op) = cache.lock().unwrap().get(&key) {
        return op.clone();
    }
    let op = Arc::new(Operators::build_shifted(
        e,
        degrees,
        target_shifts,
        order,
        method,
    ));
    cache.lock().unwrap().insert(key, op.clone());
    op
}
