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
//! From [`FACTORED_MIN_ORDER`] on the pseudo-inverses are kept as factors, `UC2UE = V W` with
//! `W = S^-1 U^T` ([`Factored`]): a translation is stored in rank space (`W E(..)`), the
//! children's contributions are summed there, and `V` is applied once per box; formed, their
//! round-off held free-space errors near 2e-9 at any order.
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

/// Pseudo-inverse by thin SVD, dropping singular values below `rel * sigma_max`, as its two
/// factors `(diag(1/s) U_r^T, V_r)` ([`Factored`]).
pub fn pinv_factors(a: &Mat<f64>, rel: f64) -> (Mat<f64>, Mat<f64>) {
    let svd = a.thin_svd().expect("SVD did not converge");
    let smax = svd.S().column_vector()[0];
    svd_factors(&svd, rel * smax)
}

/// `(diag(1/s) U_r^T, V_r)` of an SVD, over the singular values above `cut`.
fn svd_factors(svd: &faer::linalg::solvers::Svd<f64>, cut: f64) -> (Mat<f64>, Mat<f64>) {
    let (u, s, v) = (svd.U(), svd.S().column_vector(), svd.V());
    let r = (0..s.nrows()).filter(|&i| s[i] > cut).count();
    let w = Mat::<f64>::from_fn(r, u.nrows(), |i, j| u[(j, i)] / s[i]);
    (w, v.subcols(0, r).to_owned())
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

/// [`coupled_blocks`] as component ranges `(target components, source components)`; each
/// block's components are consecutive (asserted).
pub fn coupled_ranges(e: &dyn Kernel) -> Vec<(Range<usize>, Range<usize>)> {
    let range = |comps: &[usize]| {
        assert!(
            comps.windows(2).all(|w| w[1] == w[0] + 1),
            "a coupled block's components must be consecutive"
        );
        comps[0]..comps[comps.len() - 1] + 1
    };
    coupled_blocks(e)
        .iter()
        .map(|(t, c)| (range(t), range(c)))
        .collect()
}

/// The character of parity sector `k` at reflection `g`: `(-1)^|k & g|`.
fn parity(k: usize, g: usize) -> f64 {
    if (k & g).count_ones() % 2 == 0 {
        1.0
    } else {
        -1.0
    }
}

/// The eight reflections of the reference box (`g`: bit `d` set flips axis `d`) as they act on
/// a kernel's check values and equivalent densities: the surface permutation `perm[g]`
/// (`x_perm[q] = R x_q`) and a sign per target and per source component, such that `E(R x,
/// R y) = diag(target) E(x, y) diag(source)`. The signs of the three axis reflections are
/// probed at generic points and multiplied for the others, so `g -> (perm, signs)` is a
/// representation of the group.
///
/// Two uses. M2M and L2L of octant `g` are those of octant 0 conjugated by it: with `P` the
/// signed permutation, the child-to-parent kernel is `E_g = P_t E_0 P^T` and the
/// reflection-invariant check-to-equivalent one has `pinv(E) = P pinv(E) P_t^T`, so `M2M_g =
/// P M2M_0 P^T` (likewise L2L; the target signs cancel): octant 0's alone is built and stored,
/// and applied to every octant by reflecting its input and output ([`Reflections::to_octant0`],
/// [`Factored::from_octant0`]; in rank space the rows change sign by sector). And that
/// invariant matrix splits into eight parity sectors ([`Reflections::pinv_factors`]).
pub struct Reflections {
    perm: Vec<Vec<usize>>,
    target: Vec<Vec<f64>>,
    source: Vec<Vec<f64>>,
}

impl Reflections {
    /// The reflections of `e` on `surf`; None when some axis reflection maps the kernel onto
    /// no signed copy of itself (checked at generic points).
    pub fn of(e: &dyn Kernel, surf: &[[f64; 3]]) -> Option<Reflections> {
        let flip = |g: usize, x: [f64; 3]| -> [f64; 3] {
            std::array::from_fn(|d| if (g >> d) & 1 == 1 { -x[d] } else { x[d] })
        };
        // Surface points sit on a grid: index them by their rounded coordinates.
        let p = (((surf.len() - 2) / 6) as f64).sqrt().round() as usize + 1;
        let key = |x: [f64; 3]| -> [i64; 3] {
            std::array::from_fn(|d| ((x[d] + 1.0) * (p - 1) as f64 / 2.0).round() as i64)
        };
        let index: HashMap<[i64; 3], usize> =
            surf.iter().enumerate().map(|(i, x)| (key(*x), i)).collect();
        let perm: Option<Vec<Vec<usize>>> = (0..8)
            .map(|g| {
                surf.iter()
                    .map(|x| index.get(&key(flip(g, *x))).copied())
                    .collect()
            })
            .collect();
        let perm = perm?;
        let src = [[0.31, -0.47, 0.22], [-0.18, 0.35, -0.41]];
        let tgt = [
            [2.13, -1.37, 0.72],
            [-0.41, 1.74, -1.93],
            [0.62, 2.25, 1.38],
        ];
        let soa_of = |pts: &[[f64; 3]], g: usize| -> [Vec<f64>; 3] {
            std::array::from_fn(|d| pts.iter().map(|x| flip(g, *x)[d]).collect())
        };
        let a = kernel_matrix(e, &soa_of(&src, 0), &soa_of(&tgt, 0));
        let (sd, td, ns, nt) = (e.source_dim(), e.target_dim(), src.len(), tgt.len());
        let amax = (0..a.ncols())
            .flat_map(|j| a.col_as_slice(j).iter().map(|v| v.abs()))
            .fold(0.0, f64::max);
        // The largest entry of block (i, c) at the probe points, if the block is nonzero.
        let largest = |i: usize, c: usize| {
            (0..nt)
                .flat_map(|t| (0..ns).map(move |s| (i * nt + t, c * ns + s)))
                .max_by(|x, y| a[*x].abs().total_cmp(&a[*y].abs()))
                .filter(|&rc| a[rc].abs() > 1e-9 * amax)
        };
        let mut target = vec![vec![1.0; td]; 8];
        let mut source = vec![vec![1.0; sd]; 8];
        for axis in 0..3 {
            let g = 1 << axis;
            let b = kernel_matrix(e, &soa_of(&src, g), &soa_of(&tgt, g));
            // Propagate t_i s_c = B / A over the coupled blocks, each block starting at +1.
            let (mut st, mut ss) = (vec![0.0; td], vec![0.0; sd]);
            loop {
                let mut changed = false;
                for i in 0..td {
                    for c in 0..sd {
                        let Some(rc) = largest(i, c) else { continue };
                        let ratio = (b[rc] / a[rc]).signum();
                        if st[i] == 0.0 && ss[c] != 0.0 {
                            st[i] = ratio * ss[c];
                            changed = true;
                        } else if ss[c] == 0.0 && st[i] != 0.0 {
                            ss[c] = ratio * st[i];
                            changed = true;
                        }
                    }
                }
                if !changed {
                    match (0..sd).find(|&c| ss[c] == 0.0) {
                        Some(c) => ss[c] = 1.0,
                        None => break,
                    }
                }
            }
            let st: Vec<f64> = st.iter().map(|&v| if v == 0.0 { 1.0 } else { v }).collect();
            for g in (0..8).filter(|g| (g >> axis) & 1 == 1) {
                for i in 0..td {
                    target[g][i] *= st[i];
                }
                for c in 0..sd {
                    source[g][c] *= ss[c];
                }
            }
        }
        for g in 1..8 {
            let b = kernel_matrix(e, &soa_of(&src, g), &soa_of(&tgt, g));
            let holds = (0..td * nt).all(|r| {
                (0..sd * ns).all(|col| {
                    (b[(r, col)] - target[g][r / nt] * source[g][col / ns] * a[(r, col)]).abs()
                        <= 1e-12 * amax
                })
            });
            if !holds {
                return None;
            }
        }
        Some(Reflections {
            perm,
            target,
            source,
        })
    }

    /// Orthonormal basis of parity sector `k` (the vectors `v` with `rho(g) v = (-1)^|k & g|
    /// v`) of the components `comps` on the surface: sparse columns `(index, value)`, indices
    /// `(component - comps.start) * nsurf + point`.
    fn sector(&self, source: bool, comps: &Range<usize>, k: usize) -> Vec<Vec<(usize, f64)>> {
        let nsurf = self.perm[0].len();
        let signs = if source { &self.source } else { &self.target };
        let mut basis = Vec::new();
        for c in comps.clone() {
            for q in 0..nsurf {
                // One vector per orbit: from its smallest point.
                if (0..8).any(|g| self.perm[g][q] < q) {
                    continue;
                }
                let mut v: Vec<(usize, f64)> = Vec::new();
                for g in 0..8 {
                    let chi = parity(k, g);
                    let i = (c - comps.start) * nsurf + self.perm[g][q];
                    let w = chi * signs[g][c];
                    match v.iter_mut().find(|e| e.0 == i) {
                        Some(e) => e.1 += w,
                        None => v.push((i, w)),
                    }
                }
                v.retain(|e| e.1.abs() > 0.5);
                if !v.is_empty() {
                    let norm = v.iter().map(|e| e.1 * e.1).sum::<f64>().sqrt();
                    v.iter_mut().for_each(|e| e.1 /= norm);
                    basis.push(v);
                }
            }
        }
        basis
    }

    /// Where reflection `g` sends entry `l` (`component * nsurf + point`) of an equivalent
    /// density, and its sign: `P e_l = s e_m`.
    fn map(&self, g: usize, l: usize) -> (usize, f64) {
        let nsurf = self.perm[g].len();
        let (c, q) = (l / nsurf, l % nsurf);
        (c * nsurf + self.perm[g][q], self.source[g][c])
    }

    /// `P^T x` for equivalent densities `x` (columns), the input side of a reflected
    /// translation ([`Factored::from_octant0`]): `(P^T x)_l = s x_m`.
    pub fn to_octant0(&self, g: usize, x: &Mat<f64>) -> Mat<f64> {
        let mut out = Mat::<f64>::zeros(x.nrows(), x.ncols());
        for j in 0..x.ncols() {
            let (src, dst) = (x.col_as_slice(j), out.col_as_slice_mut(j));
            for (l, d) in dst.iter_mut().enumerate() {
                let (m, s) = self.map(g, l);
                *d = s * src[m];
            }
        }
        out
    }

    /// [`pinv_factors`] of the block `rows x cols` (component ranges) of a
    /// reflection-invariant kernel matrix, sector by sector: the eight parity sectors are
    /// invariant subspaces, so the SVD of the block is the union of eight SVDs an eighth the
    /// size (1/64 of the work), and one cutoff `rel * sigma_max` over all of them truncates as
    /// the whole SVD would. Returns `(W, V, sector of each row of W)`.
    pub fn pinv_factors(
        &self,
        a: &Mat<f64>,
        rows: &Range<usize>,
        cols: &Range<usize>,
        rel: f64,
    ) -> (Mat<f64>, Mat<f64>, Vec<usize>) {
        let nsurf = self.perm[0].len();
        let (r0, c0) = (rows.start * nsurf, cols.start * nsurf);
        let sectors: Vec<_> = (0..8)
            .into_par_iter()
            .map(|k| {
                let (u, v) = (self.sector(false, rows, k), self.sector(true, cols, k));
                let ek = Mat::<f64>::from_fn(u.len(), v.len(), |i, j| {
                    let mut sum = 0.0;
                    for &(r, ur) in &u[i] {
                        for &(c, vc) in &v[j] {
                            sum += ur * vc * a[(r0 + r, c0 + c)];
                        }
                    }
                    sum
                });
                let svd = (!u.is_empty() && !v.is_empty())
                    .then(|| ek.thin_svd().expect("SVD did not converge"));
                (u, v, svd)
            })
            .collect();
        let smax = sectors
            .iter()
            .filter_map(|s| s.2.as_ref().map(|d| d.S().column_vector()[0]))
            .fold(0.0, f64::max);
        let parts: Vec<(Mat<f64>, Mat<f64>)> = sectors
            .iter()
            .map(|(_, _, svd)| match svd {
                Some(svd) => svd_factors(svd, rel * smax),
                None => (Mat::zeros(0, 0), Mat::zeros(0, 0)),
            })
            .collect();
        let rank: usize = parts.iter().map(|p| p.0.nrows()).sum();
        let mut w = Mat::<f64>::zeros(rank, rows.len() * nsurf);
        let mut v = Mat::<f64>::zeros(cols.len() * nsurf, rank);
        let mut sector = Vec::with_capacity(rank);
        let mut y = 0;
        for (k, ((u, vb, _), (wk, vk))) in sectors.iter().zip(&parts).enumerate() {
            for i in 0..wk.nrows() {
                for (a_idx, ua) in u.iter().enumerate() {
                    for &(r, ur) in ua {
                        w[(y + i, r)] += ur * wk[(i, a_idx)];
                    }
                }
                for (b_idx, vbv) in vb.iter().enumerate() {
                    for &(c, vc) in vbv {
                        v[(c, y + i)] += vc * vk[(b_idx, i)];
                    }
                }
                sector.push(k);
            }
            y += wk.nrows();
        }
        (w, v, sector)
    }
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

/// A check-to-equivalent pseudo-inverse kept as its two factors, `pinv(A) = V (S^-1 U^T)`,
/// applied one after the other, or, at low orders, multiplied out.
///
/// Why: the product `V S^-1 U^T` has entries up to `1 / s_min`, and forming it (or M2M =
/// `pinv(A) K`) rounds them at `eps / s_min` in every direction, so an equivalent density
/// picks up errors of `eps / cutoff` that do reach the far field: the error floor of the
/// formed operators was 2e-9 at a cutoff of 1e-9 and 1e-7 at 1e-11 (free Stokeslet, order
/// 12). Applied in turn, the rounding of `U^T u` is amplified by `1 / s_i` only along `V_i`,
/// whose field outside the check surface is of size `s_i` itself: the round-off stays near
/// `eps`, and the cutoff can be small. Below [`FACTORED_MIN_ORDER`] that floor is far under
/// the truncation error and the formed product is one matrix product a box instead of two.
pub struct Factored {
    /// `S^-1 U^T` over the kept singular values, block by block: rank x check values; formed,
    /// `V S^-1 U^T` (the rank space is then the equivalent densities themselves).
    pub w: BlockOp,
    /// `V`, block by block: equivalent densities x rank; None when formed.
    pub v: Option<BlockOp>,
    /// The parity sector of each rank row, when inverted by sectors ([`Reflections`]).
    sectors: Option<Vec<usize>>,
}

/// The lowest order whose pseudo-inverses are applied as factors ([`Factored`]). Measured
/// (`calibrate`, 20000 cube points, cutoff 1e-10): formed and factored give the same errors up
/// to order 8 (free Stokeslet 3.38e-7, wall Stokeslet 1.14e-6 at 8), and the factors are
/// better from 9 on (wall Stokeslet 2.3e-7 against 3.4e-7); formed, a 200-cell product's
/// upward and downward passes (order 5) take 2.5 and 1.8 ms less.
pub const FACTORED_MIN_ORDER: usize = 9;

impl Factored {
    /// The pseudo-inverse of a kernel matrix one coupled block at a time, `blocks[b] = (check
    /// components, equivalent components)` on `nsurf` surface points each, each block with its
    /// own cutoff, factored or (`formed`) multiplied out. The blocks a kernel does not couple
    /// stay exactly zero (one SVD of the whole matrix mixes them at round-off times the
    /// condition number), and the SVDs are of blocks (setup of the wall operators at order 10:
    /// 16 s against 28 s). With `sym` (the matrix is reflection invariant: the
    /// check-to-equivalent maps) each block is inverted by parity sectors
    /// ([`Reflections::pinv_factors`]).
    pub fn pinv(
        a: &Mat<f64>,
        blocks: &[(Range<usize>, Range<usize>)],
        nsurf: usize,
        rel: f64,
        sym: Option<&Reflections>,
        formed: bool,
    ) -> Factored {
        let factors: Vec<(Mat<f64>, Mat<f64>, Vec<usize>)> = blocks
            .iter()
            .map(|(r, c)| match sym {
                Some(refl) => refl.pinv_factors(a, r, c, rel),
                None => {
                    let (r0, c0) = (r.start * nsurf, c.start * nsurf);
                    let sub = a
                        .as_ref()
                        .submatrix(r0, c0, r.len() * nsurf, c.len() * nsurf);
                    let (w, v) = pinv_factors(&sub.to_owned(), rel);
                    (w, v, Vec::new())
                }
            })
            .collect();
        let (mut wp, mut vp, mut sectors) = (Vec::new(), Vec::new(), Vec::new());
        let mut y = 0;
        for ((r, c), (w, v, sec)) in blocks.iter().zip(factors) {
            let (e0, c0) = (c.start * nsurf, r.start * nsurf);
            if formed {
                wp.push((e0, c0, mul(v.as_ref(), w.as_ref(), Par::rayon(0))));
            } else {
                let rank = w.nrows();
                sectors.extend(sec);
                wp.push((y, c0, w));
                vp.push((e0, y, v));
                y += rank;
            }
        }
        let w = BlockOp {
            nrows: if formed { a.ncols() } else { y },
            ncols: a.nrows(),
            parts: wp,
        };
        let v = (!formed).then(|| BlockOp {
            nrows: a.ncols(),
            ncols: y,
            parts: vp,
        });
        Factored {
            w,
            v,
            sectors: (sym.is_some() && !formed).then_some(sectors),
        }
    }

    /// The dimension of the rank space (the equivalent densities' when formed).
    pub fn rank(&self) -> usize {
        self.w.nrows
    }

    /// `W k` for a kernel matrix `k` from equivalent densities to this inverse's check values,
    /// block by block: the rank-space part of M2M (`W K_child`) or L2L (`W K_parent`), whose
    /// product with [`Factored::v`] is the translation (formed: the translation itself).
    pub fn times(&self, k: &Mat<f64>) -> BlockOp {
        let parts = self
            .w
            .parts
            .iter()
            .enumerate()
            .map(|(b, (y0, c0, w))| {
                // The block's equivalent columns: V's rows, or W's own when formed.
                let (e0, ne) = match &self.v {
                    Some(v) => (v.parts[b].0, v.parts[b].2.nrows()),
                    None => (*y0, w.nrows()),
                };
                let kb = k.as_ref().submatrix(*c0, e0, w.ncols(), ne);
                (*y0, e0, mul(w.as_ref(), kb, Par::rayon(0)))
            })
            .collect();
        BlockOp {
            nrows: self.w.nrows,
            ncols: k.ncols(),
            parts,
        }
    }

    /// The output side of a reflected translation ([`Reflections`]): with `t = W K_0` the
    /// rank-space translation of octant 0, `K_g = P_t K_0 P^T` gives `t_g x = W P_t K_0 P^T x`,
    /// where `W P_t = D_g W` for factors (`D_g`: the sign of each row's parity sector under
    /// `g`, each singular vector lying in one sector) and `P W` formed (the inverse is
    /// reflection invariant). This applies `D_g` or `P` to `y = t (P^T x)`
    /// ([`Reflections::to_octant0`]).
    pub fn from_octant0(&self, refl: &Reflections, g: usize, y: Mat<f64>) -> Mat<f64> {
        // Sectors are kept for factors only (`Factored::pinv`): None means formed here.
        match &self.sectors {
            Some(sec) => {
                let mut y = y;
                for j in 0..y.ncols() {
                    for (v, &k) in y.col_as_slice_mut(j).iter_mut().zip(sec) {
                        *v *= parity(k, g);
                    }
                }
                y
            }
            None => {
                let mut out = Mat::<f64>::zeros(y.nrows(), y.ncols());
                for j in 0..y.ncols() {
                    let (src, dst) = (y.col_as_slice(j), out.col_as_slice_mut(j));
                    for (l, v) in src.iter().enumerate() {
                        let (m, s) = refl.map(g, l);
                        dst[m] = s * v;
                    }
                }
                out
            }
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
    Fft(Box<crate::fft::FftM2l>),
    /// `u~_check += K_k d~_source`, `K_k = E(r_dc S, 2 k + r_ue S)` indexed by
    /// [`crate::tree::offset_index`] (None for adjacent offsets); applied as one matrix product
    /// per offset over all (source, target) pairs with that offset.
    Dense(Vec<Option<Mat<f64>>>),
    /// The dense matrices through bases shared by all offsets ([`SvdM2l`]).
    Svd(SvdM2l),
    /// Kernel evaluations between the two surfaces for every pair.
    OnTheFly,
}

/// M2L compressed by bases shared by all 316 offsets (as in bbFMM and kifmm's BLAS field
/// translation): per coupled block of the equivalent kernel ([`coupled_blocks`]),
///
/// ```text
/// K_k ~ U C_k V^T,   C_k = U^T K_k V,
/// ```
///
/// `U` the left singular vectors of `[K_1 ... K_316]` (all offsets side by side), `V` the right
/// ones of `[K_1; ...; K_316]` (stacked), both cut at `cutoff` times the largest singular value
/// (from the Gram matrices `sum K_k K_k^T`, `sum K_k^T K_k`, their lower halves). A pair then costs `r_t x r_s`
/// products instead of the FFT's `nf x blocks` complex ones, batched per offset as one
/// matrix product (BLAS-3) over all its pairs; a source box is compressed (`V^T d~`) and a
/// target box expanded (`U y`) once.
pub struct SvdM2l {
    pub blocks: Vec<SvdBlock>,
}

/// An offset's image under a reflection: `(g, g k)`.
type Image = (usize, [i64; 3]);

/// One coupled block of [`SvdM2l`].
pub struct SvdBlock {
    /// Rows (check components x surface points) and columns (equivalent components x surface
    /// points) of the block in the full M2L matrix.
    pub rows: Range<usize>,
    pub cols: Range<usize>,
    /// `U` (`rows x r_t`).
    pub u: Mat<f64>,
    /// `V^T` (`r_s x cols`).
    pub vt: Mat<f64>,
    /// `C_k` (`r_t x r_s`) by [`crate::tree::offset_index`], None for adjacent offsets.
    pub c: Vec<Option<Mat<f64>>>,
}

/// The cut of one coupled block's bases: `cutoff`, but ten times finer for a harmonic channel
/// of the wall's kernel (a block of one target component beside the Stokes block), which
/// carries the image field that near the wall cancels most of the real one.
fn block_cutoff(cutoff: f64, blocks: usize, target: &Range<usize>) -> f64 {
    if blocks > 1 && target.len() == 1 {
        cutoff / 10.0
    } else {
        cutoff
    }
}

impl SvdM2l {
    /// The compressed M2L of the equivalent kernel `e` on the surface grid `surf`: by parity
    /// sectors when the kernel has the box's reflections (`SvdM2l::by_sectors`), else from
    /// all 316 offsets' matrices.
    pub fn new(e: &dyn Kernel, surf: &[[f64; 3]], cutoff: f64) -> SvdM2l {
        let _span = tracing::info_span!("precompute_m2l_svd").entered();
        match Reflections::of(e, surf) {
            Some(refl) => Self::by_sectors(e, surf, cutoff, &refl),
            None => Self::from_all_offsets(e, surf, cutoff),
        }
    }

    /// [`SvdM2l::new`] from the 56 offsets with no negative component. A reflection `g`
    /// (signed permutation `rho(g)` of check values and of densities, [`Reflections`]) maps
    /// offset `k` to `g k` with `K_{g k} = rho_t(g) K_k rho_s(g)^T`, so the Gram matrix over
    /// all offsets commutes with every `rho(g)`: it is block diagonal in the parity sectors
    /// (sector `c`: `rho(g) v = (-1)^|c & g| v`), each block the sum over the 56 offsets (times
    /// their number of distinct images) of `Z_c Z_c^T`, `Z = Q_t^T K_k Q_s` in the sector
    /// bases. Its eigenvectors are then sector-pure, `U^T rho_t(g) = D_t(g) U^T` with `D` the
    /// signs of the columns' sectors, and `C_{g k} = D_t(g) C_k D_s(g)`: 56 kernel matrices
    /// and products instead of 316 twice, and Gram blocks an eighth the size.
    fn by_sectors(e: &dyn Kernel, surf: &[[f64; 3]], cutoff: f64, refl: &Reflections) -> SvdM2l {
        let n = surf.len();
        let comps = coupled_ranges(e);
        // The offsets with no negative component and their distinct images `(g, g k)`.
        let flip = |g: usize, k: [i64; 3]| -> [i64; 3] {
            std::array::from_fn(|d| if (g >> d) & 1 == 1 { -k[d] } else { k[d] })
        };
        let reps: Vec<([i64; 3], Vec<Image>)> = m2l_offsets()
            .into_iter()
            .filter(|k| k.iter().all(|&v| v >= 0))
            .map(|k| {
                let mut images: Vec<Image> = Vec::new();
                for g in 0..8 {
                    let gk = flip(g, k);
                    if images.iter().all(|(_, x)| *x != gk) {
                        images.push((g, gk));
                    }
                }
                (k, images)
            })
            .collect();
        // The kernel matrices of the 56 offsets.
        let mats: Vec<Mat<f64>> = reps
            .par_iter()
            .map(|(k, _)| m2l_matrix(e, surf, *k))
            .collect();
        let mut blocks = Vec::with_capacity(comps.len());
        for (rc, cc) in &comps {
            let (rows, cols) = (rc.start * n..rc.end * n, cc.start * n..cc.end * n);
            // Sector bases of the block's rows and columns, in sector order.
            let qt: Vec<Vec<Vec<(usize, f64)>>> =
                (0..8).map(|c| refl.sector(false, rc, c)).collect();
            let qs: Vec<Vec<Vec<(usize, f64)>>> =
                (0..8).map(|c| refl.sector(true, cc, c)).collect();
            let start = |q: &[Vec<Vec<(usize, f64)>>]| -> Vec<usize> {
                let mut s = vec![0];
                for v in q {
                    s.push(s[s.len() - 1] + v.len());
                }
                s
            };
            let (st, ss) = (start(&qt), start(&qs));
            assert_eq!(st[8], rows.len(), "the sectors span the check values");
            assert_eq!(ss[8], cols.len(), "the sectors span the densities");
            // Z = Q_t^T K Q_s of each offset (sparse bases: at most 8 entries a vector).
            let zs: Vec<Mat<f64>> = mats
                .par_iter()
                .map(|m| {
                    let b = m
                        .as_ref()
                        .submatrix(rows.start, cols.start, rows.len(), cols.len());
                    let mut y = Mat::<f64>::zeros(rows.len(), cols.len());
                    for (j, v) in qs.iter().flatten().enumerate() {
                        for &(i, w) in v {
                            for r in 0..rows.len() {
                                y[(r, j)] += w * b[(r, i)];
                            }
                        }
                    }
                    let mut z = Mat::<f64>::zeros(rows.len(), cols.len());
                    for (a, v) in qt.iter().flatten().enumerate() {
                        for &(i, w) in v {
                            for j in 0..cols.len() {
                                z[(a, j)] += w * y[(i, j)];
                            }
                        }
                    }
                    z
                })
                .collect();
            // The Gram blocks of each sector, then their eigenvectors.
            let gram = |target: bool, c: usize| -> Mat<f64> {
                let (s, len) = if target {
                    (st[c], st[c + 1] - st[c])
                } else {
                    (ss[c], ss[c + 1] - ss[c])
                };
                let mut g = Mat::<f64>::zeros(len, len);
                for (z, (_, images)) in zs.iter().zip(&reps) {
                    let w = images.len() as f64;
                    let part = if target {
                        z.as_ref().subrows(s, len)
                    } else {
                        z.as_ref().subcols(s, len)
                    };
                    if target {
                        matmul(g.as_mut(), Accum::Add, part, part.transpose(), w, Par::Seq);
                    } else {
                        matmul(g.as_mut(), Accum::Add, part.transpose(), part, w, Par::Seq);
                    }
                }
                g
            };
            let eig = |target: bool| -> Vec<(Vec<f64>, Mat<f64>)> {
                (0..8)
                    .into_par_iter()
                    .map(|c| {
                        let g = gram(target, c);
                        if g.nrows() == 0 {
                            return (Vec::new(), Mat::zeros(0, 0));
                        }
                        let evd = g
                            .self_adjoint_eigen(faer::Side::Lower)
                            .expect("eigendecomposition of a Gram matrix");
                        let lam: Vec<f64> = (0..g.nrows()).map(|i| evd.S()[i]).collect();
                        (lam, evd.U().to_owned())
                    })
                    .collect()
            };
            let (et, es) = (eig(true), eig(false));
            // One cut over all sectors (as the whole Gram matrix would).
            let cut = block_cutoff(cutoff, comps.len(), rc);
            let top = |e: &[(Vec<f64>, Mat<f64>)]| {
                e.iter()
                    .filter_map(|(l, _)| l.last().copied())
                    .fold(0.0, f64::max)
            };
            // Kept eigenvectors of a side as columns of the block-diagonal `W` (sector order)
            // and their sectors.
            let kept = |e: &[(Vec<f64>, Mat<f64>)], s: &[usize]| -> (Mat<f64>, Vec<usize>) {
                let floor = cut * cut * top(e);
                let mut cols: Vec<(usize, usize)> = Vec::new();
                for (c, (l, _)) in e.iter().enumerate() {
                    for i in (0..l.len()).rev().filter(|&i| l[i] > floor) {
                        cols.push((c, i));
                    }
                }
                let mut w = Mat::<f64>::zeros(s[8], cols.len());
                for (j, &(c, i)) in cols.iter().enumerate() {
                    for a in 0..s[c + 1] - s[c] {
                        w[(s[c] + a, j)] = e[c].1[(a, i)];
                    }
                }
                (w, cols.iter().map(|p| p.0).collect())
            };
            let ((wt, ct), (ws, cs)) = (kept(&et, &st), kept(&es, &ss));
            // U = Q_t W_t, V = Q_s W_s in the block's own numbering.
            let expand = |q: &[Vec<Vec<(usize, f64)>>], w: &Mat<f64>| -> Mat<f64> {
                let mut u = Mat::<f64>::zeros(w.nrows(), w.ncols());
                for (a, v) in q.iter().flatten().enumerate() {
                    for &(i, x) in v {
                        for j in 0..w.ncols() {
                            u[(i, j)] += x * w[(a, j)];
                        }
                    }
                }
                u
            };
            let (u, v) = (expand(&qt, &wt), expand(&qs, &ws));
            let mut c: Vec<Option<Mat<f64>>> = (0..343).map(|_| None).collect();
            for (z, (_, images)) in zs.iter().zip(&reps) {
                let zw = mul(z.as_ref(), ws.as_ref(), Par::Seq);
                let c0 = mul(wt.transpose(), zw.as_ref(), Par::Seq);
                for &(g, k) in images {
                    let ck = Mat::<f64>::from_fn(c0.nrows(), c0.ncols(), |i, j| {
                        parity(ct[i], g) * parity(cs[j], g) * c0[(i, j)]
                    });
                    c[crate::tree::offset_index(k) as usize] = Some(ck);
                }
            }
            blocks.push(SvdBlock {
                rows,
                cols,
                u,
                vt: v.transpose().to_owned(),
                c,
            });
        }
        SvdM2l { blocks }
    }

    /// [`SvdM2l::new`] for a kernel without the reflections: the Gram matrices from all 316
    /// offsets' matrices, then `C_k` from them again.
    fn from_all_offsets(e: &dyn Kernel, surf: &[[f64; 3]], cutoff: f64) -> SvdM2l {
        let n = surf.len();
        let comps = coupled_ranges(e);
        let ranges: Vec<(Range<usize>, Range<usize>)> = comps
            .iter()
            .map(|(t, c)| (t.start * n..t.end * n, c.start * n..c.end * n))
            .collect();
        let offsets = m2l_offsets();
        let block = |m: &Mat<f64>, (r, c): &(Range<usize>, Range<usize>)| {
            m.as_ref()
                .submatrix(r.start, c.start, r.len(), c.len())
                .to_owned()
        };
        // Pass 1: the Gram matrices, summed over offsets in a fixed order (chunks of 8).
        let grams: Vec<Vec<(Mat<f64>, Mat<f64>)>> = offsets
            .par_chunks(8)
            .map(|ks| {
                let mut g: Vec<(Mat<f64>, Mat<f64>)> = ranges
                    .iter()
                    .map(|(r, c)| (Mat::zeros(r.len(), r.len()), Mat::zeros(c.len(), c.len())))
                    .collect();
                for &k in ks {
                    let m = m2l_matrix(e, surf, k);
                    for (gb, rc) in g.iter_mut().zip(&ranges) {
                        let b = block(&m, rc);
                        // Lower triangles only (what the eigensolver reads): half the flops.
                        let lower = |g: &mut Mat<f64>, l: faer::MatRef<'_, f64>| {
                            use faer::linalg::matmul::triangular::{matmul, BlockStructure};
                            let full = BlockStructure::Rectangular;
                            let (lo, r) = (BlockStructure::TriangularLower, l.transpose());
                            matmul(g.as_mut(), lo, Accum::Add, l, full, r, full, 1.0, Par::Seq);
                        };
                        lower(&mut gb.0, b.as_ref());
                        lower(&mut gb.1, b.transpose());
                    }
                }
                g
            })
            .collect();
        let basis = |g: &Mat<f64>, cutoff: f64| -> Mat<f64> {
            let evd = g
                .self_adjoint_eigen(faer::Side::Lower)
                .expect("eigendecomposition of a Gram matrix");
            let (u, s) = (evd.U(), evd.S().column_vector());
            let m = s.nrows();
            let top = s[m - 1].max(0.0);
            // Eigenvalues ascending: keep the largest, sigma > cutoff sigma_max.
            let r = (0..m)
                .filter(|&i| s[i] > cutoff * cutoff * top)
                .count()
                .max(1);
            Mat::from_fn(u.nrows(), r, |i, j| u[(i, m - 1 - j)])
        };
        let bases: Vec<(Mat<f64>, Mat<f64>)> = (0..ranges.len())
            .map(|b| {
                let mut gr = Mat::<f64>::zeros(ranges[b].0.len(), ranges[b].0.len());
                let mut gc = Mat::<f64>::zeros(ranges[b].1.len(), ranges[b].1.len());
                for g in &grams {
                    gr += &g[b].0;
                    gc += &g[b].1;
                }
                let cut = block_cutoff(cutoff, comps.len(), &comps[b].0);
                (basis(&gr, cut), basis(&gc, cut))
            })
            .collect();
        drop(grams);
        // Pass 2: C_k = U^T K_k V (the kernel matrices again: keeping all 316 would take
        // hundreds of MB from order 5).
        let cs: Vec<Vec<Mat<f64>>> = offsets
            .par_iter()
            .map(|&k| {
                let m = m2l_matrix(e, surf, k);
                ranges
                    .iter()
                    .zip(&bases)
                    .map(|(rc, (u, v))| {
                        let b = block(&m, rc);
                        let bv = mul(b.as_ref(), v.as_ref(), Par::Seq);
                        mul(u.transpose(), bv.as_ref(), Par::Seq)
                    })
                    .collect()
            })
            .collect();
        let mut blocks: Vec<SvdBlock> = ranges
            .iter()
            .zip(&bases)
            .map(|((r, c), (u, v))| SvdBlock {
                rows: r.clone(),
                cols: c.clone(),
                u: u.clone(),
                vt: v.transpose().to_owned(),
                c: (0..343).map(|_| None).collect(),
            })
            .collect();
        for (k, cb) in offsets.iter().zip(cs) {
            for (blk, c) in blocks.iter_mut().zip(cb) {
                blk.c[crate::tree::offset_index(*k) as usize] = Some(c);
            }
        }
        SvdM2l { blocks }
    }

    /// `(r_t, r_s)` of each block.
    pub fn ranks(&self) -> Vec<(usize, usize)> {
        self.blocks
            .iter()
            .map(|b| (b.u.ncols(), b.vt.nrows()))
            .collect()
    }
}

/// M2L method requested when building operators.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum M2lMethod {
    /// FFT on the surface lattice.
    Fft,
    /// Dense matrices per offset (on the fly when they would exceed [`DENSE_M2L_BYTES`]).
    Dense,
    /// Dense matrices compressed by shared bases cut at `10^-e` ([`SvdM2l`]).
    Svd(u32),
}

impl M2lMethod {
    /// The method for a plan of `digits` at `order`: up to [`SVD_M2L_MAX_ORDER`] the
    /// compressed matrices ([`SvdM2l`]) with their bases cut at `10^-(digits + 1)` (no finer
    /// than `10^-order`: the order itself is not more accurate), FFT above.
    ///
    /// Measured (2 threads, 1e5 points, leaves of 720, M2L phase seconds and relative error,
    /// FFT / compressed): wall double layer on spheres at order 5, 3 digits, 0.19 / 0.09 s,
    /// 2.9e-4 / 5.3e-4; order 4 0.11 / 0.04 s, 2.2e-3 / 3.1e-3; wall Stokeslet in the cube
    /// order 5 0.26 / 0.17 s; free double layer on spheres order 5 0.081 / 0.036 s, 1.6e-4 /
    /// 2.4e-4; the products of 200 cells above the wall (order 5) 0.082 / 0.026 s. The dense
    /// matrices (order 5: 490 x 588 a pair, the channels' zero blocks included) were slower
    /// than the FFT from order 5 and used to serve up to order 4. From order 6 the bases
    /// keep most of the spectrum at the digits those orders serve and their Gram matrices
    /// (order^6) take seconds to build. `LEUKO_FMM_M2L=dense|fft|svd` overrides (a
    /// benchmarking knob).
    pub fn for_plan(order: usize, digits: u32) -> M2lMethod {
        let svd = M2lMethod::Svd((digits + 1).min(order as u32));
        match std::env::var("LEUKO_FMM_M2L").as_deref() {
            Ok("dense") => M2lMethod::Dense,
            Ok("fft") => M2lMethod::Fft,
            Ok("svd") => svd,
            _ if order <= SVD_M2L_MAX_ORDER => svd,
            _ => M2lMethod::Fft,
        }
    }
}

/// The highest order whose M2L is compressed ([`M2lMethod::for_plan`]).
pub const SVD_M2L_MAX_ORDER: usize = 5;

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
    /// `pinv(E(r_uc S, r_ue S))`, factored.
    pub uc2ue: Factored,
    /// `pinv(E(r_dc S, r_de S))`, factored.
    pub dc2de: Factored,
    /// M2M per child octant (bit d set: child on the + side of axis d) in the parent's rank
    /// space: `M2M_o = uc2ue.v * m2m[o]`; octant 0's alone with [`Operators::refl`].
    pub m2m: Vec<BlockOp>,
    /// L2L per child octant in the child's rank space: `L2L_o = dc2de.v * l2l[o]`; octant 0's
    /// alone with [`Operators::refl`].
    pub l2l: Vec<BlockOp>,
    /// The kernel's reflections, when it has them: octant `o`'s translations are then octant
    /// 0's, reflected.
    pub refl: Option<Reflections>,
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
        Self::build_shifted(e, degrees, &vec![0; e.target_dim()], order, method, 1e-10)
    }

    /// [`Operators::build`] for a kernel whose target components scale differently
    /// (`target_shifts`, see [`Operators::target_shifts`]), with the pseudo-inverses cut at
    /// `cutoff` times the largest singular value ([`pinv_cutoff`]).
    pub fn build_shifted(
        e: &dyn Kernel,
        degrees: &[i32],
        target_shifts: &[i32],
        order: usize,
        method: M2lMethod,
        cutoff: f64,
    ) -> Operators {
        assert_eq!(target_shifts.len(), e.target_dim());
        let _span = tracing::info_span!("precompute_operators", order).entered();
        let surf = surface(order);
        let (sd, td) = (e.source_dim(), e.target_dim());
        let z = [0.0; 3];
        let nsurf = surf.len();
        let blocks = coupled_ranges(e);
        let refl = Reflections::of(e, &surf);
        // The two pseudo-inverses side by side (each splits into parity sectors).
        let pinv_span = tracing::info_span!("pseudo_inverses").entered();
        let c2e = |check: f64, equivalent: f64| {
            let k = kernel_matrix(e, &soa(&surf, equivalent, z), &soa(&surf, check, z));
            let formed = order < FACTORED_MIN_ORDER;
            Factored::pinv(&k, &blocks, nsurf, cutoff, refl.as_ref(), formed)
        };
        let (uc2ue, dc2de) = rayon::join(|| c2e(R_OUTER, R_INNER), || c2e(R_INNER, R_OUTER));
        drop(pinv_span);
        let translations = tracing::info_span!("m2m_l2l").entered();
        let direct = |o| octant_translations(e, &surf, target_shifts, &uc2ue, &dc2de, o);
        // Octant 0 by products; the others by products too unless the kernel has the
        // reflections, which then apply octant 0's to every octant (`Reflections::to_octant0`,
        // `Factored::from_octant0`): 1 of 8 matrices stored (order 10, wall: 0.35 GB less).
        let (m2m, l2l): (Vec<BlockOp>, Vec<BlockOp>) = match &refl {
            Some(_) => {
                let (m, l) = direct(0);
                (vec![m], vec![l])
            }
            None => (0..8).into_par_iter().map(direct).unzip(),
        };
        drop(translations);
        let m2l = match method {
            M2lMethod::Fft => M2l::Fft(Box::new(crate::fft::FftM2l::new(e, &surf, order, R_INNER))),
            M2lMethod::Dense => build_m2l(e, &surf),
            M2lMethod::Svd(cut) => M2l::Svd(SvdM2l::new(e, &surf, 10f64.powi(-(cut as i32)))),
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
            refl,
            m2l,
        }
    }
}

