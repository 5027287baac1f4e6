//! The arithmetic of the pair loops written once, for one `f64` (the scalar loops) and for
//! four in an AVX2 register ([`F4`], the AVX2 loops): the pair force of `contact.rs` and
//! the ledger's rates of `energy.rs` are generic over [`Lanes`], so both loops run the same
//! IEEE operations in the same order on each pair (no FMA) and agree bit for bit. Only the
//! loops differ: one pair at a time against four, loads against gathers.
//!
//! The AVX2 helpers are safe `#[target_feature]` functions (Rust 1.87): callable without
//! `unsafe` from the AVX2 kernels, which are picked after a run-time check, and into which
//! they inline. Only [`gather`], which loads, is `unsafe`.

/// What the pair arithmetic needs of a number: `f64`, or four of them ([`F4`]).
pub(crate) trait Lanes:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::Neg<Output = Self>
{
    /// A comparison's outcome, lane by lane.
    type Mask: Copy;
    fn splat(v: f64) -> Self;
    fn sqrt(self) -> Self;
    /// Where `self > 0` (false for NaN).
    fn positive(self) -> Self::Mask;
    /// Where `self < o` (false for NaN).
    fn less(self, o: Self) -> Self::Mask;
    /// `neighbours::min_image` of a separation, lane by lane (period `width`).
    fn min_image(self, width: f64) -> Self;
    /// `if mask { a } else { b }`, lane by lane.
    fn select(mask: Self::Mask, a: Self, b: Self) -> Self;
    /// 0 where positive, itself elsewhere (NaN included).
    #[inline(always)]
    fn zero_where_positive(self) -> Self {
        Self::select(self.positive(), Self::splat(0.0), self)
    }
}

impl Lanes for f64 {
    type Mask = bool;
    #[inline(always)]
    fn splat(v: f64) -> f64 {
        v
    }
    #[inline(always)]
    fn sqrt(self) -> f64 {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn positive(self) -> bool {
        self > 0.0
    }
    #[inline(always)]
    fn less(self, o: f64) -> bool {
        self < o
    }
    #[inline(always)]
    fn min_image(self, width: f64) -> f64 {
        super::neighbours::min_image(self, width, 0.5 * width)
    }
    #[inline(always)]
    fn select(mask: bool, a: f64, b: f64) -> f64 {
        if mask {
            a
        } else {
            b
        }
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use avx2::{gather, min_image, select, F4};

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::Lanes;

    /// Four f64 lanes; the operators are the IEEE ones, lane by lane (no FMA). Only AVX2
    /// code makes one: [`F4::new`] is an AVX2 function, and `Lanes::splat`, the one other
    /// way, is called by the AVX2 kernels alone (the type is crate-private). So its
    /// operators, which cannot be AVX2 functions (a trait's methods cannot), may use AVX
    /// instructions.
    #[derive(Clone, Copy)]
    pub(crate) struct F4(__m256d);

    impl F4 {
        #[inline]
        #[target_feature(enable = "avx2")]
        pub(crate) fn new(v: __m256d) -> F4 {
            F4(v)
        }

        #[inline(always)]
        pub(crate) fn get(self) -> __m256d {
            self.0
        }
    }

    macro_rules! op {
        ($tr:ident, $f:ident, $intr:ident) => {
            impl std::ops::$tr for F4 {
                type Output = F4;
                #[inline(always)]
                fn $f(self, o: F4) -> F4 {
                    // SAFETY: an F4 exists only where the CPU has AVX2 (see `F4`).
                    F4(unsafe { $intr(self.0, o.0) })
                }
            }
        };
    }
    op!(Add, add, _mm256_add_pd);
    op!(Sub, sub, _mm256_sub_pd);
    op!(Mul, mul, _mm256_mul_pd);
    op!(Div, div, _mm256_div_pd);

    impl std::ops::Neg for F4 {
        type Output = F4;
        #[inline(always)]
        fn neg(self) -> F4 {
            // SAFETY: as above.
            let sign = unsafe { _mm256_set1_pd(-0.0) };
            // SAFETY: as above. A sign flip, as scalar negation.
            F4(unsafe { _mm256_xor_pd(self.0, sign) })
        }
    }

    impl Lanes for F4 {
        type Mask = __m256d;
        #[inline(always)]
        fn splat(v: f64) -> F4 {
            // SAFETY: as above.
            F4(unsafe { _mm256_set1_pd(v) })
        }
        #[inline(always)]
        fn sqrt(self) -> F4 {
            // SAFETY: as above.
            F4(unsafe { _mm256_sqrt_pd(self.0) })
        }
        #[inline(always)]
        fn positive(self) -> __m256d {
            // SAFETY: as above.
            let zero = unsafe { _mm256_setzero_pd() };
            // SAFETY: as above.
            unsafe { _mm256_cmp_pd::<_CMP_GT_OQ>(self.0, zero) }
        }
        #[inline(always)]
        fn less(self, o: F4) -> __m256d {
            // SAFETY: as above.
            unsafe { _mm256_cmp_pd::<_CMP_LT_OQ>(self.0, o.0) }
        }
        #[inline(always)]
        fn min_image(self, width: f64) -> F4 {
            // SAFETY: as above.
            F4(unsafe { min_image(self.0, width) })
        }
        #[inline(always)]
        fn select(mask: __m256d, a: F4, b: F4) -> F4 {
            // SAFETY: as above.
            F4(unsafe { select(mask, a.0, b.0) })
        }
    }

    /// Four values of one array at four particle indices.
    ///
    /// # Safety
    /// AVX2; every index is within the array `base` points into, and no thread writes those
    /// elements meanwhile.
    #[inline(always)]
    #[expect(
        clippy::multiple_unsafe_ops_per_block,
        reason = "four loads under the one promise above"
    )]
    pub unsafe fn gather(base: *const f64, k: [usize; 4]) -> __m256d {
        // SAFETY: the caller's promise: each index is in the array and not being written.
        unsafe {
            _mm256_set_pd(
                *base.add(k[3]),
                *base.add(k[2]),
                *base.add(k[1]),
                *base.add(k[0]),
            )
        }
    }

    /// `if a { b } else { c }` lane by lane (`a` a comparison's mask).
    #[inline]
    #[target_feature(enable = "avx2")]
    pub fn select(a: __m256d, b: __m256d, c: __m256d) -> __m256d {
        _mm256_blendv_pd(c, b, a)
    }

    /// `neighbours::min_image` lane by lane: both tests on the difference before either
    /// correction, as its `if … else if …`.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub fn min_image(dx: __m256d, width: f64) -> __m256d {
        let half = 0.5 * width;
        let over = _mm256_cmp_pd::<_CMP_GT_OQ>(dx, _mm256_set1_pd(half));
        let under = _mm256_cmp_pd::<_CMP_LT_OQ>(dx, _mm256_set1_pd(-half));
        let w = _mm256_set1_pd(width);
        let wrapped = select(under, _mm256_add_pd(dx, w), dx);
        select(over, _mm256_sub_pd(dx, w), wrapped)
    }
}
