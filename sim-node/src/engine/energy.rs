//! The energy ledger: where the energy of the bed comes from and where it goes.
//!
//! Every force of the paper carries the particle's own mass, so with masses m_i = (d_i/d0)²
//! (in units of the mass of a d0 disk) the power of a pair force splits into a part that
//! involves only the relative velocity, with the pair's mean mass m̄ = (m_i + m_j)/2,
//! and a part proportional to m_i − m_j that exists because the pair forces are not equal
//! and opposite for unequal sizes (MODEL.md §1):
//!
//! ```text
//! m_i a·v_i − m_j a·v_j = m̄ a·(v_i − v_j) + (m_i − m_j)/2 a·(v_i + v_j)
//! ```
//!
//! The first part is the change of the elastic energy m̄ Y δ²/2 and the dissipation
//! m̄ (γ v_n² + γ_s v_t²); the second is the "asymmetry work" (zero when monodisperse).
//! For the exact dynamics (and B = 0, where the plate's slope the model ignores vanishes)
//!
//! ```text
//! Δ(kinetic + gravity + elastic) = plate work − dissipated (normal) − dissipated (shear) + asymmetry work
//! ```
//!
//! and the residual of this balance measures the integration error. The ledger is a
//! diagnostic: it costs one extra pass over the pairs per step, and only when
//! [`super::SimOptions::energy_ledger`] is on.
//!
//! Energies are in m0·m²/s² (m0 the mass of a d0 disk), as ⟨E⟩ in the summaries.

use super::boundary::{for_each_boundary_contact, BoundaryLaw, Fx};
use super::contact::PairLaw;
use super::neighbours::{min_image, NeighbourList};
use super::particles::Particles;
use super::plate::PlateNow;
use serde::Serialize;

/// Energies of the state at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct EnergyState {
    pub kinetic: f64,
    /// Σ m_i g y_i.
    pub gravity: f64,
    /// Σ m̄ Y δ²/2 over pairs, plus Σ m_i Y δ²/2 over boundary contacts.
    pub elastic: f64,
}

impl EnergyState {
    pub fn total(&self) -> f64 {
        self.kinetic + self.gravity + self.elastic
    }
}

/// Rates of energy flow at one instant, in m0·m²/s³.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Powers {
    plate: f64,
    dissipated_normal: f64,
    dissipated_shear: f64,
    asymmetry: f64,
}

/// Energy flows integrated over the run (trapezoidal rule on the powers at step ends).
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct EnergyLedger {
    /// Work done by the plate on the particles.
    pub plate_work: f64,
    /// Energy removed by the normal dashpots (pairs and boundaries).
    pub dissipated_normal: f64,
    /// Energy removed by shear friction (pairs and boundaries).
    pub dissipated_shear: f64,
    /// Work of the mass asymmetry of pair forces (zero when monodisperse).
    pub asymmetry_work: f64,
    /// The state's energies when the ledger was opened.
    pub initial: EnergyState,
    #[serde(skip)]
    last: Powers,
}

impl EnergyLedger {
    /// Starts the books at a state with energies `initial` and powers `now`.
    pub fn open(initial: EnergyState, now: Powers) -> EnergyLedger {
        EnergyLedger {
            initial,
            last: now,
            ..Default::default()
        }
    }

    /// Adds one step of length `h` ending at powers `now` (trapezoidal rule).
    fn record(&mut self, h: f64, now: Powers) {
        let half = 0.5 * h;
        self.plate_work += half * (self.last.plate + now.plate);
        self.dissipated_normal += half * (self.last.dissipated_normal + now.dissipated_normal);
        self.dissipated_shear += half * (self.last.dissipated_shear + now.dissipated_shear);
        self.asymmetry_work += half * (self.last.asymmetry + now.asymmetry);
        self.last = now;
    }

    /// Δ(energy) − (plate work − dissipation + asymmetry work): zero for exact dynamics.
    pub fn residual(&self, now: &EnergyState) -> f64 {
        (now.total() - self.initial.total())
            - (self.plate_work - self.dissipated_normal - self.dissipated_shear
                + self.asymmetry_work)
    }
}

