//! FFT-accelerated M2L (as in kifmm3d / PVFMM): the upward equivalent surface of the source
//! box and the downward check surface of the target box lie on one regular lattice (both at
//! radius 1.05 in box units, spacing `h = 2.1 / (p - 1)`), so for a fixed offset `k` the M2L
//! matrix is a block-Toeplitz convolution:
//!
//! `u_i(m_t) = sum_{m_s} T_ic(m_t - m_s) rho_c(m_s)`, `T_ic(d) = E_ic(-2 k + h d)`,
//!
//! with `m` lattice indices in `[0, p)^3`. It is evaluated as a circular convolution on a
//! `(2p)^3` grid: one real-to-complex DFT per source box and component, a pointwise product per
//! interaction (`td x sd` complex multiply-adds per frequency), one inverse DFT per target box.
//! The DFTs are separable sums over the nonzero extent only (no FFT library needed: the
//! transforms are a small part of the cost). The pointwise products run by blocks of
//! [`RUN_BLOCK`] frequencies, with every spectrum stored block by block
//! ([`FftM2l::accumulate_runs`], `Fmm::m2l_fft`).

use crate::kernel::{Kernel, Lane, Sources, Targets};
use std::f64::consts::PI;

/// Precomputed spectra of the M2L kernels for one (kernel, order).
pub struct FftM2l {
    /// Points per edge.
    pub p: usize,
    /// Grid size per axis (`2p`).
    pub g: usize,
    /// Half-spectrum length in the last axis (`g/2 + 1`).
    pub nh: usize,
    /// Number of frequencies (`g * g * nh`).
    pub nf: usize,
    /// Source components of the equivalent kernel.
    pub sd: usize,
    /// Target components.
    pub td: usize,
    cos: Vec<f64>,
    sin: Vec<f64>,
    /// `cos`, `sin` of `2 pi (ga c mod g) / g`, `[c][ga]`: the first axis's twiddles.
    tw_cos: Vec<f64>,
    tw_sin: Vec<f64>,
    /// Lattice coordinates of each surface point.
    pub lattice: Vec<[usize; 3]>,
    /// The nonzero `(target component i, source component c)` blocks of the kernel, ordered by
    /// `c` then `i` (the wall's equivalent kernel is block diagonal: Stokes and two Laplace
    /// channels, 14 of 30 blocks).
    pub blocks: Vec<(usize, usize)>,
    /// The kernel spectra of the far offsets by frequency block, for
    /// [`FftM2l::accumulate_runs`]: `[f / RUN_BLOCK][kslot[k]][block][re, im][RUN_BLOCK]`.
    pub run_spectra: Vec<f64>,
    /// Slot of each offset index in [`FftM2l::run_spectra`] (`u16::MAX`: near offsets).
    pub kslot: Vec<u16>,
    row_groups: Option<RowGroups>,
}

