//! The spatial sort of every list build: each per-particle array is reordered by cell, so
//! that listed partners sit close in memory at any N.
//!
//! Each array is gathered into a spare buffer of the same length and the two are swapped:
//! one pass over the array instead of a gather and a copy back, no allocation after the
//! first build, and the gather is split over the pool's threads (with one serial reorder,
//! it was the largest part of a two-thread step that the other thread waited through).

use super::par::{Pool, Raw};

/// Below this many particles per thread a fork-join costs more than the gather.
const MIN_PER_THREAD: usize = 2048;

/// Spare buffers, one per element type, that trade places with the arrays they reorder.
#[derive(Debug, Default, Clone)]
pub struct Reorder {
    f64s: Vec<f64>,
    i32s: Vec<i32>,
    u32s: Vec<u32>,
}

/// The spare buffer for arrays of `T`.
pub trait Spare<T> {
    fn spare(&mut self) -> &mut Vec<T>;
}

impl Spare<f64> for Reorder {
    fn spare(&mut self) -> &mut Vec<f64> {
        &mut self.f64s
    }
}
impl Spare<i32> for Reorder {
    fn spare(&mut self) -> &mut Vec<i32> {
        &mut self.i32s
    }
}
impl Spare<u32> for Reorder {
    fn spare(&mut self) -> &mut Vec<u32> {
        &mut self.u32s
    }
}

impl Reorder {
    /// Reorders `v` by `perm` (new index k holds old index `perm[k]`); an empty `v` (an
    /// array the scene does not need) stays empty.
    pub fn apply<T>(&mut self, v: &mut Vec<T>, perm: &[u32], pool: &Pool)
    where
        T: Copy + Default + Send + Sync,
        Self: Spare<T>,
    {
        if v.is_empty() {
            return;
        }
        let n = v.len();
        assert_eq!(perm.len(), n, "a permutation of every particle");
        let spare = self.spare();
        spare.resize(n, T::default());
        let threads = (n / MIN_PER_THREAD).clamp(1, pool.threads());
        let (src, out) = (&v[..], Raw::new(spare));
        let gather = |lo: usize, hi: usize| {
            // SAFETY: each thread writes its own range lo..hi of the spare buffer.
            let out = unsafe { out.part(lo, hi) };
            for (slot, &from) in out.iter_mut().zip(&perm[lo..hi]) {
                *slot = src[from as usize];
            }
        };
        if threads == 1 {
            gather(0, n);
        } else {
            pool.run(&|t| {
                if t < threads {
                    gather(t * n / threads, (t + 1) * n / threads);
                }
            });
        }
        std::mem::swap(v, self.spare());
    }
}
