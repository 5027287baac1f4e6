//! The touching contacts of the frictional path, found once for the step and for the
//! energy ledger, so that the two cannot disagree.

use super::law::Touch;
use crate::engine::boundary::{for_each_boundary_contact, BoundaryEffects, BoundaryLaw};
use crate::engine::neighbours::{min_image, NeighbourList};
use crate::engine::particles::Particles;
use crate::engine::plate::PlateNow;

/// What the contacts are found from: the particles' positions and velocities (ω empty
/// without rotation), borrowed apart from their accelerations.
#[derive(Debug, Clone, Copy)]
pub struct Kinematics<'a> {
    pub x: &'a [f64],
    pub y: &'a [f64],
    pub vx: &'a [f64],
    pub vy: &'a [f64],
    pub omega: &'a [f64],
    pub radius: &'a [f64],
    pub radius0: f64,
    pub id: &'a [u32],
    /// L, m, and whether the sides are periodic.
    pub width: f64,
    pub periodic: bool,
}

/// The accelerations and angular accelerations the contacts add to.
pub struct Forces<'a> {
    pub ax: &'a mut [f64],
    pub ay: &'a mut [f64],
    pub alpha: &'a mut [f64],
}

impl<'a> Kinematics<'a> {
    pub fn of(p: &'a Particles, width: f64, periodic: bool) -> Kinematics<'a> {
        Kinematics {
            x: &p.x,
            y: &p.y,
            vx: &p.vx,
            vy: &p.vy,
            omega: &p.omega,
            radius: &p.radius,
            radius0: p.radius0,
            id: &p.id,
            width,
            periodic,
        }
    }

    /// [`Kinematics::of`] beside the arrays the contact forces add to, borrowed from the
    /// same particles at once.
    pub fn with_forces(
        p: &'a mut Particles,
        width: f64,
        periodic: bool,
    ) -> (Kinematics<'a>, Forces<'a>) {
        let Particles {
            x,
            y,
            vx,
            vy,
            ax,
            ay,
            radius,
            id,
            omega,
            alpha,
            radius0,
            ..
        } = p;
        let k = Kinematics {
            x,
            y,
            vx,
            vy,
            omega,
            radius,
            radius0: *radius0,
            id,
            width,
            periodic,
        };
        (k, Forces { ax, ay, alpha })
    }

    #[inline]
    pub fn radius_of(&self, i: usize) -> f64 {
        if self.radius.is_empty() {
            self.radius0
        } else {
            self.radius[i]
        }
    }

    #[inline]
    fn omega_of(&self, i: usize) -> f64 {
        if self.omega.is_empty() {
            0.0
        } else {
            self.omega[i]
        }
    }
}

/// A touching pair (i, j), n from i to j.
#[derive(Debug, Clone, Copy)]
pub struct PairTouch {
    pub i: usize,
    pub j: usize,
    pub ri: f64,
    pub rj: f64,
    /// Lever arms l = r + δ/2 (docs/model.md §9).
    pub li: f64,
    pub lj: f64,
    pub touch: Touch,
}

/// Calls `visit` for every touching pair of the list, in the list's order. The lever arm of
/// each disk reaches the middle of the overlap, l = r + δ/2, so that l_i + l_j is the
/// distance of the centres and the torques of a pair of equal disks cancel the moment of
/// their forces exactly (docs/model.md §9).
pub fn touching_pairs(k: &Kinematics, list: &NeighbourList, mut visit: impl FnMut(&PairTouch)) {
    let half_width = 0.5 * k.width;
    for (&i, &j) in list.owners().iter().zip(list.partners()) {
        let (i, j) = (i as usize, j as usize);
        let mut dx = k.x[j] - k.x[i];
        if k.periodic {
            dx = min_image(dx, k.width, half_width);
        }
        let dy = k.y[j] - k.y[i];
        let (ri, rj) = (k.radius_of(i), k.radius_of(j));
        let reach = ri + rj;
        let r2 = dx * dx + dy * dy;
        if r2 >= reach * reach {
            continue;
        }
        let r = r2.sqrt();
        // Coincident centres: a defined direction instead of 0/0, as on the paper's path.
        let (nx, ny) = if r > 0.0 {
            (dx / r, dy / r)
        } else {
            (0.0, 1.0)
        };
        let overlap = r - reach;
        let (li, lj) = (ri + 0.5 * overlap, rj + 0.5 * overlap);
        visit(&PairTouch {
            i,
            j,
            ri,
            rj,
            li,
            lj,
            touch: Touch {
                overlap,
                nx,
                ny,
                dvx: k.vx[i] - k.vx[j],
                dvy: k.vy[i] - k.vy[j],
                spin: k.omega_of(i) * li + k.omega_of(j) * lj,
            },
        });
    }
}

/// A touching boundary of one particle.
#[derive(Debug, Clone, Copy)]
pub struct BoundaryTouch {
    /// The spring's slot (`history::boundary_slot`): plate, left or right wall; none for the
    /// lid.
    pub slot: Option<usize>,
    pub lever: f64,
    pub touch: Touch,
    /// The boundary's velocity at the contact.
    pub vx: f64,
    pub vy: f64,
}

/// Calls `visit` for every boundary particle `i` touches: plate, side walls and lid, each
/// a virtual particle of diameter d0 at the contact (docs/model.md §2) that does not rotate.
#[inline]
pub fn touching_boundaries<E: BoundaryEffects>(
    k: &Kinematics,
    law: &BoundaryLaw,
    plate: &PlateNow,
    i: usize,
    mut visit: impl FnMut(&BoundaryTouch),
) {
    let r = k.radius_of(i);
    let omega = k.omega_of(i);
    for_each_boundary_contact::<E>(law, plate, k.x[i], k.y[i], r, |c| {
        let lever = r + 0.5 * c.overlap;
        visit(&BoundaryTouch {
            slot: super::history::boundary_slot(c.nx, c.ny),
            lever,
            touch: Touch {
                overlap: c.overlap,
                nx: c.nx,
                ny: c.ny,
                dvx: k.vx[i] - c.vx,
                dvy: k.vy[i] - c.vy,
                spin: omega * lever,
            },
            vx: c.vx,
            vy: c.vy,
        });
    });
}
