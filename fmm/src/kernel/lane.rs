//! One arithmetic for the P2P pair formulas, run on one number or on a register of them.
//!
//! The pair formulas are written once, generic over [`Arith`]. The driver runs them on
//! [`F64x4`] (AVX2 and FMA, 4 sources a register) where the CPU has those, and on `f64`
//! otherwise and for the last sources of a block. Explicit registers rather than LLVM's
//! auto-vectoriser: with the multiply-adds fused into the accumulators, the Stokeslet direct sum
//! ran 1.4-1.5x faster than the auto-vectorised loop, which spills its accumulators
//! (`fmm/examples/kernel_cost.rs`). Both types do the same IEEE operations in the same order
//! (`mul_add` is one rounding on both), so a pair gives the same bits in a register lane as
//! alone, and the result does not depend on the instruction set.
//!
//! The single-precision near field (`kernel::run_f32`) runs the same formulas on [`F32x8`]
//! (8 sources a register) and on [`F32`] alone, with the same guarantee.

use std::ops::{Add, Mul, Neg, Sub};

/// The operations the pair formulas use, on a number or a register of numbers.
pub trait Arith:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Neg<Output = Self>
    + Mul<f64, Output = Self>
{
    /// Every lane `v` (rounded to the lane's precision).
    fn splat(v: f64) -> Self;
    /// `self * b + c`, rounded once.
    fn mul_add(self, b: Self, c: Self) -> Self;
    /// `1 / sqrt(self)`, or 0 where `self` is 0 (a select, not a branch).
    fn inv_sqrt_or_zero(self) -> Self;
}

/// An [`Arith`] of `f64` values that loads and stores `f64` slices.
pub trait Lane: Arith {
    /// Values in one `Self`.
    const WIDTH: usize;
    /// `v[j..j + WIDTH]`.
    ///
    /// # Safety
    /// `j + WIDTH <= v.len()`, and for a SIMD type the CPU features it needs.
    unsafe fn load_at(v: &[f64], j: usize) -> Self;
    /// Write into `v[j..j + WIDTH]`.
    ///
    /// # Safety
    /// As [`Lane::load_at`].
    unsafe fn store_at(self, v: &mut [f64], j: usize);
}

impl Arith for f64 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn mul_add(self, b: Self, c: Self) -> Self {
        f64::mul_add(self, b, c)
    }
    #[inline(always)]
    fn inv_sqrt_or_zero(self) -> Self {
        if self > 0.0 {
            1.0 / self.sqrt()
        } else {
            0.0
        }
    }
}

impl Lane for f64 {
    const WIDTH: usize = 1;
    #[inline(always)]
    unsafe fn load_at(v: &[f64], j: usize) -> Self {
        v[j]
    }
    #[inline(always)]
    unsafe fn store_at(self, v: &mut [f64], j: usize) {
        v[j] = self;
    }
}

/// One `f32`, for the last sources of a block in the single-precision near field (a newtype:
/// the formulas multiply by `f64` constants, which `f32` cannot implement).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct F32(pub f32);

macro_rules! f32_binary {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F32 {
            type Output = F32;
            #[inline(always)]
            fn $f(self, o: F32) -> F32 {
                F32(self.0 $op o.0)
            }
        }
    };
}
f32_binary!(Add, add, +);
f32_binary!(Sub, sub, -);
f32_binary!(Mul, mul, *);
impl Mul<f64> for F32 {
    type Output = F32;
    #[inline(always)]
    fn mul(self, o: f64) -> F32 {
        F32(self.0 * o as f32)
    }
}
impl Neg for F32 {
    type Output = F32;
    #[inline(always)]
    fn neg(self) -> F32 {
        F32(-self.0)
    }
}
impl Arith for F32 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        F32(v as f32)
    }
    #[inline(always)]
    fn mul_add(self, b: Self, c: Self) -> Self {
        F32(f32::mul_add(self.0, b.0, c.0))
    }
    #[inline(always)]
    fn inv_sqrt_or_zero(self) -> Self {
        F32(if self.0 > 0.0 {
            1.0 / self.0.sqrt()
        } else {
            0.0
        })
    }
}

#[cfg(target_arch = "x86_64")]
pub use avx::{F32x8, F64x4};

