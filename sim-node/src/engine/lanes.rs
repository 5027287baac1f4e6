//! Helpers of the AVX2 pair loops (the force kernel in `contact.rs`, the ledger's rates in
//! `energy.rs`): four f64 lanes, loaded from four particle indices, with the scalar code's
//! selects and minimum image, so those loops run the scalar operations lane by lane.
//!
//! The value helpers are safe `#[target_feature]` functions (Rust 1.87): callable without
//! `unsafe` from the AVX2 kernels, which are picked after a run-time check, and into which
//! they inline. Only [`gather`], which loads, is `unsafe`.

use std::arch::x86_64::*;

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
