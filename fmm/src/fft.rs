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
//! transforms are a small part of the cost); the pointwise products run in long passes over
//! the frequencies (`Fmm::m2l_fft`), each register-blocked over the kernel's components
//! (`Hadamard::lanes`).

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
    /// Lattice coordinates of each surface point.
    pub lattice: Vec<[usize; 3]>,
    /// The nonzero `(target component i, source component c)` blocks of the kernel, ordered by
    /// `c` then `i` (the wall's equivalent kernel is block diagonal: Stokes and two Laplace
    /// channels, 14 of 30 blocks).
    pub blocks: Vec<(usize, usize)>,
    /// Spectra per offset index: `[block][f]` real then imaginary parts (None: near offsets).
    pub spectra: Vec<Option<(Vec<f64>, Vec<f64>)>>,
}

impl FftM2l {
    /// Build for the equivalent kernel `e`, surface `surf` (unit cube grid with `p` per edge),
    /// radius `r` of both surfaces.
    pub fn new(e: &dyn Kernel, surf: &[[f64; 3]], p: usize, r: f64) -> FftM2l {
        let g = 2 * p;
        let nh = g / 2 + 1;
        let nf = g * g * nh;
        let cos = (0..g)
            .map(|j| (2.0 * PI * j as f64 / g as f64).cos())
            .collect();
        let sin = (0..g)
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
            cos,
            sin,
            lattice,
            blocks,
            spectra: Vec::new(),
        };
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
        let spectra: Vec<Option<(Vec<f64>, Vec<f64>)>> = {
            use rayon::prelude::*;
            (0..343u16)
                .into_par_iter()
                .map(|idx| {
                    let k = crate::tree::offset_from_index(idx);
                    if k.iter().map(|v| v.abs()).max().unwrap() < 2 {
                        return None;
                    }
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
                    Some((re, im))
                })
                .collect()
        };
        me.spectra = spectra;
        me
    }

    /// Bytes held by the kernel spectra.
    pub fn bytes(&self) -> usize {
        self.spectra
            .iter()
            .flatten()
            .map(|(a, b)| 8 * (a.len() + b.len()))
            .sum()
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
                for ga in 0..nh {
                    let (mut sr, mut si) = (0.0, 0.0);
                    // j = (ga c) mod g, stepped (a division per term was most of this loop).
                    let mut j = 0;
                    for &v in row {
                        sr += v * self.cos[j];
                        si -= v * self.sin[j];
                        j += ga;
                        if j >= g {
                            j -= g;
                        }
                    }
                    g1r[o + ga] = sr;
                    g1i[o + ga] = si;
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

    /// Spectrum of an equivalent density (`d[c * n + s]`): `[c][f]` real and imaginary parts.
    pub fn density_spectrum(&self, d: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (g, nf, n) = (self.g, self.nf, self.lattice.len());
        let mut re = vec![0.0; self.sd * nf];
        let mut im = vec![0.0; self.sd * nf];
        let mut grid = vec![0.0; g * g * g];
        for c in 0..self.sd {
            grid.iter_mut().for_each(|v| *v = 0.0);
            for (s, m) in self.lattice.iter().enumerate() {
                grid[(m[0] * g + m[1]) * g + m[2]] = d[c * n + s];
            }
            let o = c * nf;
            self.forward(&grid, self.p, &mut re[o..o + nf], &mut im[o..o + nf]);
        }
        (re, im)
    }

    /// `u^[i][f0..f1] += sum_c T^_k[i][c][f] rho^[c][f]` for one interaction.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn accumulate(
        &self,
        k: u16,
        src_re: &[f64],
        src_im: &[f64],
        f0: usize,
        f1: usize,
        ur: &mut [f64],
        ui: &mut [f64],
    ) {
        self.accumulate_variant(true, k, src_re, src_im, f0, f1, ur, ui)
    }

    /// [`FftM2l::accumulate`] with the loop chosen (`registers`: the register-blocked loop, the
    /// default; else block by block, three target components a pass where they come in threes).
    #[allow(clippy::too_many_arguments)]
    #[doc(hidden)]
    #[inline]
    pub fn accumulate_variant(
        &self,
        registers: bool,
        k: u16,
        src_re: &[f64],
        src_im: &[f64],
        f0: usize,
        f1: usize,
        ur: &mut [f64],
        ui: &mut [f64],
    ) {
        let (tr, ti) = self.spectra[k as usize]
            .as_ref()
            .expect("M2L spectrum for a far offset");
        let a = Hadamard {
            nf: self.nf,
            blocks: &self.blocks,
            tr,
            ti,
            sr: src_re,
            si: src_im,
            f0,
            f1,
            sd: self.sd,
            td: self.td,
            registers,
        };
        a.run(ur, ui)
    }
}
/// One pointwise spectral product (kept as a struct so the SIMD wrappers stay small).
struct Hadamard<'a> {
    nf: usize,
    blocks: &'a [(usize, usize)],
    tr: &'a [f64],
    ti: &'a [f64],
    sr: &'a [f64],
    si: &'a [f64],
    f0: usize,
    f1: usize,
    sd: usize,
    td: usize,
    registers: bool,
}

