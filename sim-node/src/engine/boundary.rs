//! Plate, side walls, lid and gravity: the per-particle terms.
//!
//! A plate or wall acts as a virtual particle of diameter d0 centred on its line at the
//! contact point (MODEL.md §2), with the same three laws and the plate's velocity. The plate
//! normal is +y (the slope of A(x) is ignored). These terms are evaluated inside the
//! integrator's final pass, so gravity, plate, walls and the update cost one pass.

use super::plate::PlateNow;

/// Boundary coefficients, SI. Shear coefficients are 0 where the scene switches them off,
/// so the general kernel gives the same numbers as a specialised one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundaryLaw {
    pub stiffness: f64,
    pub normal_damping: f64,
    /// γ_s with the plate (0 if off).
    pub plate_shear: f64,
    /// γ_s with the side walls (0 if off).
    pub wall_shear: f64,
    pub gravity: f64,
    /// d0/2: radius of the virtual particle.
    pub virtual_radius: f64,
    pub width: f64,
    /// Lid height, m (f64::INFINITY without a lid).
    pub lid: f64,
    pub clip_attraction: bool,
}

/// The set of per-particle effects, as const parameters of the integrators' final pass.
pub trait BoundaryEffects {
    const WALLS: bool;
    const WALL_SHEAR: bool;
    const PLATE_SHEAR: bool;
    const GRAVITY: bool;
    const DAMP: bool;
    const LID: bool;
}

/// One combination of [`BoundaryEffects`].
#[derive(Debug, Clone, Copy)]
pub struct Fx<
    const W: bool,
    const WS: bool,
    const PS: bool,
    const G: bool,
    const D: bool,
    const L: bool,
>;

impl<
        const W: bool,
        const WS: bool,
        const PS: bool,
        const G: bool,
        const D: bool,
        const L: bool,
    > BoundaryEffects for Fx<W, WS, PS, G, D, L>
{
    const WALLS: bool = W;
    const WALL_SHEAR: bool = WS;
    const PLATE_SHEAR: bool = PS;
    const GRAVITY: bool = G;
    const DAMP: bool = D;
    const LID: bool = L;
}

/// Acceleration of one particle from gravity and every boundary it touches.
#[inline(always)]
pub fn boundary_acceleration<E: BoundaryEffects>(
    law: &BoundaryLaw,
    plate: &PlateNow,
    x: f64,
    y: f64,
    vx: f64,
    vy: f64,
    radius: f64,
) -> (f64, f64) {
    let mut ax = 0.0;
    let mut ay = if E::GRAVITY { -law.gravity } else { 0.0 };
    let reach = radius + law.virtual_radius;
    // Cheap test against the highest the plate can be, before the cosine of A(x).
    if y - plate.max_height < reach {
        let local = plate.local_amplitude(x);
        let gap = y - local * plate.sin_phase;
        if gap < reach {
            let mut up = -law.stiffness * (gap - reach);
            if E::DAMP {
                up -= law.normal_damping * (vy - local * plate.omega_cos_phase);
            }
            if law.clip_attraction && up < 0.0 {
                up = 0.0;
            }
            ay += up;
            if E::PLATE_SHEAR {
                ax -= law.plate_shear * vx;
            }
        }
    }
    if E::WALLS {
        if x < reach {
            let mut right = -law.stiffness * (x - reach);
            if E::DAMP {
                right -= law.normal_damping * vx;
            }
            if law.clip_attraction && right < 0.0 {
                right = 0.0;
            }
            ax += right;
            if E::WALL_SHEAR {
                ay -= law.wall_shear * vy;
            }
        }
        let gap = law.width - x;
        if gap < reach {
            let mut left = law.stiffness * (gap - reach);
            if E::DAMP {
                left -= law.normal_damping * vx;
            }
            if law.clip_attraction && left > 0.0 {
                left = 0.0;
            }
            ax += left;
            if E::WALL_SHEAR {
                ay -= law.wall_shear * vy;
            }
        }
    }
    if E::LID {
        let gap = law.lid - y;
        if gap < reach {
            let mut down = law.stiffness * (gap - reach);
            if E::DAMP {
                down -= law.normal_damping * vy;
            }
            if law.clip_attraction && down > 0.0 {
                down = 0.0;
            }
            ay += down;
        }
    }
    (ax, ay)
}
