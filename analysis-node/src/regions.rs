//! The two regions whose mean vertical velocities are the paper's v1 and v2.
//!
//! v1 is measured where the amplitude A(x) = A0 [1 - B cos(2πx/L)] is largest, the centre
//! x ∈ [0.4L, 0.6L). v2 is measured where the flow comes down: the edges
//! x ∈ [0, 0.1L) ∪ [0.9L, L) of a periodic box, or the strips within 2 d0 of each wall of a
//! box with walls (docs/model.md §5).
//!
//! Membership is a pair of comparisons against bounds precomputed once, so the per-particle
//! cost in the hot loop is a handful of branch-free instructions.

use msgs::scene::Sides;
use msgs::Scene;

/// Fraction of L where the centre region begins and ends.
const CENTRE_FROM: f64 = 0.4;
const CENTRE_TO: f64 = 0.6;
/// Fraction of L covered by each edge strip of a periodic box.
const PERIODIC_EDGE: f64 = 0.1;
/// Width of each wall strip, in d0.
const WALL_STRIP_D0: f64 = 2.0;

/// Bounds of the centre (v1) and edge (v2) regions, in m.
///
/// A particle is in the centre when `centre_from <= x < centre_to` and at the edge when
/// `x < edge_below || x >= edge_from`. For wall scenes the paper's "x > L - 2 d0" is taken
/// as `x >= L - 2 d0`; the two differ on a set of measure zero.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Regions {
    pub centre_from: f64,
    pub centre_to: f64,
    pub edge_below: f64,
    pub edge_from: f64,
}

impl Regions {
    /// The regions of docs/model.md §5 for a box of width `width` (L, m) and mean diameter `d0` (m).
    pub fn new(width: f64, d0: f64, sides: Sides) -> Self {
        let (edge_below, edge_from) = match sides {
            Sides::Periodic => (PERIODIC_EDGE * width, (1.0 - PERIODIC_EDGE) * width),
            Sides::Walls => (WALL_STRIP_D0 * d0, width - WALL_STRIP_D0 * d0),
        };
        Regions {
            centre_from: CENTRE_FROM * width,
            centre_to: CENTRE_TO * width,
            edge_below,
            edge_from,
        }
    }

    pub fn for_scene(scene: &Scene) -> Self {
        Regions::new(scene.width(), scene.d0(), scene.container.sides)
    }

    /// Whether `x` lies in the centre region (v1).
    #[inline(always)]
    pub fn in_centre(&self, x: f64) -> bool {
        (x >= self.centre_from) & (x < self.centre_to)
    }

    /// Whether `x` lies in the edge region (v2).
    #[inline(always)]
    pub fn in_edge(&self, x: f64) -> bool {
        (x < self.edge_below) | (x >= self.edge_from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periodic_regions_follow_the_fractions_of_l() {
        let r = Regions::new(20.0, 1.0, Sides::Periodic);
        assert!(
            r.in_centre(8.0) && r.in_centre(11.999) && !r.in_centre(12.0) && !r.in_centre(7.999)
        );
        assert!(r.in_edge(0.0) && r.in_edge(1.999) && !r.in_edge(2.0));
        assert!(r.in_edge(18.0) && r.in_edge(19.999) && !r.in_edge(17.999));
        assert!(!r.in_edge(10.0) && !r.in_centre(5.0) && !r.in_edge(5.0));
    }

    #[test]
    fn wall_regions_are_two_d0_strips() {
        // L = 46 d0 (Fig. 3a), d0 = 1 mm: the strips are [0, 2 mm) and [44 mm, 46 mm].
        let r = Regions::new(0.046, 0.001, Sides::Walls);
        assert!(r.in_edge(0.0005) && r.in_edge(0.00199) && !r.in_edge(0.00201));
        assert!(r.in_edge(0.0441) && r.in_edge(0.046) && !r.in_edge(0.0439));
        // The strips do not depend on L: 2 d0 is far narrower than 0.1 L here.
        assert!(!r.in_edge(0.004));
        assert!(r.in_centre(0.023));
    }
}