impl Hadamard<'_> {
    /// The products, on the register-blocked loop for the equivalent kernels' shapes (Laplace,
    /// Stokes + source, with pressure, with the wall's two channels, and both; AVX2 and FMA
    /// when the CPU has them, else the same operations one frequency at a time: same bits), or
    /// the block-by-block loop for any other shape. Measured 2026-12-17, alternated in one
    /// build (2 threads, cube, 6 digits): M2L 0.82-0.95 s against 0.98-1.27 s block by block
    /// at 1e5 points, 1.66-1.79 s against 1.81-2.08 s with the wall, 8.6 s against 9.2-10.3 s
    /// at 1e6 (`--example hadamard_ab` for the loops alone).
    fn run(&self, ur: &mut [f64], ui: &mut [f64]) {
        if !self.registers {
            return self.by_block(ur, ui);
        }
        match (self.sd, self.td) {
            (1, 1) => self.regs::<1, 1>(ur, ui),
            (4, 3) => self.regs::<4, 3>(ur, ui),
            (4, 4) => self.regs::<4, 4>(ur, ui),
            (6, 5) => self.regs::<6, 5>(ur, ui),
            (6, 6) => self.regs::<6, 6>(ur, ui),
            _ => self.by_block(ur, ui),
        }
    }

    /// [`Hadamard::lanes`] over `f0..f1`: four frequencies a step on AVX2, the rest one by one.
    fn regs<const SD: usize, const TD: usize>(&self, ur: &mut [f64], ui: &mut [f64]) {
        let nf = self.nf;
        // The bounds every load and store below stays within.
        assert!(self.f0 <= self.f1 && self.f1 <= nf);
        assert!(self.sr.len() >= SD * nf && self.si.len() >= SD * nf);
        assert!(ur.len() >= TD * nf && ui.len() >= TD * nf);
        assert!(self.tr.len() >= self.blocks.len() * nf && self.ti.len() >= self.blocks.len() * nf);
        let mut off = [[usize::MAX; TD]; SD];
        for (b, &(i, c)) in self.blocks.iter().enumerate() {
            assert!(i < TD && c < SD);
            off[c][i] = b * nf;
        }
        let mut f = self.f0;
        #[cfg(target_arch = "x86_64")]
        if crate::kernel::lane::has_f64x4() {
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx<const SD: usize, const TD: usize>(
                h: &Hadamard<'_>,
                off: &[[usize; TD]; SD],
                f: (usize, usize),
                ur: &mut [f64],
                ui: &mut [f64],
            ) {
                // SAFETY: bounds asserted by the caller, AVX2 and FMA detected.
                unsafe { h.lanes::<crate::kernel::lane::F64x4, SD, TD>(off, f, ur, ui) }
            }
            use crate::kernel::lane::F64x4;
            let n4 = (self.f1 - f) / F64x4::WIDTH * F64x4::WIDTH;
            // SAFETY: AVX2 and FMA checked just above; indices within the asserted bounds.
            unsafe { avx::<SD, TD>(self, &off, (f, f + n4), ur, ui) };
            f += n4;
        }
        // SAFETY: f64 lanes; indices within the asserted bounds.
        unsafe { self.lanes::<f64, SD, TD>(&off, (f, self.f1), ur, ui) };
    }

    /// `u[i][f] += sum_c T[i][c][f] rho[c][f]` for `f` in `f.0..f.1` (a multiple of the lane
    /// width long), with the `TD` complex accumulators of a lane of frequencies in registers
    /// over all source components: each accumulator is read and written once per interaction
    /// and each source value loaded once (block by block, they were once per block).
    ///
    /// # Safety
    /// `f.1 <= nf`, the spectra and accumulators hold `SD`, `TD` and `blocks.len()` rows of
    /// `nf`, and the CPU has what `V` needs.
    #[inline(always)]
    unsafe fn lanes<V: Lane, const SD: usize, const TD: usize>(
        &self,
        off: &[[usize; TD]; SD],
        f: (usize, usize),
        ur: &mut [f64],
        ui: &mut [f64],
    ) {
        let nf = self.nf;
        let mut g = f.0;
        while g + V::WIDTH <= f.1 {
            // SAFETY (every load and store): `g + WIDTH <= f.1 <= nf` and rows as the contract.
            let mut ar: [V; TD] = std::array::from_fn(|i| unsafe { V::load_at(ur, i * nf + g) });
            let mut ai: [V; TD] = std::array::from_fn(|i| unsafe { V::load_at(ui, i * nf + g) });
            for c in 0..SD {
                let x = unsafe { V::load_at(self.sr, c * nf + g) };
                let y = unsafe { V::load_at(self.si, c * nf + g) };
                for i in 0..TD {
                    let o = off[c][i];
                    if o != usize::MAX {
                        let kr = unsafe { V::load_at(self.tr, o + g) };
                        let ki = unsafe { V::load_at(self.ti, o + g) };
                        ar[i] = kr.mul_add(x, (-ki).mul_add(y, ar[i]));
                        ai[i] = kr.mul_add(y, ki.mul_add(x, ai[i]));
                    }
                }
            }
            for i in 0..TD {
                unsafe { ar[i].store_at(ur, i * nf + g) };
                unsafe { ai[i].store_at(ui, i * nf + g) };
            }
            g += V::WIDTH;
        }
    }

    /// Block by block (any shape of kernel).
    fn by_block(&self, ur: &mut [f64], ui: &mut [f64]) {
        let (nf, f0, f1) = (self.nf, self.f0, self.f1);
        let len = f1 - f0;
        let bl = self.blocks;
        let mut b = 0;
        while b < bl.len() {
            let c = bl[b].1;
            let sr = &self.sr[c * nf + f0..c * nf + f1];
            let si = &self.si[c * nf + f0..c * nf + f1];
            // Three consecutive target components of one source component at a time (the
            // Stokes velocity), each source spectrum loaded once.
            if b + 2 < bl.len() && bl[b + 1] == (bl[b].0 + 1, c) && bl[b + 2] == (bl[b].0 + 2, c) {
                let i = bl[b].0;
                let (_, rest) = ur.split_at_mut(i * nf);
                let (u0, rest) = rest.split_at_mut(nf);
                let (u1, u2) = rest.split_at_mut(nf);
                let (_, rest) = ui.split_at_mut(i * nf);
                let (v0, rest) = rest.split_at_mut(nf);
                let (v1, v2) = rest.split_at_mut(nf);
                let (u0, u1, u2) = (&mut u0[f0..f1], &mut u1[f0..f1], &mut u2[f0..f1]);
                let (v0, v1, v2) = (&mut v0[f0..f1], &mut v1[f0..f1], &mut v2[f0..f1]);
                let (o0, o1, o2) = (b * nf + f0, (b + 1) * nf + f0, (b + 2) * nf + f0);
                let (a0, b0) = (&self.tr[o0..o0 + len], &self.ti[o0..o0 + len]);
                let (a1, b1) = (&self.tr[o1..o1 + len], &self.ti[o1..o1 + len]);
                let (a2, b2) = (&self.tr[o2..o2 + len], &self.ti[o2..o2 + len]);
                for f in 0..len {
                    let (x, y) = (sr[f], si[f]);
                    u0[f] += a0[f] * x - b0[f] * y;
                    v0[f] += a0[f] * y + b0[f] * x;
                    u1[f] += a1[f] * x - b1[f] * y;
                    v1[f] += a1[f] * y + b1[f] * x;
                    u2[f] += a2[f] * x - b2[f] * y;
                    v2[f] += a2[f] * y + b2[f] * x;
                }
                b += 3;
                continue;
            }
            let i = bl[b].0;
            let our = &mut ur[i * nf + f0..i * nf + f1];
            let oui = &mut ui[i * nf + f0..i * nf + f1];
            let o = b * nf + f0;
            let kr = &self.tr[o..o + len];
            let ki = &self.ti[o..o + len];
            for f in 0..len {
                our[f] += kr[f] * sr[f] - ki[f] * si[f];
                oui[f] += kr[f] * si[f] + ki[f] * sr[f];
            }
            b += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The register-blocked products give the same bits on AVX2 lanes as one frequency at a
    /// time, and agree with the block-by-block loop to rounding, for the wall's 6 x 5 shape
    /// (block diagonal: some blocks absent) over a range that is not a multiple of 4 long.
    #[test]
    fn register_loop_matches_lanes_and_blocks() {
        let (nf, sd, td) = (54, 6, 5);
        let mut blocks: Vec<(usize, usize)> = Vec::new();
        for c in 0..sd {
            for i in 0..td {
                if (c < 4 && i < 3) || (c >= 4 && i == c - 1) {
                    blocks.push((i, c));
                }
            }
        }
        let mut seed = 3u64;
        let mut r = move || crate::test_rng::uniform(&mut seed) - 0.5;
        let mut v = |n: usize| -> Vec<f64> { (0..n).map(|_| r()).collect() };
        let (tr, ti, sr, si) = (
            v(blocks.len() * nf),
            v(blocks.len() * nf),
            v(sd * nf),
            v(sd * nf),
        );
        let (u0r, u0i) = (v(td * nf), v(td * nf));
        let h = |registers| Hadamard {
            nf,
            blocks: &blocks,
            tr: &tr,
            ti: &ti,
            sr: &sr,
            si: &si,
            f0: 3,
            f1: 50,
            sd,
            td,
            registers,
        };
        let (mut ar, mut ai) = (u0r.clone(), u0i.clone());
        h(true).run(&mut ar, &mut ai);
        let mut off = [[usize::MAX; 5]; 6];
        for (b, &(i, c)) in blocks.iter().enumerate() {
            off[c][i] = b * nf;
        }
        let (mut br, mut bi) = (u0r.clone(), u0i.clone());
        // SAFETY: f64 lanes; the rows hold what the contract asks.
        unsafe { h(true).lanes::<f64, 6, 5>(&off, (3, 50), &mut br, &mut bi) };
        assert_eq!(ar, br);
        assert_eq!(ai, bi);
        let (mut cr, mut ci) = (u0r.clone(), u0i.clone());
        h(false).run(&mut cr, &mut ci);
        for (x, y) in ar.iter().chain(&ai).zip(cr.iter().chain(&ci)) {
            assert!((x - y).abs() < 1e-14, "{x} against {y}");
        }
        // Outside f0..f1 nothing moved.
        assert_eq!(ar[..3], u0r[..3]);
        assert_eq!(ar[50..nf], u0r[50..nf]);
    }
}
