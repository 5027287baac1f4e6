//! The three contact laws of the paper (eqs. 1a-c divided by m_i), pair by pair.
//!
//! Every force carries the particle's own mass, so accelerations do not depend on mass and
//! each pair is computed once and applied as ±a: exactly antisymmetric. The kernel is
//! generic over the effects a scene enables; a disabled effect is compiled out.

use super::neighbours::{min_image, NeighbourList};
use super::particles::ParticlesRaw;

/// Pair coefficients, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairLaw {
    /// Y, s⁻².
    pub stiffness: f64,
    /// γ, s⁻¹.
    pub normal_damping: f64,
    /// γ_s, s⁻¹.
    pub shear_damping: f64,
    /// Clip the normal force so it never attracts (not the paper's law; off by default).
    pub clip_attraction: bool,
    /// L, m, for the minimum image.
    pub width: f64,
}

/// Signature shared by every specialisation, so one can be picked at start-up: adds the
/// accelerations of the listed pairs (i, j) with i in `lo..hi`.
pub type PairKernel = fn(&PairLaw, &NeighbourList, &ParticlesRaw, usize, usize);

/// Adds the pair accelerations at the current positions and velocities to `ax, ay`, which
/// the integrator's first pass has cleared, for the pairs listed under i in `lo..hi`.
///
/// Threads may run disjoint ranges at once as long as no two of them write the same
/// particle: the step's strips guarantee it (see `Simulation::advance`). The list's
/// invariants (`start.len() == n + 1`, every partner `< n`) are checked once here, so the
/// loop needs no bounds checks.
pub fn pair_accelerations<
    const DAMP: bool,
    const SHEAR: bool,
    const POLY: bool,
    const PERIODIC: bool,
>(
    law: &PairLaw,
    list: &NeighbourList,
    p: &ParticlesRaw,
    lo: usize,
    hi: usize,
) {
    let n = p.n;
    assert!(list.start.len() == n + 1 && hi <= n && lo <= hi);
    assert!(list.partners.len() == list.start[n] as usize);
    assert!(list.owners.len() == list.partners.len());
    assert!(!POLY || p.radius.len() == n);
    let r0 = p.radius0;
    let (width, half_width) = (law.width, 0.5 * law.width);
    let (a, b) = (list.start[lo] as usize, list.start[hi] as usize);
    let (owners, partners) = (&list.owners[a..b], &list.partners[a..b]);
    let (stiffness, damping, shear) = (law.stiffness, law.normal_damping, law.shear_damping);
    let clip = law.clip_attraction;
    // SAFETY: indices are < n by the asserts above and the list's construction; this range's
    // writes touch particles no other thread writes meanwhile (the caller's strips).
    unsafe {
        for (&i, &j) in owners.iter().zip(partners) {
            let (i, j) = (i as usize, j as usize);
            let (xi, yi) = (p.x.get(i), p.y.get(i));
            let mut dx = p.x.get(j) - xi;
            if PERIODIC {
                dx = min_image(dx, width, half_width);
            }
            let dy = p.y.get(j) - yi;
            let reach = if POLY {
                p.radius.get(i) + p.radius.get(j)
            } else {
                2.0 * r0
            };
            let r2 = dx * dx + dy * dy;
            if r2 >= reach * reach {
                continue;
            }
            let r = r2.sqrt();
            // Coincident centres: a defined direction instead of 0/0.
            let (nx, ny) = if r > 0.0 {
                let inv = 1.0 / r;
                (dx * inv, dy * inv)
            } else {
                (0.0, 1.0)
            };
            let dvx = p.vx.get(i) - p.vx.get(j);
            let dvy = p.vy.get(i) - p.vy.get(j);
            // Coefficient of n in a_i: elastic Y δ (δ < 0) minus the dashpot γ (v_ij·n).
            let mut normal = stiffness * (r - reach);
            if DAMP {
                normal -= damping * (dvx * nx + dvy * ny);
            }
            if clip && normal > 0.0 {
                normal = 0.0;
            }
            let mut pair_x = normal * nx;
            let mut pair_y = normal * ny;
            if SHEAR {
                // t = n rotated by +90°.
                let (tx, ty) = (-ny, nx);
                let tangential = shear * (dvx * tx + dvy * ty);
                pair_x -= tangential * tx;
                pair_y -= tangential * ty;
            }
            p.ax.set(i, p.ax.get(i) + pair_x);
            p.ay.set(i, p.ay.get(i) + pair_y);
            p.ax.set(j, p.ax.get(j) - pair_x);
            p.ay.set(j, p.ay.get(j) - pair_y);
        }
    }
}

macro_rules! pick_kernel {
    ($f:ident [$($acc:tt),*] []) => { $f::<$($acc),*> as _ };
    ($f:ident [$($acc:tt),*] [$b:expr $(, $rest:expr)*]) => {
        if $b { pick_kernel!($f [$($acc,)* true] [$($rest),*]) }
        else { pick_kernel!($f [$($acc,)* false] [$($rest),*]) }
    };
}
pub(crate) use pick_kernel;

/// The specialisation for this set of effects.
pub fn select_pair_kernel(damp: bool, shear: bool, poly: bool, periodic: bool) -> PairKernel {
    pick_kernel!(pair_accelerations [] [damp, shear, poly, periodic])
}
