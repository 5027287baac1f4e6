//! The tangential displacements ξ of the Cundall-Strack springs, kept by particle
//! identities: the neighbour list and the arrays are rebuilt and reordered, a contact and its
//! spring are not.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// The pairs' springs by key. The keys are two particle identities, never chosen from
/// outside, so a multiply-fold hash stands in for SipHash, which costs a large share of a
/// touching pair's evaluation (a lookup and an insertion per pair per step). The hash
/// changes no spring and no order of any sum: only where a key sits in the table.
type PairMap = HashMap<u64, f64, BuildHasherDefault<PairHasher>>;

/// The multiply-fold hash of [`PairMap`]: the 128-bit product of the key with an odd
/// constant (2⁶⁴/φ), its halves folded together, so both high and low bits depend on every
/// bit of the key.
#[derive(Debug, Clone, Copy, Default)]
pub struct PairHasher(u64);

#[inline]
fn fold(k: u64) -> u64 {
    let m = u128::from(k) * 0x9E37_79B9_7F4A_7C15_u128;
    (m as u64) ^ ((m >> 64) as u64)
}

impl Hasher for PairHasher {
    #[inline]
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = fold(self.0 ^ u64::from(b));
        }
    }

    #[inline]
    fn write_u64(&mut self, k: u64) {
        self.0 = fold(self.0 ^ k);
    }
}

/// The boundaries that carry a spring: the plate and the two side walls (the lid has none).
pub const BOUNDARIES: usize = 3;

/// Which boundary a contact is with, from its normal (particle towards boundary).
#[inline]
pub fn boundary_slot(nx: f64, ny: f64) -> Option<usize> {
    if ny < 0.0 {
        Some(0)
    } else if nx < 0.0 {
        Some(1)
    } else if nx > 0.0 {
        Some(2)
    } else {
        None
    }
}

/// ξ of every touching contact, m. A contact that opens loses its spring: only contacts
/// touching at a step are carried to the next.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct History {
    /// Pairs by [`pair_key`] of their identities.
    pairs: PairMap,
    /// The pairs touching in the step being evaluated.
    next: PairMap,
    /// Per boundary ([`boundary_slot`]), per particle identity; 0 when not touching.
    pub boundary: [Vec<f64>; BOUNDARIES],
}

/// The key of the pair of particles with identities `a` and `b`, either way round.
#[inline]
pub fn pair_key(a: u32, b: u32) -> u64 {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    (u64::from(lo) << 32) | u64::from(hi)
}

impl History {
    pub fn new(n: usize) -> History {
        History {
            boundary: std::array::from_fn(|_| vec![0.0; n]),
            ..History::default()
        }
    }

    /// ξ of a pair as the last step left it (0 for a new contact). Either particle may own
    /// the pair in the list: turning n round turns t round too, so v_t, and ξ its integral,
    /// are the same scalar seen from either side.
    #[inline]
    pub fn pair(&self, key: u64) -> f64 {
        self.pairs.get(&key).copied().unwrap_or(0.0)
    }

    /// Keeps a pair's ξ for the next step.
    #[inline]
    pub fn keep(&mut self, key: u64, xi: f64) {
        self.next.insert(key, xi);
    }

    /// Ends a step: the pairs kept replace the old ones, which opened.
    pub fn commit(&mut self) {
        std::mem::swap(&mut self.pairs, &mut self.next);
        self.next.clear();
    }

    /// Every pair's spring by key (in no particular order).
    pub fn pairs(&self) -> impl Iterator<Item = (u64, f64)> + '_ {
        self.pairs.iter().map(|(&k, &v)| (k, v))
    }

    /// The springs of a checkpoint ([`History::pairs`], and the boundaries' arrays).
    pub fn restore(&mut self, pairs: Vec<(u64, f64)>, boundary: Vec<Vec<f64>>) {
        self.pairs = pairs.into_iter().collect();
        self.next.clear();
        for (slot, v) in self.boundary.iter_mut().zip(boundary) {
            *slot = v;
        }
    }

    /// Forgets the pairs kept in an evaluation that is not committed.
    pub fn discard(&mut self) {
        self.next.clear();
    }
}