/// What the ledger needs to evaluate the state.
pub(crate) struct View<'a> {
    pub particles: &'a Particles,
    pub neighbours: &'a NeighbourList,
    pub pair_law: &'a PairLaw,
    pub boundary_law: &'a BoundaryLaw,
    pub plate: PlateNow,
    pub d0: f64,
    pub periodic: bool,
    /// The boundary candidates of the step (ascending; a superset of the particles that
    /// touch a boundary, see `BoundaryCandidates`): the rates visit only these.
    pub near: &'a [u32],
}

/// Every boundary effect on: the coefficients themselves are 0 where the scene has none.
type AllBoundaries<const WALLS: bool> = Fx<WALLS, true, true, true, true, true>;

impl View<'_> {
    fn mass(&self, i: usize) -> f64 {
        self.mass_of_radius(self.particles.radius_of(i))
    }

    /// m = (d/d0)², in units of the mass of a d0 disk.
    #[inline(always)]
    fn mass_of_radius(&self, r: f64) -> f64 {
        (2.0 * r / self.d0).powi(2)
    }

    /// Calls `visit(i, j, δ, n, m_i, m_j)` for every touching pair, with n the unit vector
    /// from i to j.
    fn for_each_pair(&self, visit: impl FnMut(usize, usize, f64, (f64, f64), f64, f64)) {
        match (!self.particles.radius.is_empty(), self.periodic) {
            (true, true) => self.pairs::<true, true>(visit),
            (true, false) => self.pairs::<true, false>(visit),
            (false, true) => self.pairs::<false, true>(visit),
            (false, false) => self.pairs::<false, false>(visit),
        }
    }

    /// [`View::for_each_pair`] for one set of effects.
    ///
    /// Most listed pairs do not touch (the list holds every pair within the skin): a test
    /// on the squared distance, slightly looser than `r < reach`, skips them before the
    /// square root; the minimum image is two compares, not a call to `round`; the effects
    /// are constants and masses are computed for touching pairs only. (The ledger was half of a
    /// headless Fig. 1 run; the touching pairs get the same bits as before.)
    #[inline(always)]
    fn pairs<const POLY: bool, const PERIODIC: bool>(
        &self,
        mut visit: impl FnMut(usize, usize, f64, (f64, f64), f64, f64),
    ) {
        let p = self.particles;
        let n = p.len();
        let list = &self.neighbours;
        let (owners, partners) = (&list.owners[..], &list.partners[..list.owners.len()]);
        let (x, y) = (&p.x[..n], &p.y[..n]);
        let radius = if POLY { &p.radius[..n] } else { &[][..] };
        let radius_of = |i: usize| if POLY { radius[i] } else { p.radius0 };
        let mass_of = |r: f64| self.mass_of_radius(r);
        let width = self.pair_law.width;
        let half_width = 0.5 * width;
        let m0 = mass_of(p.radius0);
        // One flat loop over the pairs (see `NeighbourList::owners`), in the list's order.
        for (&i, &j) in owners.iter().zip(partners) {
            let (i, j) = (i as usize, j as usize);
            let (ri, rj) = (radius_of(i), radius_of(j));
            let mut dx = x[j] - x[i];
            if PERIODIC {
                dx = min_image(dx, width, half_width);
            }
            let dy = y[j] - y[i];
            let reach = ri + rj;
            let d2 = dx * dx + dy * dy;
            if d2 >= reach * reach * (1.0 + 1e-9) {
                continue;
            }
            let r = d2.sqrt();
            if r < reach {
                let n = if r > 0.0 {
                    (dx / r, dy / r)
                } else {
                    (0.0, 1.0)
                };
                let (mi, mj) = if POLY {
                    (mass_of(ri), mass_of(rj))
                } else {
                    (m0, m0)
                };
                visit(i, j, r - reach, n, mi, mj);
            }
        }
    }

    fn for_each_boundary(&self, i: usize, touch: impl FnMut(super::boundary::BoundaryContact)) {
        let p = self.particles;
        let (law, plate, r) = (self.boundary_law, &self.plate, p.radius_of(i));
        if self.periodic {
            for_each_boundary_contact::<AllBoundaries<false>>(law, plate, p.x[i], p.y[i], r, touch)
        } else {
            for_each_boundary_contact::<AllBoundaries<true>>(law, plate, p.x[i], p.y[i], r, touch)
        }
    }

    pub fn state(&self) -> EnergyState {
        let p = self.particles;
        let y_stiff = self.pair_law.stiffness;
        let g = self.boundary_law.gravity;
        let mut e = EnergyState::default();
        for i in 0..p.len() {
            let m = self.mass(i);
            e.kinetic += 0.5 * m * (p.vx[i] * p.vx[i] + p.vy[i] * p.vy[i]);
            e.gravity += m * g * p.y[i];
            self.for_each_boundary(i, |c| {
                e.elastic += 0.5 * m * y_stiff * c.overlap * c.overlap
            });
        }
        self.for_each_pair(|_, _, overlap, _, mi, mj| {
            let mean_mass = 0.5 * (mi + mj);
            e.elastic += 0.5 * mean_mass * y_stiff * overlap * overlap;
        });
        e
    }

    /// The rates of every flow of the ledger at this instant.
    pub fn powers(&self) -> Powers {
        let p = self.particles;
        let (law, blaw) = (self.pair_law, self.boundary_law);
        let mut w = Powers::default();
        self.for_each_pair(|i, j, overlap, (nx, ny), mi, mj| {
            let (dvx, dvy) = (p.vx[i] - p.vx[j], p.vy[i] - p.vy[j]);
            let vn = dvx * nx + dvy * ny;
            let (tx, ty) = (-ny, nx);
            let vt = dvx * tx + dvy * ty;
            let mut normal = law.stiffness * overlap - law.normal_damping * vn;
            if law.clip_attraction && normal > 0.0 {
                normal = 0.0;
            }
            let damping_part = normal - law.stiffness * overlap;
            let mean_mass = 0.5 * (mi + mj);
            w.dissipated_normal -= mean_mass * damping_part * vn;
            w.dissipated_shear += mean_mass * law.shear_damping * vt * vt;
            // a_i = normal n − γ_s v_t t; asymmetry power (m_i − m_j)/2 · a_i·(v_i + v_j).
            let (ax, ay) = (
                normal * nx - law.shear_damping * vt * tx,
                normal * ny - law.shear_damping * vt * ty,
            );
            let (sx, sy) = (p.vx[i] + p.vx[j], p.vy[i] + p.vy[j]);
            w.asymmetry += 0.5 * (mi - mj) * (ax * sx + ay * sy);
        });
        // In index order as a loop over all particles would be, so the same sums.
        for &i in self.near {
            let i = i as usize;
            let m = self.mass(i);
            let (vx, vy) = (p.vx[i], p.vy[i]);
            self.for_each_boundary(i, |c| {
                let (dvx, dvy) = (vx - c.vx, vy - c.vy);
                let vn = dvx * c.nx + dvy * c.ny;
                let (tx, ty) = (-c.ny, c.nx);
                let vt = dvx * tx + dvy * ty;
                let mut normal = blaw.stiffness * c.overlap - blaw.normal_damping * vn;
                if blaw.clip_attraction && normal > 0.0 {
                    normal = 0.0;
                }
                let damping_part = normal - blaw.stiffness * c.overlap;
                w.dissipated_normal -= m * damping_part * vn;
                w.dissipated_shear += m * c.shear * vt * vt;
                // The force on the particle times the boundary's velocity is the boundary's work.
                let (ax, ay) = (
                    normal * c.nx - c.shear * vt * tx,
                    normal * c.ny - c.shear * vt * ty,
                );
                w.plate += m * (ax * c.vx + ay * c.vy);
            });
        }
        w
    }
}

impl EnergyLedger {
    /// Books one step of length `h` that ended at the state `view`.
    pub(crate) fn step(&mut self, h: f64, view: &View<'_>) {
        self.record(h, view.powers());
    }
}