impl FftM2l {
    /// Build for the equivalent kernel `e`, surface `surf` (unit cube grid with `p` per edge),
    /// radius `r` of both surfaces.
    pub fn new(e: &dyn Kernel, surf: &[[f64; 3]], p: usize, r: f64) -> FftM2l {
        let g = 2 * p;
        let nh = g / 2 + 1;
        let nf = g * g * nh;
        let cos: Vec<f64> = (0..g)
            .map(|j| (2.0 * PI * j as f64 / g as f64).cos())
            .collect();
        let sin: Vec<f64> = (0..g)
            .map(|j| (2.0 * PI * j as f64 / g as f64).sin())
            .collect();
        let lattice = surf
            .iter()
            .map(|q| {
                std::array::from_fn(|d| ((q[d] + 1.0) * (p - 1) as f64 / 2.0).round() as usize)
            })
            .collect();
        let (sd, td) = (e.source_dim(), e.target_dim());
        // The blocks a kernel couples (`ops::coupled_blocks`); the others are structural zeros.
        let mut blocks = Vec::new();
        let groups = crate::ops::coupled_blocks(e);
        for c in 0..sd {
            for i in 0..td {
                if groups.iter().any(|g| g.0.contains(&i) && g.1.contains(&c)) {
                    blocks.push((i, c));
                }
            }
        }
        let mut me = FftM2l {
            p,
            g,
            nh,
            nf,
            sd,
            td,
            tw_cos: (0..g * nh).map(|i| cos[(i / nh * (i % nh)) % g]).collect(),
            tw_sin: (0..g * nh).map(|i| sin[(i / nh * (i % nh)) % g]).collect(),
            cos,
            sin,
            lattice,
            blocks,
            run_spectra: Vec::new(),
            kslot: Vec::new(),
            row_groups: None,
        };
        // Source components are one bit each of a `u8` (`zero_components`).
        assert!(
            sd <= 8,
            "an equivalent kernel of at most 8 source components"
        );
        me.row_groups = row_groups(&me.blocks, sd, td);
        let h = 2.0 * r / (p - 1) as f64;
        // Lattice displacement of each grid index (wrap-around), the unused middle set to 0.
        let disp = |i: usize| -> Option<f64> {
            if i < p {
                Some(i as f64)
            } else if i > g - p {
                Some(i as f64 - g as f64)
            } else {
                None
            }
        };
        // The far offsets (`|k|_inf >= 2`), in index order, and each one's slot.
        let offsets: Vec<u16> = (0..343u16)
            .filter(|&idx| {
                let k = crate::tree::offset_from_index(idx);
                k.iter().map(|v| v.abs()).max().unwrap() >= 2
            })
            .collect();
        me.kslot = vec![u16::MAX; 343];
        for (slot, &idx) in offsets.iter().enumerate() {
            me.kslot[idx as usize] = slot as u16;
        }
        let krow = me.kernel_row();
        let per = offsets.len() * krow;
        let mut run = vec![0.0; (nf / RUN_BLOCK) * per];
        // The spectra of a batch of offsets at a time, then written by block (all of them at
        // once would double the peak of the setup).
        for batch in offsets.chunks(32) {
            use rayon::prelude::*;
            let spectra: Vec<(Vec<f64>, Vec<f64>)> = batch
                .par_iter()
                .map(|&idx| {
                    let k = crate::tree::offset_from_index(idx);

                    // Kernel values on the grid: targets x = -2k + h d, one unit source at 0.
                    let mut pts: [Vec<f64>; 3] = Default::default();
                    let mut valid = Vec::new();
                    for a in 0..g {
                        for b in 0..g {
                            for c in 0..g {
                                if let (Some(da), Some(db), Some(dc)) = (disp(a), disp(b), disp(c))
                                {
                                    pts[0].push(-2.0 * k[0] as f64 + h * da);
                                    pts[1].push(-2.0 * k[1] as f64 + h * db);
                                    pts[2].push(-2.0 * k[2] as f64 + h * dc);
                                    valid.push((a * g + b) * g + c);
                                }
                            }
                        }
                    }
                    let nt = valid.len();
                    let t = Targets {
                        x: &pts[0],
                        y: &pts[1],
                        z: &pts[2],
                    };
                    let nb = me.blocks.len();
                    let mut re = vec![0.0; nb * nf];
                    let mut im = vec![0.0; nb * nf];
                    for c in 0..sd {
                        let mut q = vec![0.0; sd];
                        q[c] = 1.0;
                        let s = Sources {
                            x: &[0.0],
                            y: &[0.0],
                            z: &[0.0],
                            q: &q,
                        };
                        let mut out = vec![0.0; td * nt];
                        e.p2p(&s, &t, &mut out);
                        for (bi, &(i, _)) in me.blocks.iter().enumerate().filter(|(_, b)| b.1 == c)
                        {
                            let mut grid = vec![0.0; g * g * g];
                            for (j, &gi) in valid.iter().enumerate() {
                                grid[gi] = out[i * nt + j];
                            }
                            let o = bi * nf;
                            me.forward(&grid, g, &mut re[o..o + nf], &mut im[o..o + nf]);
                        }
                    }
                    (re, im)
                })
                .collect();
            let nb = me.blocks.len();
            run.par_chunks_mut(per).enumerate().for_each(|(blk, out)| {
                for (&idx, (tr, ti)) in batch.iter().zip(&spectra) {
                    let o0 = me.kslot[idx as usize] as usize * krow;
                    for b in 0..nb {
                        let o = o0 + b * 2 * RUN_BLOCK;
                        let f = b * nf + blk * RUN_BLOCK;
                        out[o..o + RUN_BLOCK].copy_from_slice(&tr[f..f + RUN_BLOCK]);
                        out[o + RUN_BLOCK..o + 2 * RUN_BLOCK]
                            .copy_from_slice(&ti[f..f + RUN_BLOCK]);
                    }
                }
            });
        }
        me.run_spectra = run;
        me
    }

    /// Length of one offset's kernel in one block of [`FftM2l::run_spectra`].
    pub fn kernel_row(&self) -> usize {
        self.blocks.len() * 2 * RUN_BLOCK
    }

