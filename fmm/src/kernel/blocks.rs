//! The free-space layer blocks of a small weighted point set at one target, for near-field
//! quadrature: each point's `3 x 3` contribution summed into a block, not applied to a
//! density.
//!
//! With `r = x - y_p` and `c_p = -3 w_p / (4 pi |r|^5)`, the double layer block is
//! `D = sum_p c_p (r . n_p) r r^T` (normals at the points) and the adjoint block
//! `A = sum_p c_p (r . n_x) r r^T` (the target's normal): both symmetric, returned as upper
//! triangles in the order `(00, 01, 02, 11, 12, 22)`. A point at the target adds nothing.
//!
//! Point `p` is summed in lane `p % 4`, lanes combined as `(l0 + l1) + (l2 + l3)`, on AVX2 and
//! on the portable path alike: the same bits whichever runs (see [`super::lane`]).

use super::{dot, inv_r, Arith, Lane, LANES};
use std::f64::consts::PI;

/// Points as structure-of-arrays: positions, normals and weights, all of one length.
#[derive(Clone, Copy, Debug)]
pub struct WeightedPoints<'a> {
    pub y: [&'a [f64]; 3],
    pub n: [&'a [f64]; 3],
    pub w: &'a [f64],
}

/// `(D, A)`: the double layer and adjoint blocks of `p` at the target `x`
/// with normal `nx`.
pub fn stresslet_blocks(x: [f64; 3], nx: [f64; 3], p: &WeightedPoints<'_>) -> ([f64; 6], [f64; 6]) {
    let len = p.w.len();
    assert!(
        p.y.iter().chain(&p.n).all(|v| v.len() == len),
        "one position, normal and weight per point"
    );
    #[cfg(target_arch = "x86_64")]
    if super::lane::has_f64x4() {
        // SAFETY: AVX2 and FMA were just detected.
        return unsafe { blocks_avx(x, nx, p) };
    }
    let mut acc = [[0.0; 12]; LANES];
    for j in 0..len {
        add_point(x, nx, p, j, &mut acc[j % LANES]);
    }
    reduce(&acc)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn blocks_avx(x: [f64; 3], nx: [f64; 3], p: &WeightedPoints<'_>) -> ([f64; 6], [f64; 6]) {
    use super::lane::F64x4;
    let len = p.w.len();
    let groups = len / LANES * LANES;
    let mut v = [F64x4::splat(0.0); 12];
    let mut j = 0;
    while j < groups {
        // SAFETY: `j + 4 <= groups <= len`, every array's length; AVX2 and FMA enabled here.
        unsafe { add_group(x, nx, p, j, &mut v) };
        j += LANES;
    }
    let mut acc = [[0.0; 12]; LANES];
    for (k, vk) in v.iter().enumerate() {
        let mut lanes = [0.0; LANES];
        // SAFETY: four doubles into four; AVX enabled here.
        unsafe { vk.store_at(&mut lanes, 0) };
        for l in 0..LANES {
            acc[l][k] = lanes[l];
        }
    }
    for j in groups..len {
        add_point(x, nx, p, j, &mut acc[j % LANES]);
    }
    reduce(&acc)
}

/// Points `j..j + 4` into the register accumulators.
///
/// # Safety
/// `j + 4 <= len`, and AVX2 and FMA available.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn add_group(
    x: [f64; 3],
    nx: [f64; 3],
    p: &WeightedPoints<'_>,
    j: usize,
    acc: &mut [super::lane::F64x4; 12],
) {
    use super::lane::F64x4;
    // SAFETY: by the caller's contract.
    let ld = |v: &[f64]| unsafe { F64x4::load_at(v, j) };
    let y = [ld(p.y[0]), ld(p.y[1]), ld(p.y[2])];
    let n = [ld(p.n[0]), ld(p.n[1]), ld(p.n[2])];
    accumulate(
        x.map(F64x4::splat),
        nx.map(F64x4::splat),
        y,
        n,
        ld(p.w),
        acc,
    );
}

/// Point `j` into one lane's accumulators.
#[inline(always)]
fn add_point(x: [f64; 3], nx: [f64; 3], p: &WeightedPoints<'_>, j: usize, acc: &mut [f64; 12]) {
    let y = [p.y[0][j], p.y[1][j], p.y[2][j]];
    let n = [p.n[0][j], p.n[1][j], p.n[2][j]];
    accumulate::<f64>(x, nx, y, n, p.w[j], acc);
}

/// One point's (or register's) terms added: `acc[..6]` the double layer, `acc[6..]` the
/// adjoint.
#[inline(always)]
fn accumulate<V: Lane>(x: [V; 3], nx: [V; 3], y: [V; 3], n: [V; 3], w: V, acc: &mut [V; 12]) {
    let r = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
    let ri = inv_r(r[0], r[1], r[2]);
    let ri2 = ri * ri;
    let c = w * (ri2 * ri2 * ri) * (-3.0 / (4.0 * PI));
    let cd = c * dot(r[0], r[1], r[2], n);
    let ca = c * dot(r[0], r[1], r[2], nx);
    let rr = [
        r[0] * r[0],
        r[0] * r[1],
        r[0] * r[2],
        r[1] * r[1],
        r[1] * r[2],
        r[2] * r[2],
    ];
    for k in 0..6 {
        acc[k] = cd.mul_add(rr[k], acc[k]);
        acc[6 + k] = ca.mul_add(rr[k], acc[6 + k]);
    }
}

fn reduce(acc: &[[f64; 12]; LANES]) -> ([f64; 6], [f64; 6]) {
    let s = |k: usize| (acc[0][k] + acc[1][k]) + (acc[2][k] + acc[3][k]);
    (std::array::from_fn(s), std::array::from_fn(|k| s(6 + k)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocks equal the sum of each point's closed-form term, `c (r . n) r r^T`, and the
    /// portable path gives the AVX2 path's bits, for point counts around the register width.
    #[test]
    fn blocks_are_the_sum_of_the_point_terms_on_every_path() {
        let mut seed = 11u64;
        let mut r = move || crate::test_rng::uniform(&mut seed) - 0.5;
        let (x, nx) = ([0.1, 0.2, 0.3], [0.6, 0.0, 0.8]);
        for len in [1usize, 3, 4, 9, 10, 13] {
            let cols: Vec<Vec<f64>> = (0..7).map(|_| (0..len).map(|_| r()).collect()).collect();
            let mut cols = cols;
            // One point at the target: it adds nothing.
            for d in 0..3 {
                cols[d][0] = [x[0], x[1], x[2]][d];
            }
            let p = WeightedPoints {
                y: [&cols[0], &cols[1], &cols[2]],
                n: [&cols[3], &cols[4], &cols[5]],
                w: &cols[6],
            };
            let (d, a) = stresslet_blocks(x, nx, &p);
            let mut acc = [[0.0; 12]; LANES];
            for j in 0..len {
                add_point(x, nx, &p, j, &mut acc[j % LANES]);
            }
            assert_eq!(
                (d, a),
                reduce(&acc),
                "portable and dispatched paths, {len} points"
            );
            let (mut de, mut ae) = ([0.0; 6], [0.0; 6]);
            for j in 1..len {
                let rv = [x[0] - cols[0][j], x[1] - cols[1][j], x[2] - cols[2][j]];
                let r2: f64 = rv.iter().map(|v| v * v).sum();
                let c = -3.0 * cols[6][j] / (4.0 * PI * r2 * r2 * r2.sqrt());
                let rn = rv[0] * cols[3][j] + rv[1] * cols[4][j] + rv[2] * cols[5][j];
                let rnx = rv[0] * nx[0] + rv[1] * nx[1] + rv[2] * nx[2];
                let rr = [
                    rv[0] * rv[0],
                    rv[0] * rv[1],
                    rv[0] * rv[2],
                    rv[1] * rv[1],
                    rv[1] * rv[2],
                    rv[2] * rv[2],
                ];
                for k in 0..6 {
                    de[k] += c * rn * rr[k];
                    ae[k] += c * rnx * rr[k];
                }
            }
            let scale = de.iter().chain(&ae).fold(0.0f64, |m, v| m.max(v.abs()));
            for k in 0..6 {
                assert!((d[k] - de[k]).abs() <= 1e-13 * scale, "{len}: {d:?} {de:?}");
                assert!((a[k] - ae[k]).abs() <= 1e-13 * scale, "{len}: {a:?} {ae:?}");
            }
        }
    }
}
