//! Plate, side walls, lid and gravity: the per-particle terms.
//!
//! A plate or wall acts as a virtual particle of diameter d0 centred on its line at the
//! contact point (docs/model.md §2), with the same three laws and the plate's velocity. The plate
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
    const DAMP: bool = D;
    const LID: bool = L;
}

/// One contact of a particle with the plate, a wall or the lid, seen as a pair with a
/// virtual particle of diameter d0 (docs/model.md §2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundaryContact {
    /// δ = distance − (r_i + d0/2), negative while touching.
    pub overlap: f64,
    /// Unit vector from the particle towards the boundary.
    pub nx: f64,
    pub ny: f64,
    /// Velocity of the boundary at the contact point.
    pub vx: f64,
    pub vy: f64,
    /// γ_s of this boundary (0 where the scene switches it off).
    pub shear: f64,
    /// ∂z0/∂x of the plate at the contact, 0 for the walls and the lid: the slope that the
    /// force ignores and the energy ledger books (docs/model.md §5). The step does not read
    /// it, so the compiler drops its arithmetic there.
    pub slope: f64,
}

/// Calls `touch` for every boundary the particle at (x, y) with radius `radius` overlaps.
/// Both the step and the energy ledger enumerate contacts here, so they cannot disagree.
#[inline(always)]
pub fn for_each_boundary_contact<E: BoundaryEffects>(
    law: &BoundaryLaw,
    plate: &PlateNow,
    x: f64,
    y: f64,
    radius: f64,
    mut touch: impl FnMut(BoundaryContact),
) {
    let reach = radius + law.virtual_radius;
    // Cheap test against the highest the plate can be, before the cosine of A(x).
    if y - plate.max_height < reach {
        let (local, slope) = plate.local_amplitude_and_slope(x);
        let gap = y - local * plate.sin_phase;
        if gap < reach {
            let shear = if E::PLATE_SHEAR { law.plate_shear } else { 0.0 };
            let vy = local * plate.omega_cos_phase;
            touch(BoundaryContact {
                overlap: gap - reach,
                nx: 0.0,
                ny: -1.0,
                vx: 0.0,
                vy,
                shear,
                slope,
            });
        }
    }
    if E::WALLS {
        let shear = if E::WALL_SHEAR { law.wall_shear } else { 0.0 };
        if x < reach {
            touch(BoundaryContact {
                overlap: x - reach,
                nx: -1.0,
                ny: 0.0,
                vx: 0.0,
                vy: 0.0,
                shear,
                slope: 0.0,
            });
        }
        let gap = law.width - x;
        if gap < reach {
            touch(BoundaryContact {
                overlap: gap - reach,
                nx: 1.0,
                ny: 0.0,
                vx: 0.0,
                vy: 0.0,
                shear,
                slope: 0.0,
            });
        }
    }
    if E::LID {
        let gap = law.lid - y;
        if gap < reach {
            touch(BoundaryContact {
                overlap: gap - reach,
                nx: 0.0,
                ny: 1.0,
                vx: 0.0,
                vy: 0.0,
                shear: 0.0,
                slope: 0.0,
            });
        }
    }
}

/// Acceleration of one particle from every boundary it touches (gravity apart: the
/// integrators add it to every particle in their branch-free loops): the pair laws of
/// `contact.rs` with the boundary's velocity in place of the partner's.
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
    let (mut ax, mut ay) = (0.0, 0.0);
    for_each_boundary_contact::<E>(law, plate, x, y, radius, |c| {
        let (dvx, dvy) = (vx - c.vx, vy - c.vy);
        let mut normal = law.stiffness * c.overlap;
        if E::DAMP {
            normal -= law.normal_damping * (dvx * c.nx + dvy * c.ny);
        }
        if law.clip_attraction && normal > 0.0 {
            normal = 0.0;
        }
        ax += normal * c.nx;
        ay += normal * c.ny;
        if E::WALL_SHEAR || E::PLATE_SHEAR {
            let (tx, ty) = (-c.ny, c.nx);
            let tangential = c.shear * (dvx * tx + dvy * ty);
            ax -= tangential * tx;
            ay -= tangential * ty;
        }
    });
    (ax, ay)
}

/// The particles that can touch the plate, a side wall or the lid before the neighbour list
/// is next rebuilt, in index order.
///
/// The list is rebuilt before any particle is more than half the skin from where it was at
/// the build, so a particle farther than that plus its reach from every boundary (the plate
/// taken at the highest it can be, A0 (1 + |B|)) cannot touch one until then. The final
/// passes visit only these for the plate and walls (about one particle in ten in a bed of
/// ten layers) and treat the rest in loops without branches, which vectorise.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BoundaryCandidates {
    pub near: Vec<u32>,
    /// The plate's highest point assumed, m: a drive change that raises it forces a rebuild.
    pub plate_top: f64,
}

impl BoundaryCandidates {
    /// The candidates at positions `x, y` (the list build's), for a plate whose highest point
    /// is `plate_top`, with side walls if `walls`; `margin` is the displacement allowed
    /// before a rebuild, `radius(i)` the radius of particle i.
    pub fn rebuild(
        &mut self,
        law: &BoundaryLaw,
        plate_top: f64,
        walls: bool,
        margin: f64,
        x: &[f64],
        y: &[f64],
        radius: impl Fn(usize) -> f64,
    ) {
        // Rounding of the displacement test and of the sums here: a hair more is harmless.
        let margin = margin * (1.0 + 1e-9) + 1e-12;
        self.plate_top = plate_top;
        self.near.clear();
        for (i, (&xi, &yi)) in x.iter().zip(y).enumerate() {
            let reach = radius(i) + law.virtual_radius + margin;
            let near_plate = yi - plate_top < reach;
            let near_wall = walls && (xi < reach || law.width - xi < reach);
            let near_lid = law.lid - yi < reach;
            if near_plate || near_wall || near_lid {
                self.near.push(i as u32);
            }
        }
    }

    /// The candidates among particles `lo..hi`.
    #[inline]
    pub fn within(&self, lo: usize, hi: usize) -> &[u32] {
        let a = self.near.partition_point(|&i| (i as usize) < lo);
        let b = a + self.near[a..].partition_point(|&i| (i as usize) < hi);
        &self.near[a..b]
    }
}