    /// Length of one source's spectrum in one block ([`FftM2l::accumulate_runs`]).
    pub fn source_row(&self) -> usize {
        self.sd * 2 * RUN_BLOCK
    }

    /// Writes the density spectra `sp` ([`FftM2l::density_spectrum`]) of consecutive
    /// sources into block `blk` of a block-major source array: `out` is that block from the
    /// first source's row on, each source [`FftM2l::source_row`] long, component `c` at
    /// `c * 2 RUN_BLOCK`, real then imaginary parts.
    pub fn write_source_rows(&self, sp: &[(Vec<f64>, Vec<f64>)], blk: usize, out: &mut [f64]) {
        const B: usize = RUN_BLOCK;
        for (i, (re, im)) in sp.iter().enumerate() {
            for c in 0..self.sd {
                let (o, f) = (i * self.source_row() + c * 2 * B, c * self.nf + blk * B);
                out[o..o + B].copy_from_slice(&re[f..f + B]);
                out[o + B..o + 2 * B].copy_from_slice(&im[f..f + B]);
            }
        }
    }

    /// Component `i` of target `j`'s spectrum, `out[f]`, from block-major accumulators `acc`
    /// (blocks `per` long, each target `td * RUN_BLOCK` of a block; real or imaginary parts).
    pub fn gather_target(&self, acc: &[f64], per: usize, j: usize, i: usize, out: &mut [f64]) {
        const B: usize = RUN_BLOCK;
        for blk in 0..self.nf / B {
            let o = blk * per + (j * self.td + i) * B;
            out[blk * B..(blk + 1) * B].copy_from_slice(&acc[o..o + B]);
        }
    }

    /// Bytes held by the kernel spectra.
    pub fn bytes(&self) -> usize {
        8 * self.run_spectra.len()
    }

    /// Forward real-to-half-complex DFT of a `g^3` grid whose nonzero entries have all indices
    /// `< extent`: `F[al][be][ga] = sum f[a][b][c] w^(al a + be b + ga c)`, `w = exp(-2 pi i / g)`,
    /// `ga <= g/2`. Output index `(al * g + be) * nh + ga`.
    pub fn forward(&self, grid: &[f64], extent: usize, re: &mut [f64], im: &mut [f64]) {
        let (g, nh, e) = (self.g, self.nh, extent);
        // Along c.
        let mut g1r = vec![0.0; e * e * nh];
        let mut g1i = vec![0.0; e * e * nh];
        for a in 0..e {
            for b in 0..e {
                let row = &grid[(a * g + b) * g..(a * g + b) * g + e];
                let o = (a * e + b) * nh;
                // By input, each over all the frequencies (a vector loop; the sums over `c`
                // in the same order as by frequency, and a zero input, most of a surface's
                // grid, adds nothing: the same bits).
                let (ur, ui) = (&mut g1r[o..o + nh], &mut g1i[o..o + nh]);
                for (c, &v) in row.iter().enumerate() {
                    if v == 0.0 {
                        continue;
                    }
                    let (tc, ts) = (&self.tw_cos[c * nh..][..nh], &self.tw_sin[c * nh..][..nh]);
                    for ga in 0..nh {
                        ur[ga] += v * tc[ga];
                        ui[ga] -= v * ts[ga];
                    }
                }
            }
        }
        // Along b.
        let mut g2r = vec![0.0; e * g * nh];
        let mut g2i = vec![0.0; e * g * nh];
        for a in 0..e {
            for be in 0..g {
                let o2 = (a * g + be) * nh;
                for b in 0..e {
                    let j = (be * b) % g;
                    let (cr, ci) = (self.cos[j], -self.sin[j]);
                    let o1 = (a * e + b) * nh;
                    for ga in 0..nh {
                        let (xr, xi) = (g1r[o1 + ga], g1i[o1 + ga]);
                        g2r[o2 + ga] += xr * cr - xi * ci;
                        g2i[o2 + ga] += xr * ci + xi * cr;
                    }
                }
            }
        }
        // Along a.
        re.iter_mut().for_each(|v| *v = 0.0);
        im.iter_mut().for_each(|v| *v = 0.0);
        for al in 0..g {
            for a in 0..e {
                let j = (al * a) % g;
                let (cr, ci) = (self.cos[j], -self.sin[j]);
                let src = a * g * nh;
                let dst = al * g * nh;
                for t in 0..g * nh {
                    let (xr, xi) = (g2r[src + t], g2i[src + t]);
                    re[dst + t] += xr * cr - xi * ci;
                    im[dst + t] += xr * ci + xi * cr;
                }
            }
        }
    }