/// Whether this CPU runs [`F64x4`] (AVX2 and FMA): the one check before every function that
/// enables those features and makes one.
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn has_f64x4() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{Arith, Lane};
    use std::arch::x86_64::*;
    use std::ops::{Add, Mul, Neg, Sub};

    /// Four `f64` in one AVX register.
    ///
    /// Made only inside functions that enable AVX2 and FMA and are called after
    /// [`super::has_f64x4`] (the P2P driver in `kernel.rs`, the M2L products in `fft.rs`): that is
    /// the safety argument of every `unsafe` below.
    #[derive(Clone, Copy, Debug)]
    pub struct F64x4(__m256d);

    impl F64x4 {
        /// Four values from `v[j..j + 4]`.
        ///
        /// # Safety
        /// The CPU has AVX2 and FMA, and `j + 4 <= v.len()`.
        #[inline(always)]
        pub unsafe fn load(v: &[f64], j: usize) -> Self {
            debug_assert!(j + 4 <= v.len());
            // SAFETY: by the caller's contract.
            unsafe { F64x4(_mm256_loadu_pd(v.as_ptr().add(j))) }
        }
        /// The four lanes.
        #[inline(always)]
        pub fn to_array(self) -> [f64; 4] {
            let mut a = [0.0; 4];
            // SAFETY: an F64x4 exists only where AVX is available; `a` holds 4 doubles.
            unsafe { _mm256_storeu_pd(a.as_mut_ptr(), self.0) };
            a
        }
    }

    macro_rules! binary {
        ($tr:ident, $f:ident, $op:ident) => {
            impl $tr for F64x4 {
                type Output = F64x4;
                #[inline(always)]
                fn $f(self, o: F64x4) -> F64x4 {
                    // SAFETY: see the type's documentation.
                    F64x4(unsafe { $op(self.0, o.0) })
                }
            }
        };
    }
    binary!(Add, add, _mm256_add_pd);
    binary!(Sub, sub, _mm256_sub_pd);
    binary!(Mul, mul, _mm256_mul_pd);

    impl Mul<f64> for F64x4 {
        type Output = F64x4;
        #[inline(always)]
        fn mul(self, o: f64) -> F64x4 {
            self * F64x4::splat(o)
        }
    }
    impl Neg for F64x4 {
        type Output = F64x4;
        #[inline(always)]
        fn neg(self) -> F64x4 {
            // SAFETY: see the type's documentation. Flips the sign bit, as `-x` on f64.
            F64x4(unsafe { _mm256_xor_pd(self.0, _mm256_set1_pd(-0.0)) })
        }
    }

    impl Lane for F64x4 {
        const WIDTH: usize = 4;
        #[inline(always)]
        unsafe fn load_at(v: &[f64], j: usize) -> Self {
            // SAFETY: by the caller's contract.
            unsafe { F64x4::load(v, j) }
        }
        #[inline(always)]
        unsafe fn store_at(self, v: &mut [f64], j: usize) {
            assert!(j + 4 <= v.len());
            // SAFETY: in bounds (just checked); AVX by the caller's contract.
            unsafe { _mm256_storeu_pd(v.as_mut_ptr().add(j), self.0) }
        }
    }

    impl Arith for F64x4 {
        #[inline(always)]
        fn splat(v: f64) -> Self {
            // SAFETY: see the type's documentation.
            F64x4(unsafe { _mm256_set1_pd(v) })
        }
        #[inline(always)]
        fn mul_add(self, b: Self, c: Self) -> Self {
            // SAFETY: see the type's documentation (FMA checked with AVX2).
            F64x4(unsafe { _mm256_fmadd_pd(self.0, b.0, c.0) })
        }
        #[inline(always)]
        fn inv_sqrt_or_zero(self) -> Self {
            // SAFETY: see the type's documentation.
            unsafe {
                let inv = _mm256_div_pd(_mm256_set1_pd(1.0), _mm256_sqrt_pd(self.0));
                let positive = _mm256_cmp_pd(self.0, _mm256_setzero_pd(), _CMP_GT_OQ);
                F64x4(_mm256_and_pd(inv, positive))
            }
        }
    }

    /// Eight `f32` in one AVX register (the single-precision near field). Made under the same
    /// conditions as [`F64x4`], which is the safety argument of every `unsafe` below.
    #[derive(Clone, Copy, Debug)]
    pub struct F32x8(__m256);

    impl F32x8 {
        /// Eight values from `v[j..j + 8]`.
        ///
        /// # Safety
        /// The CPU has AVX2 and FMA, and `j + 8 <= v.len()`.
        #[inline(always)]
        pub unsafe fn load(v: &[f32], j: usize) -> Self {
            debug_assert!(j + 8 <= v.len());
            // SAFETY: by the caller's contract.
            unsafe { F32x8(_mm256_loadu_ps(v.as_ptr().add(j))) }
        }
        /// A mask of the lanes where `0 < self < bound`.
        #[inline(always)]
        pub fn positive_below(self, bound: f32) -> Self {
            // SAFETY: see the type's documentation.
            unsafe {
                let gt = _mm256_cmp_ps(self.0, _mm256_setzero_ps(), _CMP_GT_OQ);
                let lt = _mm256_cmp_ps(self.0, _mm256_set1_ps(bound), _CMP_LT_OQ);
                F32x8(_mm256_and_ps(gt, lt))
            }
        }
        /// Bitwise or (of masks).
        #[inline(always)]
        pub fn or(self, o: Self) -> Self {
            // SAFETY: see the type's documentation.
            F32x8(unsafe { _mm256_or_ps(self.0, o.0) })
        }
        /// Whether any lane of a mask is set.
        #[inline(always)]
        pub fn any(self) -> bool {
            // SAFETY: see the type's documentation.
            unsafe { _mm256_movemask_ps(self.0) != 0 }
        }
        /// The lanes 0..4 and 4..8, widened to `f64` (exact).
        #[inline(always)]
        pub fn widen(self) -> (F64x4, F64x4) {
            // SAFETY: see the type's documentation.
            unsafe {
                (
                    F64x4(_mm256_cvtps_pd(_mm256_castps256_ps128(self.0))),
                    F64x4(_mm256_cvtps_pd(_mm256_extractf128_ps::<1>(self.0))),
                )
            }
        }
    }

    macro_rules! binary32 {
        ($tr:ident, $f:ident, $op:ident) => {
            impl $tr for F32x8 {
                type Output = F32x8;
                #[inline(always)]
                fn $f(self, o: F32x8) -> F32x8 {
                    // SAFETY: see the type's documentation.
                    F32x8(unsafe { $op(self.0, o.0) })
                }
            }
        };
    }
    binary32!(Add, add, _mm256_add_ps);
    binary32!(Sub, sub, _mm256_sub_ps);
    binary32!(Mul, mul, _mm256_mul_ps);

    impl Mul<f64> for F32x8 {
        type Output = F32x8;
        #[inline(always)]
        fn mul(self, o: f64) -> F32x8 {
            self * F32x8::splat(o)
        }
    }
    impl Neg for F32x8 {
        type Output = F32x8;
        #[inline(always)]
        fn neg(self) -> F32x8 {
            // SAFETY: see the type's documentation. Flips the sign bit, as `-x` on f32.
            F32x8(unsafe { _mm256_xor_ps(self.0, _mm256_set1_ps(-0.0)) })
        }
    }

    impl Arith for F32x8 {
        #[inline(always)]
        fn splat(v: f64) -> Self {
            // SAFETY: see the type's documentation.
            F32x8(unsafe { _mm256_set1_ps(v as f32) })
        }
        #[inline(always)]
        fn mul_add(self, b: Self, c: Self) -> Self {
            // SAFETY: see the type's documentation.
            F32x8(unsafe { _mm256_fmadd_ps(self.0, b.0, c.0) })
        }
        #[inline(always)]
        fn inv_sqrt_or_zero(self) -> Self {
            // SAFETY: see the type's documentation. IEEE square root and division, as `F32`
            // does (not `rsqrt`, whose bits differ between CPUs).
            unsafe {
                let inv = _mm256_div_ps(_mm256_set1_ps(1.0), _mm256_sqrt_ps(self.0));
                let positive = _mm256_cmp_ps(self.0, _mm256_setzero_ps(), _CMP_GT_OQ);
                F32x8(_mm256_and_ps(inv, positive))
            }
        }
    }
}