/// M2M and L2L of child octant `o` (bit `d` set: the child on the `+` side of axis `d`) in
/// rank space, by kernel evaluation and product with the pseudo-inverses' `W` factors.
fn octant_translations(
    e: &dyn Kernel,
    surf: &[[f64; 3]],
    target_shifts: &[i32],
    uc2ue: &Factored,
    dc2de: &Factored,
    o: usize,
) -> (BlockOp, BlockOp) {
    let nsurf = surf.len();
    // Multiply the rows of target component i by base^(1 + shift_i).
    let scale_rows = |k: &mut Mat<f64>, base: f64| {
        let f: Vec<f64> = target_shifts.iter().map(|&sh| base.powi(1 + sh)).collect();
        for c in 0..k.ncols() {
            for (r, v) in k.col_as_slice_mut(c).iter_mut().enumerate() {
                *v *= f[r / nsurf];
            }
        }
    };
    let c: [f64; 3] = std::array::from_fn(|d| if (o >> d) & 1 == 1 { 1.0 } else { -1.0 });
    let z = [0.0; 3];
    // M2M: check points 2 r_uc S - o relative to the child (child half-width units).
    let chk = soa(surf, 2.0 * R_OUTER, [-c[0], -c[1], -c[2]]);
    let mut k = kernel_matrix(e, &soa(surf, R_INNER, z), &chk);
    scale_rows(&mut k, 2.0);
    let m2m = uc2ue.times(&k);
    // L2L: child check points (o + r_dc S) / 2 in parent units.
    let chk = soa(surf, 0.5 * R_INNER, [0.5 * c[0], 0.5 * c[1], 0.5 * c[2]]);
    let mut k = kernel_matrix(e, &soa(surf, R_OUTER, z), &chk);
    scale_rows(&mut k, 0.5);
    (m2m, dc2de.times(&k))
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

/// Relative cutoff of the check-to-equivalent pseudo-inverses for a named equivalent kernel at
/// an order; `FMM_PINV` overrides (a calibration knob). A smaller cutoff keeps more of the
/// fit, a larger one regularises it. Measured with the factored inverses ([`Factored`];
/// `calibrate KERNEL free|wall 20000 cube ORDERS`, `MAXLEAF=100`, fmm/README.md): free space
/// gains from 1e-9 up to order 10 (Stokeslet order 8: 2.9e-7 against 5.1e-7 at 1e-11) and from
/// 1e-11 above (order 12: 4.6e-10 against 9.9e-10 at 1e-9; order 14: 2.8e-11); the wall's
/// channels (`...+laplace2`) keep 1e-10 up to order 8 (wall Stokeslet order 8: 1.1e-6 against
/// 2.0e-6 at 1e-11), take 1e-11 up to order 13 (order 10: 6.9e-8 against 2.4e-7 at 1e-10),
/// 1e-12 at 14 and 1e-13 above, where 1e-11 held the wall near 2e-9 at any order (Stokeslet
/// order 14: 3.1e-10 at 1e-12 against 1.8e-9; double layer order 15: 3.0e-10 at 1e-13
/// against 1.9e-9 at 1e-12 and 2.9e-9 at 1e-11; Stokeslet + double layer order 15: 6.5e-10
/// against 3.2e-9 and 4.9e-9).
pub fn pinv_cutoff(name: &str, order: usize) -> f64 {
    if let Some(v) = std::env::var("FMM_PINV").ok().and_then(|s| s.parse().ok()) {
        return v;
    }
    match (name.ends_with("laplace2"), order) {
        (false, ..=10) => 1e-9,
        (false, ..=14) => 1e-11,
        // Only the wall traction's fitted image field goes above 14 (9 digits): 8.5e-11 at
        // order 15 against 3.2e-10 at 1e-11.
        (false, _) => 1e-12,
        (true, ..=8) => 1e-10,
        (true, ..=13) => 1e-11,
        (true, 14) => 1e-12,
        (true, _) => 1e-13,
    }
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
        pinv_cutoff(name, order),
    ));
    cache.lock().unwrap().insert(key, op.clone());
    op
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel;

    /// The reflected M2M and L2L of octants 1..8 equal those computed by products, for the
    /// free, wall-split and pressure (shifted) equivalent kernels.
    #[test]
    fn reflected_translations_equal_the_products() {
        type Case = (Box<dyn Kernel>, Vec<i32>, Vec<i32>);
        let cases = || -> [Case; 4] {
            [
                (Box::new(kernel::Laplace), vec![-1], vec![0]),
                (
                    Box::new(kernel::StokesSource),
                    vec![-1, -1, -1, -2],
                    vec![0; 3],
                ),
                (
                    Box::new(kernel::StokesSourceLaplace2),
                    vec![-1, -1, -1, -2, -1, -1],
                    vec![0; 5],
                ),
                (
                    Box::new(kernel::StokesSourcePressureLaplace2),
                    vec![-1, -1, -1, -2, -1, -1],
                    vec![0, 0, 0, 1, 0, 0],
                ),
            ]
        };
        // Formed below FACTORED_MIN_ORDER (every octant), factored from it on (the Stokes
        // kernels, a one-axis and the three-axis reflection; M2L on the fly, not built).
        let runs = [
            (5, 0, &[1, 2, 3, 4, 5, 6, 7][..]),
            (FACTORED_MIN_ORDER, 1, &[1, 7]),
        ];
        for (order, first, octants) in runs {
            for (e, deg, shifts) in cases().into_iter().skip(first) {
                let m2l = M2lMethod::Dense;
                let ops = Operators::build_shifted(e.as_ref(), &deg, &shifts, order, m2l, 1e-10);
                assert_eq!(ops.uc2ue.v.is_none(), order < FACTORED_MIN_ORDER);
                assert!(Reflections::of(e.as_ref(), &ops.surf).is_some());
                // Compared through `A V t` (A the check-from-equivalent matrix: `A V t = U U^T
                // K`): the rows of `t`, scaled by `1 / s_i`, carry the kernel's round-off times
                // `1 / s_i`, which `A V` takes back (directions that do not reach the far field).
                let z = [0.0; 3];
                let (inner, outer) = (soa(&ops.surf, R_INNER, z), soa(&ops.surf, R_OUTER, z));
                let av = |f: &Factored, a: Mat<f64>| match &f.v {
                    Some(v) => mul(a.as_ref(), dense(v).as_ref(), Par::rayon(0)),
                    None => a,
                };
                let av_up = av(&ops.uc2ue, kernel_matrix(e.as_ref(), &inner, &outer));
                let av_down = av(&ops.dc2de, kernel_matrix(e.as_ref(), &outer, &inner));
                for &o in octants {
                    let (m2m, l2l) = octant_translations(
                        e.as_ref(),
                        &ops.surf,
                        &shifts,
                        &ops.uc2ue,
                        &ops.dc2de,
                        o,
                    );
                    // Octant 0's translation reflected, on the identity: the whole matrix.
                    let refl = ops.refl.as_ref().unwrap();
                    let eye = Mat::<f64>::identity(ops.me(), ops.me());
                    let reflected = |f: &Factored, t: &BlockOp| {
                        let x = refl.to_octant0(o, &eye);
                        f.from_octant0(refl, o, mul(dense(t).as_ref(), x.as_ref(), Par::rayon(0)))
                    };
                    let (rm, rl) = (
                        reflected(&ops.uc2ue, &ops.m2m[0]),
                        reflected(&ops.dc2de, &ops.l2l[0]),
                    );
                    for (av, x, y) in [(&av_up, rm, &m2m), (&av_down, rl, &l2l)] {
                        let seen = |t: &Mat<f64>| mul(av.as_ref(), t.as_ref(), Par::rayon(0));
                        let (sx, sy) = (seen(&x), seen(&dense(y)));
                        let (mut err, mut size): (f64, f64) = (0.0, 0.0);
                        for j in 0..sx.ncols() {
                            for (p, q) in sx.col_as_slice(j).iter().zip(sy.col_as_slice(j)) {
                                err = err.max((p - q).abs());
                                size = size.max(q.abs());
                            }
                        }
                        let rel = err / size;
                        // Factored, both come from the same factors (5e-15 measured); formed,
                        // also the pseudo-inverse's round-off against exact symmetry (4e-10).
                        let tol = if ops.uc2ue.v.is_some() { 1e-13 } else { 1e-8 };
                        assert!(rel < tol, "order {order}, octant {o}: difference {rel:.1e}");
                    }
                }
            }
        }
    }

    fn dense(m: &BlockOp) -> Mat<f64> {
        let mut d = Mat::<f64>::zeros(m.nrows, m.ncols);
        for (r0, c0, p) in &m.parts {
            d.as_mut()
                .submatrix_mut(*r0, *c0, p.nrows(), p.ncols())
                .copy_from(p);
        }
        d
    }

    /// `1/r + (x_1 - y_1)/r^3`: no reflection of axis 1 maps it onto a signed copy.
    struct Lopsided;
    impl Kernel for Lopsided {
        fn source_dim(&self) -> usize {
            1
        }
        fn target_dim(&self) -> usize {
            1
        }
        fn p2p(&self, s: &Sources<'_>, t: &Targets<'_>, out: &mut [f64]) {
            for i in 0..t.x.len() {
                for j in 0..s.x.len() {
                    let d = [t.x[i] - s.x[j], t.y[i] - s.y[j], t.z[i] - s.z[j]];
                    let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    out[i] += s.q[j] * (1.0 / r + d[0] / (r * r * r));
                }
            }
        }
    }

    /// A kernel without the symmetry is refused (its operators are then built by products and
    /// whole-block SVDs).
    #[test]
    fn reflection_is_refused_without_the_symmetry() {
        assert!(Reflections::of(&Lopsided, &surface(4)).is_none());
    }

    /// The pseudo-inverse by parity sectors equals the one of the whole block: same rank, and
    /// the same matrix to the cutoff's round-off.
    #[test]
    fn sector_pinv_equals_the_whole_svd() {
        let surf = surface(6);
        let z = [0.0; 3];
        type Case = (Box<dyn Kernel>, Range<usize>, Range<usize>);
        let cases: [Case; 3] = [
            (Box::new(kernel::Laplace), 0..1, 0..1),
            (Box::new(kernel::StokesSource), 0..3, 0..4),
            (Box::new(kernel::StokesSourceLaplace2), 3..4, 4..5),
        ];
        for (e, rows, cols) in cases {
            let refl = Reflections::of(e.as_ref(), &surf).unwrap();
            let a = kernel_matrix(e.as_ref(), &soa(&surf, R_INNER, z), &soa(&surf, R_OUTER, z));
            let n = surf.len();
            let sub = a
                .as_ref()
                .submatrix(
                    rows.start * n,
                    cols.start * n,
                    rows.len() * n,
                    cols.len() * n,
                )
                .to_owned();
            let formed = |w: Mat<f64>, v: Mat<f64>| mul(v.as_ref(), w.as_ref(), Par::Seq);
            let (w, v) = pinv_factors(&sub, 1e-10);
            let whole = formed(w, v);
            let (w, v, _) = refl.pinv_factors(&a, &rows, &cols, 1e-10);
            let sectors = formed(w, v);
            let (mut diff, mut size): (f64, f64) = (0.0, 0.0);
            for j in 0..whole.ncols() {
                for (x, y) in whole.col_as_slice(j).iter().zip(sectors.col_as_slice(j)) {
                    diff = diff.max((x - y).abs());
                    size = size.max(x.abs());
                }
            }
            assert!(diff < 1e-6 * size, "{rows:?}: {:.1e}", diff / size);
            // A pinv(A) A - A: what the cutoff drops, as small as with the whole SVD (within the
            // round-off of which values sit at the cutoff).
            let residual = |p: &Mat<f64>| {
                let back = mul(
                    mul(sub.as_ref(), p.as_ref(), Par::Seq).as_ref(),
                    sub.as_ref(),
                    Par::Seq,
                );
                (0..sub.ncols())
                    .flat_map(|j| {
                        let (x, y) = (sub.col_as_slice(j), back.col_as_slice(j));
                        x.iter()
                            .zip(y)
                            .map(|(x, y)| (x - y).abs())
                            .collect::<Vec<_>>()
                    })
                    .fold(0.0, f64::max)
            };
            let (rw, rs) = (residual(&whole), residual(&sectors));
            eprintln!(
                "{rows:?}: pinv difference {:.1e}, residual whole {rw:.1e} sectors {rs:.1e}",
                diff / size
            );
            assert!(
                rs <= 10.0 * rw + 1e-14,
                "{rows:?}: residual {rs:.1e} against {rw:.1e}"
            );
        }
    }

    /// The compressed M2L reproduces every offset's block within its bound: with `U`, `V`
    /// cut at `c sigma_max` of all offsets side by side (stacked), `|K_k - U C_k V^T|_2 <=
    /// |(1 - U U^T) K_k| + |K_k (1 - V V^T)| <= 2 c sigma_max`; the wall's harmonic channels
    /// are cut ten times finer. A looser cut keeps fewer vectors, and even the finest used
    /// compresses. The bases by parity sectors (56 offsets) keep what those of all 316 keep.
    #[test]
    fn compressed_m2l_is_within_its_cutoff() {
        let e = kernel::StokesSourceLaplace2;
        let surf = surface(4);
        let n = surf.len();
        let fine = SvdM2l::new(&e, &surf, 1e-4);
        let coarse = SvdM2l::new(&e, &surf, 1e-2);
        // The same bases from all offsets, without the reflections.
        let whole = SvdM2l::from_all_offsets(&e, &surf, 1e-4);
        assert_eq!(
            whole.ranks(),
            fine.ranks(),
            "by sectors as from all offsets"
        );
        assert_eq!(fine.blocks.len(), 3, "the Stokes block and two channels");
        for (f, c) in fine.ranks().iter().zip(coarse.ranks()) {
            assert!(c.0 < f.0 && c.1 < f.1, "ranks {c:?} against {f:?}");
        }
        let stokes = &fine.ranks()[0];
        assert!(stokes.0 < 4 * n && stokes.1 < 4 * n, "ranks {stokes:?}");
        let norm2 = |m: &Mat<f64>| m.singular_values().unwrap()[0];
        for (svd, cut) in [(&fine, 1e-4), (&coarse, 1e-2), (&whole, 1e-4)] {
            let mats: Vec<([i64; 3], Mat<f64>)> = m2l_offsets()
                .into_iter()
                .map(|k| (k, m2l_matrix(&e, &surf, k)))
                .collect();
            for b in &svd.blocks {
                let block = |m: &Mat<f64>| {
                    m.as_ref()
                        .submatrix(b.rows.start, b.cols.start, b.rows.len(), b.cols.len())
                        .to_owned()
                };
                let mut g = Mat::<f64>::zeros(b.rows.len(), b.rows.len());
                for (_, m) in &mats {
                    let k = block(m);
                    g += &k * k.transpose();
                }
                let smax =
                    g.self_adjoint_eigenvalues(faer::Side::Lower).unwrap()[g.nrows() - 1].sqrt();
                let c = if b.rows.len() == n { cut / 10.0 } else { cut };
                let worst = mats
                    .iter()
                    .map(|(k, m)| {
                        let ck = b.c[crate::tree::offset_index(*k) as usize]
                            .as_ref()
                            .unwrap();
                        let approx = &b.u * ck * &b.vt;
                        norm2(&(block(m) - approx))
                    })
                    .fold(0.0, f64::max);
                assert!(
                    worst <= 2.0 * c * smax,
                    "rows {:?}: {worst:.2e} against 2 x {c:.0e} x {smax:.2e}",
                    b.rows
                );
                assert!(worst > 1e-3 * c * smax, "the cut is used: {worst:.2e}");
            }
        }
    }
}