    /// Inverse of [`FftM2l::forward`] (including the `1/g^3`), evaluated only at the surface
    /// lattice points; `out[s]` for surface point `s`.
    pub fn inverse_surface(&self, re: &[f64], im: &[f64], out: &mut [f64]) {
        let (g, nh, p) = (self.g, self.nh, self.p);
        // Along al -> a < p.
        let mut h1r = vec![0.0; p * g * nh];
        let mut h1i = vec![0.0; p * g * nh];
        for a in 0..p {
            for al in 0..g {
                let j = (al * a) % g;
                let (cr, ci) = (self.cos[j], self.sin[j]);
                let src = al * g * nh;
                let dst = a * g * nh;
                for t in 0..g * nh {
                    let (xr, xi) = (re[src + t], im[src + t]);
                    h1r[dst + t] += xr * cr - xi * ci;
                    h1i[dst + t] += xr * ci + xi * cr;
                }
            }
        }
        // Along be -> b < p.
        let mut h2r = vec![0.0; p * p * nh];
        let mut h2i = vec![0.0; p * p * nh];
        for a in 0..p {
            for b in 0..p {
                let o2 = (a * p + b) * nh;
                for be in 0..g {
                    let j = (be * b) % g;
                    let (cr, ci) = (self.cos[j], self.sin[j]);
                    let o1 = (a * g + be) * nh;
                    for ga in 0..nh {
                        let (xr, xi) = (h1r[o1 + ga], h1i[o1 + ga]);
                        h2r[o2 + ga] += xr * cr - xi * ci;
                        h2i[o2 + ga] += xr * ci + xi * cr;
                    }
                }
            }
        }
        // Along ga -> real c (Hermitian symmetry), only at surface points.
        let scale = 1.0 / (g * g * g) as f64;
        for (s, m) in self.lattice.iter().enumerate() {
            let o = (m[0] * p + m[1]) * nh;
            let c = m[2];
            let mut v = h2r[o];
            let sign = if c % 2 == 0 { 1.0 } else { -1.0 };
            v += sign * h2r[o + nh - 1];
            let mut j = c % g;
            for ga in 1..nh - 1 {
                // j = (ga c) mod g.
                v += 2.0 * (h2r[o + ga] * self.cos[j] - h2i[o + ga] * self.sin[j]);
                j += c;
                if j >= g {
                    j -= g;
                }
            }
            out[s] = v * scale;
        }
    }

    /// The components of an equivalent density (`d[c * n + s]`) that are all zero, one bit
    /// each (the channels of a box above the wall): their spectra are zero, and
    /// [`FftM2l::accumulate_runs`] skips them.
    pub fn zero_components(&self, d: &[f64]) -> u8 {
        let n = self.lattice.len();
        (0..self.sd).fold(0u8, |z, c| {
            let is_zero = d[c * n..(c + 1) * n].iter().all(|&v| v == 0.0);
            z | u8::from(is_zero) << c
        })
    }

    /// Spectrum of an equivalent density (`d[c * n + s]`): `[c][f]` real and imaginary parts.
    pub fn density_spectrum(&self, d: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (g, nf, n) = (self.g, self.nf, self.lattice.len());
        let mut re = vec![0.0; self.sd * nf];
        let mut im = vec![0.0; self.sd * nf];
        let mut grid = vec![0.0; g * g * g];
        let zero = self.zero_components(d);
        for c in 0..self.sd {
            if zero >> c & 1 == 1 {
                continue;
            }
            grid.iter_mut().for_each(|v| *v = 0.0);
            for (s, m) in self.lattice.iter().enumerate() {
                grid[(m[0] * g + m[1]) * g + m[2]] = d[c * n + s];
            }
            let o = c * nf;
            self.forward(&grid, self.p, &mut re[o..o + nf], &mut im[o..o + nf]);
        }
        (re, im)
    }
}

/// Consecutive target components with the same source components, for
/// [`FftM2l::run_lanes`].
#[derive(Clone, Copy, Debug, Default)]
struct RowGroup {
    /// The first target component; the group is `r0..r0 + nr`.
    r0: usize,
    nr: usize,
    /// Number of source components the group takes.
    nc: usize,
    /// Offset in a source row ([`FftM2l::source_row`]) of the `c`-th of them.
    sc: [usize; 8],
    /// Offset in a kernel row ([`FftM2l::kernel_row`]) of the block `(r0, c-th source
    /// component)`; those of `(r0 + i, ...)` follow it.
    cb: [usize; 8],
    /// The source components the group takes, one bit each.
    mask: u8,
}

