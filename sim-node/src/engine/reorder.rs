//! The spatial sort of every list build: each per-particle array is reordered by cell, so
//! that listed partners sit close in memory at any N.
//!
//! Between two builds (a few tens of steps) few particles change cells, so the new order
//! leaves most particles where they were: 95-99.9 % of them in the wall scene at N = 10⁴,
//! 80-100 % in the Fig. 1 scene (every tenth build sampled). A [`Plan`] therefore lists the
//! places that change once per build and, while they are few, moves only those in every
//! array: their new values are first gathered into a small spare buffer, then scattered,
//! so no place is written before every source has been read. Otherwise each
//! array is gathered whole into a spare buffer of the same length and the two are swapped:
//! one pass over the array instead of a gather and a copy back, no allocation after the
//! first build, and the gather is split over the pool's threads (with one serial reorder,
//! it was the largest part of a two-thread step that the other thread waited through).
//! Either way the arrays end the same, bit for bit.

use super::par::{Pool, Raw};

/// Below this many particles per thread a fork-join costs more than the gather.
const MIN_PER_THREAD: usize = 2048;

/// Above one moved place in this many, the whole gather is cheaper than moving them one
/// by one (a moved place costs a scattered read and write per array, the gather a
/// sequential read and write per particle).
const SPARSE_BELOW: usize = 4;

/// Spare buffers, one per element type, that trade places with the arrays they reorder,
/// and the moved places of the current plan.
#[derive(Debug, Default, Clone)]
pub struct Reorder {
    spares: Spares,
    /// Places whose particle changes, ascending, and where each one's comes from.
    moved: Vec<u32>,
    from: Vec<u32>,
}

/// One spare buffer per element type of the per-particle arrays.
#[derive(Debug, Default, Clone)]
pub struct Spares {
    f64s: Vec<f64>,
    i32s: Vec<i32>,
    u32s: Vec<u32>,
}

/// The spare buffer for arrays of `T`.
pub trait Spare<T> {
    fn spare(&mut self) -> &mut Vec<T>;
}

impl Spare<f64> for Spares {
    fn spare(&mut self) -> &mut Vec<f64> {
        &mut self.f64s
    }
}
impl Spare<i32> for Spares {
    fn spare(&mut self) -> &mut Vec<i32> {
        &mut self.i32s
    }
}
impl Spare<u32> for Spares {
    fn spare(&mut self) -> &mut Vec<u32> {
        &mut self.u32s
    }
}

/// One permutation, ready to be applied to every per-particle array of a build.
#[derive(Debug)]
pub struct Plan<'a> {
    perm: &'a [u32],
    /// `Some((moved, from))` when few places change (see [`Reorder`]).
    sparse: Option<(&'a [u32], &'a [u32])>,
    spares: &'a mut Spares,
    pool: &'a Pool,
}

impl Reorder {
    /// Plans reordering by `perm` (new index k holds old index `perm[k]`): finds the places
    /// that change, in one pass (stopping early once they are too many).
    pub fn plan<'a>(&'a mut self, perm: &'a [u32], pool: &'a Pool) -> Plan<'a> {
        let n = perm.len();
        let limit = n / SPARSE_BELOW;
        self.moved.clear();
        // One slot past the limit, so that the pass may write before it counts.
        self.moved.resize(limit + 1, 0);
        let mut m = 0;
        for (k, &p) in perm.iter().enumerate() {
            self.moved[m] = k as u32;
            m += usize::from(p as usize != k);
            if m > limit {
                break;
            }
        }
        let sparse = if m <= limit {
            self.moved.truncate(m);
            self.from.clear();
            self.from
                .extend(self.moved.iter().map(|&k| perm[k as usize]));
            Some((&self.moved[..], &self.from[..]))
        } else {
            None
        };
        Plan {
            perm,
            sparse,
            spares: &mut self.spares,
            pool,
        }
    }
}

impl Plan<'_> {
    /// Reorders `v` by the plan's permutation; an empty `v` (an array the scene does not
    /// need) stays empty.
    pub fn apply<T>(&mut self, v: &mut Vec<T>)
    where
        T: Copy + Default + Send + Sync,
        Spares: Spare<T>,
    {
        if v.is_empty() {
            return;
        }
        let n = v.len();
        assert_eq!(self.perm.len(), n, "a permutation of every particle");
        let spare = self.spares.spare();
        if let Some((moved, from)) = self.sparse {
            // Every source read before any place is written (which alone makes this equal
            // to the whole gather).
            spare.clear();
            spare.extend(from.iter().map(|&j| v[j as usize]));
            for (&k, &value) in moved.iter().zip(spare.iter()) {
                v[k as usize] = value;
            }
            return;
        }
        spare.resize(n, T::default());
        let threads = (n / MIN_PER_THREAD).clamp(1, self.pool.threads());
        let (src, out, perm) = (&v[..], Raw::new(spare), self.perm);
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
            self.pool.run(&|t| {
                if t < threads {
                    gather(t * n / threads, (t + 1) * n / threads);
                }
            });
        }
        std::mem::swap(v, self.spares.spare());
    }

    /// Whether the plan moves only the places that change.
    #[cfg(test)]
    fn is_sparse(&self) -> bool {
        self.sparse.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Both ways of applying a plan give the plain gather's arrays, for permutations from
    /// the identity to a full shuffle, with several arrays per plan.
    #[test]
    fn sparse_and_whole_plans_reorder_like_a_gather() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let pool = Pool::new(2);
        let mut reorder = Reorder::default();
        let (mut sparse_seen, mut whole_seen) = (false, false);
        for n in [1usize, 2, 7, 100, 5000] {
            for swaps in [0, 1, 3, n / 20, n / 6, n] {
                let mut perm: Vec<u32> = (0..n as u32).collect();
                for _ in 0..swaps {
                    let (a, b) = (rng.gen_range(0..n), rng.gen_range(0..n));
                    perm.swap(a, b);
                }
                let xs: Vec<f64> = (0..n).map(|_| rng.gen()).collect();
                let ids: Vec<u32> = (0..n as u32).map(|i| i * 3 + 1).collect();
                let want_x: Vec<f64> = perm.iter().map(|&j| xs[j as usize]).collect();
                let want_id: Vec<u32> = perm.iter().map(|&j| ids[j as usize]).collect();
                let (mut x, mut id, mut empty) = (xs.clone(), ids.clone(), Vec::<i32>::new());
                let mut plan = reorder.plan(&perm, &pool);
                sparse_seen |= plan.is_sparse() && swaps > 0;
                whole_seen |= !plan.is_sparse();
                plan.apply(&mut x);
                plan.apply(&mut id);
                plan.apply(&mut empty);
                assert_eq!(x, want_x, "n {n}, {swaps} swaps");
                assert_eq!(id, want_id, "n {n}, {swaps} swaps");
                assert!(empty.is_empty());
            }
        }
        assert!(sparse_seen && whole_seen, "both ways tested");
    }
}
