//! The three contact laws of the paper (eqs. 1a-c divided by m_i), pair by pair.
//!
//! Every force carries the particle's own mass, so accelerations do not depend on mass and
//! each pair is computed once and applied as ±a: exactly antisymmetric. The kernel is
//! generic over the effects a scene enables; a disabled effect is compiled out.

use super::neighbours::NeighbourList;
use super::particles::Particles;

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

/// Signature shared by every specialisation, so one can be picked at start-up.
pub type PairKernel = fn(&PairLaw, &NeighbourList, &mut Particles);

/// Adds the pair accelerations at the current positions and velocities to `ax, ay`, which
/// the integrator's first pass has cleared.
pub fn pair_accelerations<
    const DAMP: bool,
    const SHEAR: bool,
    const POLY: bool,
    const PERIODIC: bool,
>(
    law: &PairLaw,
    list: &NeighbourList,
    p: &mut Particles,
) {
    let Particles {
        x,
        y,
        vx,
        vy,
        ax,
        ay,
        radius,
        radius0,
        ..
    } = p;
    let n = x.len();
    let (x, y, vx, vy, radius, r0) = (&x[..n], &y[..n], &vx[..n], &vy[..n], &radius[..], *radius0);
    let (ax, ay) = (&mut ax[..n], &mut ay[..n]);
    let half_width = 0.5 * law.width;
    let (start, partners) = (&list.start[..n + 1], &list.partners[..]);
    for i in 0..n {
        let (xi, yi, vxi, vyi) = (x[i], y[i], vx[i], vy[i]);
        let ri = if POLY { radius[i] } else { r0 };
        let (mut axi, mut ayi) = (0.0, 0.0);
        for &j in &partners[start[i] as usize..start[i + 1] as usize] {
            let j = j as usize;
            let mut dx = x[j] - xi;
            if PERIODIC {
                if dx > half_width {
                    dx -= law.width;
                } else if dx < -half_width {
                    dx += law.width;
                }
            }
            let dy = y[j] - yi;
            let reach = if POLY { ri + radius[j] } else { 2.0 * r0 };
            let r2 = dx * dx + dy * dy;
            if r2 >= reach * reach {
                continue;
            }
            let r = r2.sqrt();
            // Coincident centres: a defined direction instead of 0/0.
            let (nx, ny) = if r > 0.0 {
                (dx / r, dy / r)
            } else {
                (0.0, 1.0)
            };
            let dvx = vxi - vx[j];
            let dvy = vyi - vy[j];
            // Coefficient of n in a_i: elastic Y δ (δ < 0) minus the dashpot γ (v_ij·n).
            let mut normal = law.stiffness * (r - reach);
            if DAMP {
                normal -= law.normal_damping * (dvx * nx + dvy * ny);
            }
            if law.clip_attraction && normal > 0.0 {
                normal = 0.0;
            }
            let mut pair_x = normal * nx;
            let mut pair_y = normal * ny;
            if SHEAR {
                // t = n rotated by +90°.
                let (tx, ty) = (-ny, nx);
                let tangential = law.shear_damping * (dvx * tx + dvy * ty);
                pair_x -= tangential * tx;
                pair_y -= tangential * ty;
            }
            axi += pair_x;
            ayi += pair_y;
            ax[j] -= pair_x;
            ay[j] -= pair_y;
        }
        ax[i] += axi;
        ay[i] += ayi;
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