/// The target components of a kernel in groups ([`row_groups`]).
#[derive(Clone, Copy, Debug, Default)]
struct RowGroups {
    list: [RowGroup; 8],
    len: usize,
}

/// The target components in runs of at most three with the same source components, or
/// `None` where [`FftM2l::run_lanes`] is not built for a group's shape (Stokes + source 4 x 3,
/// its pressure row 3 x 1, a Laplace channel or kernel 1 x 1, 4 x 1) or a group's blocks are
/// not consecutive (`blocks` ordered by source component, then target component).
fn row_groups(blocks: &[(usize, usize)], sd: usize, td: usize) -> Option<RowGroups> {
    if sd > 8 || td > 24 {
        return None;
    }
    let index = |i: usize, c: usize| blocks.iter().position(|&b| b == (i, c));
    let mask = |i: usize| (0..sd).fold(0u32, |m, c| m | (index(i, c).is_some() as u32) << c);
    let mut out = RowGroups::default();
    let mut i = 0;
    while i < td {
        let m = mask(i);
        if m == 0 {
            i += 1;
            continue;
        }
        let mut g = RowGroup {
            r0: i,
            ..Default::default()
        };
        while g.nr < 3 && i + g.nr < td && mask(i + g.nr) == m {
            g.nr += 1;
        }
        for c in (0..sd).filter(|&c| m >> c & 1 == 1) {
            let b0 = index(i, c)?;
            if (0..g.nr).any(|r| index(i + r, c) != Some(b0 + r)) {
                return None;
            }
            g.sc[g.nc] = c * 2 * RUN_BLOCK;
            g.cb[g.nc] = b0 * 2 * RUN_BLOCK;
            g.mask |= 1 << c;
            g.nc += 1;
        }
        if out.len == out.list.len() || !matches!((g.nc, g.nr), (4, 3) | (3, 1) | (4, 1) | (1, 1)) {
            return None;
        }
        out.list[out.len] = g;
        out.len += 1;
        i += g.nr;
    }
    Some(out)
}

/// The first `N` of eight.
fn first<const N: usize>(a: &[usize; 8]) -> &[usize; N] {
    a[..N].try_into().expect("N <= 8")
}

/// Frequencies per block of [`FftM2l::accumulate_runs`]: one 64-byte cache line of each
/// spectrum row (two AVX2 lanes). Every `nf = 4 p^2 (p + 1)` is a multiple of it.
pub const RUN_BLOCK: usize = 8;

impl FftM2l {
    /// `u^_j[i][f] += sum_(k, s) sum_c T^_k[i][c][f] rho^_s[c][f]` for each run `(j, r0, r1)`:
    /// target `j` and its interactions `pairs[r0..r1]`, in their order, each `(k, s)` an
    /// offset index and a source. Every array is block-major, `nf / RUN_BLOCK` blocks of
    /// `RUN_BLOCK` frequencies: `src` the sources' spectra (in a block, `s` at
    /// `s * source_row()`, component `c` at `+ c * 2 B`, real then imaginary parts), `ur`, `ui`
    /// the targets' accumulators (in a block, `[j][i][RUN_BLOCK]`), the kernels
    /// [`FftM2l::run_spectra`]. The blocks run in parallel, each target's sum in the same
    /// order whatever the threads. By block, what one interaction reads is a few contiguous
    /// cache lines (the spectra row by row were a page apart, a TLB miss a row), and a target's
    /// accumulators stay in registers over its run (`FftM2l::run_lanes`). Per frequency the
    /// operations are those of `FftM2l::run_any`, one frequency at a time, in the same order,
    /// on any CPU: the same bits.
    ///
    /// `zero[s]` (if given) has bit `c` set where source `s`'s component `c` is zero: a row
    /// group whose components are all zero for a source skips its pairs (the wall's harmonic
    /// channels, which only the image boxes carry). They would add exact zeros: the same bits.
    pub fn accumulate_runs(
        &self,
        runs: &[(usize, usize, usize)],
        pairs: &[(u16, u32)],
        zero: Option<&[u8]>,
        src: &[f64],
        ur: &mut [f64],
        ui: &mut [f64],
    ) {
        use rayon::prelude::*;
        const B: usize = RUN_BLOCK;
        let nblk = self.nf / B;
        assert!(src.len() % nblk == 0 && ur.len() == ui.len() && ur.len() % nblk == 0);
        let (kstride, sstride, per) = (
            self.run_spectra.len() / nblk,
            src.len() / nblk,
            ur.len() / nblk,
        );
        // Every row a run reads or writes is in its block (the same in every block), so the
        // unchecked loads below are in bounds.
        let (kr, sr) = (self.kernel_row(), self.source_row());
        if let Some(z) = zero {
            assert!(pairs.iter().all(|p| (p.1 as usize) < z.len()));
        }
        for &(j, r0, r1) in runs {
            assert!((j + 1) * self.td * B <= per);
            for &(k, s) in &pairs[r0..r1] {
                let ks = self.kslot[k as usize];
                assert!(ks != u16::MAX, "M2L spectrum for a far offset");
                assert!((ks as usize + 1) * kr <= kstride);
                assert!((s as usize + 1) * sr <= sstride);
            }
        }
        ur.par_chunks_mut(per)
            .zip(ui.par_chunks_mut(per))
            .enumerate()
            .for_each(|(blk, (ar, ai))| {
                let kern = &self.run_spectra[blk * kstride..(blk + 1) * kstride];
                let io = (kern, &src[blk * sstride..(blk + 1) * sstride], ar, ai);
                match (self.sd, self.td) {
                    (1, 1) => self.runs_shaped::<1>(runs, pairs, zero, io),
                    (4, 3) => self.runs_shaped::<3>(runs, pairs, zero, io),
                    (4, 4) => self.runs_shaped::<4>(runs, pairs, zero, io),
                    (6, 5) => self.runs_shaped::<5>(runs, pairs, zero, io),
                    (6, 6) => self.runs_shaped::<6>(runs, pairs, zero, io),
                    _ => self.runs_any(runs, pairs, io),
                }
            });
    }

    /// The runs on AVX2 lanes, by row groups ([`row_groups`]), where the CPU has AVX2 and FMA;
    /// else one frequency at a time.
    fn runs_shaped<const TD: usize>(
        &self,
        runs: &[(usize, usize, usize)],
        pairs: &[(u16, u32)],
        zero: Option<&[u8]>,
        io: (&[f64], &[f64], &mut [f64], &mut [f64]),
    ) {
        #[cfg(target_arch = "x86_64")]
        if crate::kernel::lane::has_f64x4() {
            if let Some(groups) = &self.row_groups {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx<const TD: usize>(
                    m: &FftM2l,
                    groups: &RowGroups,
                    runs: &[(usize, usize, usize)],
                    pairs: &[(u16, u32)],
                    zero: Option<&[u8]>,
                    io: (&[f64], &[f64], &mut [f64], &mut [f64]),
                ) {
                    use crate::kernel::lane::F64x4 as V;
                    let (kern, src, ur, ui) = io;
                    let tb = TD * RUN_BLOCK;
                    // A run's pairs without the sources a group would multiply by zeros (a
                    // run is the children of one parent: at most 8; a longer one, which the
                    // lists do not make, would keep all its pairs).
                    let mut kept = [(0u16, 0u32); 8];
                    for &(j, r0, r1) in runs {
                        let all = &pairs[r0..r1];
                        for g in &groups.list[..groups.len] {
                            let run = match zero {
                                Some(z) if all.len() <= kept.len() => {
                                    let mut n = 0;
                                    for &p in all {
                                        if z[p.1 as usize] & g.mask != g.mask {
                                            kept[n] = p;
                                            n += 1;
                                        }
                                    }
                                    &kept[..n]
                                }
                                _ => all,
                            };
                            if run.is_empty() {
                                continue;
                            }
                            let io = (
                                kern,
                                src,
                                &mut ur[j * tb..(j + 1) * tb],
                                &mut ui[j * tb..(j + 1) * tb],
                            );
                            let (r, cb, sc) = (g.r0, &g.cb, &g.sc);
                            // SAFETY (each arm): AVX2 and FMA enabled here; bounds asserted by
                            // `accumulate_runs`.
                            unsafe {
                                match (g.nc, g.nr) {
                                    (4, 3) => {
                                        m.run_lanes::<V, 4, 3>(first(cb), first(sc), r, run, io)
                                    }
                                    (3, 1) => {
                                        m.run_lanes::<V, 3, 1>(first(cb), first(sc), r, run, io)
                                    }
                                    (4, 1) => {
                                        m.run_lanes::<V, 4, 1>(first(cb), first(sc), r, run, io)
                                    }
                                    (1, 1) => {
                                        m.run_lanes::<V, 1, 1>(first(cb), first(sc), r, run, io)
                                    }
                                    _ => unreachable!("row_groups returns the shapes above"),
                                }
                            }
                        }
                    }
                }
                // SAFETY: AVX2 and FMA checked just above; bounds asserted by the caller.
                unsafe { avx::<TD>(self, groups, runs, pairs, zero, io) };
                return;
            }
        }
        self.runs_any(runs, pairs, io)
    }

    /// [`FftM2l::accumulate_runs`] for the target components `r0..r0 + TI` from `SC` source
    /// components (ascending, at `sc[c]` in a source row) on lanes of `V`: the `c`-th's kernel
    /// rows for these targets are consecutive blocks from `cb[c]` ([`row_groups`]), so every load is
    /// at a constant offset from one address an interaction and component. The real and
    /// imaginary parts sum their two products in separate accumulators (`kr x` and `ki y`,
    /// `kr y` and `ki x`): twelve chains of one multiply-add an interaction for three
    /// components, where chaining both products made each chain twice as long.
    ///
    /// # Safety
    /// The rows of the run are in `kern`, `src`, `ur` and `ui` (asserted by the caller) and
    /// the CPU has what `V` needs.
    #[inline(always)]
    unsafe fn run_lanes<V: Lane, const SC: usize, const TI: usize>(
        &self,
        cb: &[usize; SC],
        sc: &[usize; SC],
        r0: usize,
        run: &[(u16, u32)],
        io: (&[f64], &[f64], &mut [f64], &mut [f64]),
    ) {
        const B: usize = RUN_BLOCK;
        let (kern, src, ur, ui) = io;
        let (krow, srow) = (self.kernel_row(), self.source_row());
        let w = V::WIDTH;
        let zero = V::splat(0.0);
        let mut g = 0;
        while g + w <= B {
            let a = r0 * B + g;
            // SAFETY (every load and store): rows within the slices, as asserted.
            let mut pr: [V; TI] = std::array::from_fn(|i| unsafe { V::load_at(ur, a + i * B) });
            let mut pi: [V; TI] = std::array::from_fn(|i| unsafe { V::load_at(ui, a + i * B) });
            let mut qr = [zero; TI];
            let mut qi = [zero; TI];
            for &(k, s) in run {
                let kb = self.kslot[k as usize] as usize * krow + g;
                let sb = s as usize * srow + g;
                for c in 0..SC {
                    let sp = unsafe { src.get_unchecked(sb + sc[c]..) };
                    let kp = unsafe { kern.get_unchecked(kb + cb[c]..) };
                    let x = unsafe { V::load_at(sp, 0) };
                    let y = unsafe { V::load_at(sp, B) };
                    for i in 0..TI {
                        let kr = unsafe { V::load_at(kp, 2 * B * i) };
                        let ki = unsafe { V::load_at(kp, 2 * B * i + B) };
                        pr[i] = kr.mul_add(x, pr[i]);
                        qr[i] = ki.mul_add(y, qr[i]);
                        pi[i] = kr.mul_add(y, pi[i]);
                        qi[i] = ki.mul_add(x, qi[i]);
                    }
                }
            }
            for i in 0..TI {
                unsafe { (pr[i] - qr[i]).store_at(ur, a + i * B) };
                unsafe { (pi[i] + qi[i]).store_at(ui, a + i * B) };
            }
            g += w;
        }
    }

    /// Every run one frequency at a time ([`FftM2l::run_any`]).
    fn runs_any(
        &self,
        runs: &[(usize, usize, usize)],
        pairs: &[(u16, u32)],
        io: (&[f64], &[f64], &mut [f64], &mut [f64]),
    ) {
        let (kern, src, ur, ui) = io;
        for &(j, r0, r1) in runs {
            let tb = self.td * RUN_BLOCK;
            self.run_any(
                &pairs[r0..r1],
                kern,
                src,
                &mut ur[j * tb..(j + 1) * tb],
                &mut ui[j * tb..(j + 1) * tb],
            );
        }
    }

    /// One run one frequency at a time, any shape: the reference the lanes match.
    fn run_any(
        &self,
        run: &[(u16, u32)],
        kern: &[f64],
        src: &[f64],
        ur: &mut [f64],
        ui: &mut [f64],
    ) {
        const B: usize = RUN_BLOCK;
        let (krow, srow) = (self.kernel_row(), self.source_row());
        for f in 0..B {
            for i in 0..self.td {
                let (mut a, mut b) = (ur[i * B + f], ui[i * B + f]);
                let (mut qa, mut qb) = (0.0f64, 0.0f64);
                for &(k, s) in run {
                    let kb = self.kslot[k as usize] as usize * krow;
                    let sb = s as usize * srow;
                    // Blocks are ordered by source component, so for one `i` by `c`.
                    for (bl, &(bi_, c)) in self.blocks.iter().enumerate() {
                        if bi_ != i {
                            continue;
                        }
                        let q = kb + bl * 2 * B;
                        let (kr, ki) = (kern[q + f], kern[q + B + f]);
                        let (x, y) = (src[sb + c * 2 * B + f], src[sb + c * 2 * B + B + f]);
                        a = kr.mul_add(x, a);
                        qa = ki.mul_add(y, qa);
                        b = kr.mul_add(y, b);
                        qb = ki.mul_add(x, qb);
                    }
                }
                ur[i * B + f] = a - qa;
                ui[i * B + f] = b + qb;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{
        Laplace, StokesSource, StokesSourceLaplace2, StokesSourcePressure,
        StokesSourcePressureLaplace2,
    };

    /// The block products give the same bits on AVX2 lanes as one frequency at a time, for
    /// every equivalent kernel's shape (the wall's are block diagonal), also where they skip
    /// the sources whose components are zero, and the row groups the lanes need exist for
    /// all of them.
    #[test]
    fn lanes_match_one_frequency_at_a_time() {
        let kernels: [&dyn Kernel; 5] = [
            &Laplace,
            &StokesSource,
            &StokesSourcePressure,
            &StokesSourceLaplace2,
            &StokesSourcePressureLaplace2,
        ];
        for e in kernels {
            let p = 3;
            let fft = FftM2l::new(e, &crate::ops::surface(p), p, crate::ops::R_INNER);
            assert!(fft.row_groups.is_some(), "{}x{}", fft.sd, fft.td);
            let ns = 5;
            let mut seed = 3u64;
            let mut r = move || crate::test_rng::uniform(&mut seed) - 0.5;
            let nblk = fft.nf / RUN_BLOCK;
            let src: Vec<f64> = (0..nblk * ns * fft.source_row()).map(|_| r()).collect();
            let (nk, sstride) = (fft.run_spectra.len() / nblk, src.len() / nblk);
            let far: Vec<u16> = (0..343u16)
                .filter(|&k| fft.kslot[k as usize] != u16::MAX)
                .collect();
            let pairs: Vec<(u16, u32)> = (0..12)
                .map(|i| (far[(7 * i) % far.len()], (i % ns) as u32))
                .collect();
            let runs = [(0, 0, 5), (1, 5, 12), (0, 12, 12)];
            let per = 2 * fft.td * RUN_BLOCK;
            let u0: Vec<f64> = (0..nblk * per).map(|_| r()).collect();
            // The lanes' products (told `zero`) and every pair one frequency at a time.
            let both = |src: &[f64], zero: Option<&[u8]>| {
                let (mut ar, mut ai) = (u0.clone(), u0.iter().map(|v| -v).collect::<Vec<_>>());
                let (mut br, mut bi) = (ar.clone(), ai.clone());
                fft.accumulate_runs(&runs, &pairs, zero, src, &mut ar, &mut ai);
                for blk in 0..nblk {
                    let io = (
                        &fft.run_spectra[blk * nk..(blk + 1) * nk],
                        &src[blk * sstride..(blk + 1) * sstride],
                        &mut br[blk * per..(blk + 1) * per],
                        &mut bi[blk * per..(blk + 1) * per],
                    );
                    fft.runs_any(&runs, &pairs, io);
                }
                ((ar, ai), (br, bi))
            };
            let (lanes, one) = both(&src, None);
            assert_eq!(lanes, one);
            assert_ne!(lanes.0, u0);

            // Sources 1 and 3 with their last components zero (as a box above the wall in the
            // channels), told to the products: they skip those pairs, and the bits stay those
            // of every pair one frequency at a time.
            let mut src = src.clone();
            let cut = fft.sd.saturating_sub(2).max(1)..fft.sd;
            let mut zero = vec![0u8; ns];
            for blk in 0..nblk {
                for s in [1usize, 3] {
                    for c in cut.clone() {
                        let o = blk * sstride + s * fft.source_row() + c * 2 * RUN_BLOCK;
                        src[o..o + 2 * RUN_BLOCK].fill(0.0);
                        zero[s] |= 1 << c;
                    }
                }
            }
            let (lanes, one) = both(&src, Some(&zero));
            assert_eq!(lanes, one, "{}x{} with zero components", fft.sd, fft.td);
        }
    }
}
