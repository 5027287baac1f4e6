//! The energy books of the frictional path (docs/model.md §5.7, §9): the paper path's
//! ledger with rotation, the springs and the Hertz law in it.
//!
//! Every law is an acceleration of the particle it acts on, so the power of a pair splits
//! as on the paper's path (`engine/energy.rs`), now with the torques: with m̄ = (m_i + m_j)/2,
//!
//! ```text
//! m_i a·v_i − m_j a·v_j + τ_i ω_i + τ_j ω_j
//!   = m̄ (a_n v_n + a_t v_t) + (m_i − m_j)/2 (a·(v_i + v_j) + a_t (l_i ω_i − l_j ω_j)),
//! ```
//!
//! v_t the contact point's tangential velocity (§9.3). The first part changes the elastic
//! energy (m̄ Y δ²/2, or m̄ (2/5) Y_H |δ|^{5/2}) and dissipates m̄ (a dashpot's share)
//! and m̄ γ_s v_t²; its Coulomb share m̄ a_c v_t is the work of the springs and of sliding.
//! The energy held in the springs is ½ m̄ k_t ξ², and the frictional dissipation is the
//! Coulomb work less the change of that energy: sliding and γ_t, which the cap mixes, are
//! booked together. Then, for the exact dynamics and B = 0,
//!
//! ```text
//! Δ(translational + rotational + gravity + elastic + springs)
//!   = plate work − dissipated (normal) − dissipated (shear) − dissipated (friction)
//!     + asymmetry work,
//! ```
//!
//! and the residual measures the integration error. Energies in m0·m²/s².

use serde::Serialize;

use super::contacts::{touching_boundaries, touching_pairs, Kinematics};
use super::history::pair_key;
use super::law::{ContactForce, ContactLaw};
use super::step::Every;
use super::Frictional;
use crate::engine::boundary::{BoundaryEffects, BoundaryLaw};
use crate::engine::neighbours::NeighbourList;
use crate::engine::particles::Particles;
use crate::engine::plate::PlateNow;

/// The energies of a state of the frictional path, m0·m²/s².
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct FrictionEnergy {
    /// Σ ½ m v².
    pub translational: f64,
    /// Σ ½ I ω², I = ½ m r².
    pub rotational: f64,
    /// Σ m (g y − g_x x), x unwrapped.
    pub gravity: f64,
    /// The normal springs: Σ m̄ Y δ²/2 (or (2/5) Y_H |δ|^{5/2}) over pairs, with m_i at
    /// boundaries.
    pub elastic: f64,
    /// The tangential springs: Σ ½ m̄ k_t ξ² over touching contacts, m_i at boundaries.
    pub springs: f64,
}

impl FrictionEnergy {
    pub fn total(&self) -> f64 {
        self.translational + self.rotational + self.gravity + self.elastic + self.springs
    }
}

/// Rates of the flows at one instant, m0·m²/s³.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Powers {
    plate: f64,
    dissipated_normal: f64,
    dissipated_shear: f64,
    /// The Coulomb laws' power m̄ a_c v_t (springs and sliding together).
    coulomb: f64,
    asymmetry: f64,
}

/// The frictional path's flows, integrated over the run by the trapezoidal rule on the
/// powers at step ends.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct FrictionLedger {
    /// Work of the plate (and walls, which do none) on the particles.
    pub plate_work: f64,
    /// Taken by the normal dashpots.
    pub dissipated_normal: f64,
    /// Taken by the paper's shear γ_s on the contact points.
    pub dissipated_shear: f64,
    /// Taken by the Coulomb laws: their work less the change of the springs' energy.
    pub dissipated_friction: f64,
    /// Work of the mass asymmetry of pair forces and torques (zero when monodisperse).
    pub asymmetry_work: f64,
    /// The energies when the books were opened.
    pub initial: FrictionEnergy,
    #[serde(skip)]
    last: Powers,
    #[serde(skip)]
    last_springs: f64,
}

impl FrictionLedger {
    fn open(initial: FrictionEnergy, now: Powers) -> FrictionLedger {
        FrictionLedger {
            initial,
            last: now,
            last_springs: initial.springs,
            ..FrictionLedger::default()
        }
    }

    /// One step of `h` ending at powers `now` and springs' energy `springs`.
    fn record(&mut self, h: f64, now: Powers, springs: f64) {
        let half = 0.5 * h;
        let (a, b) = (&self.last, &now);
        self.plate_work += half * (a.plate + b.plate);
        self.dissipated_normal += half * (a.dissipated_normal + b.dissipated_normal);
        self.dissipated_shear += half * (a.dissipated_shear + b.dissipated_shear);
        self.asymmetry_work += half * (a.asymmetry + b.asymmetry);
        let coulomb_work = half * (a.coulomb + b.coulomb);
        self.dissipated_friction -= coulomb_work + (springs - self.last_springs);
        self.last = now;
        self.last_springs = springs;
    }

    /// Δ(energy) − (plate work − dissipation + asymmetry work): zero for exact dynamics.
    pub fn residual(&self, now: &FrictionEnergy) -> f64 {
        (now.total() - self.initial.total())
            - (self.plate_work
                - self.dissipated_normal
                - self.dissipated_shear
                - self.dissipated_friction
                + self.asymmetry_work)
    }
}

/// What the books read of a state.
pub(crate) struct View<'a> {
    pub particles: &'a Particles,
    pub neighbours: &'a NeighbourList,
    pub boundary_law: &'a BoundaryLaw,
    pub friction: &'a Frictional,
    pub plate: PlateNow,
    pub d0: f64,
    pub width: f64,
    pub periodic: bool,
    pub lid: bool,
}

/// What one contact contributes, as a visitor of [`View::contacts`] sees it.
struct Seen {
    /// The mass the relative part carries: m̄ for a pair, m_i at a boundary.
    mass: f64,
    law: ContactLaw,
    overlap: f64,
    xi: f64,
    force: ContactForce,
}

impl View<'_> {
    /// m = (d/d0)², in units of the mass of a d0 disk.
    fn mass_of_radius(&self, r: f64) -> f64 {
        (2.0 * r / self.d0).powi(2)
    }

    fn kinematics(&self) -> Kinematics<'_> {
        Kinematics::of(self.particles, self.width, self.periodic)
    }

    /// Calls `pair(seen, asymmetry)` for every touching pair and `boundary(seen, i, v_b)` for
    /// every boundary contact, with the forces of the current state (the springs as the
    /// last step left them, not advanced).
    fn contacts(
        &self,
        mut pair: impl FnMut(&Seen, f64),
        mut boundary: impl FnMut(&Seen, usize, (f64, f64)),
    ) {
        let k = self.kinematics();
        let f = self.friction;
        let law = f.pairs;
        touching_pairs(&k, self.neighbours, |c| {
            let key = pair_key(k.id[c.i], k.id[c.j]);
            let mut xi = f.history.pair(key);
            let force = law.force(&c.touch, &mut xi, 0.0);
            let (mi, mj) = (self.mass_of_radius(c.ri), self.mass_of_radius(c.rj));
            let (i, j) = (c.i, c.j);
            let spin = |i: usize| if k.omega.is_empty() { 0.0 } else { k.omega[i] };
            let sum = force.ax * (k.vx[i] + k.vx[j])
                + force.ay * (k.vy[i] + k.vy[j])
                + force.tangential * (c.li * spin(i) - c.lj * spin(j));
            let seen = Seen {
                mass: 0.5 * (mi + mj),
                law,
                overlap: c.touch.overlap,
                xi: f.history.pair(key),
                force,
            };
            pair(&seen, 0.5 * (mi - mj) * sum);
        });
        let laws = [f.plate, f.walls, f.walls];
        for i in 0..k.x.len() {
            let m = self.mass_of_radius(k.radius_of(i));
            let n = k.id[i] as usize;
            self.boundaries_of(&k, i, &mut |c| {
                let law = c.slot.map_or(f.lid, |s| laws[s]);
                let xi = c.slot.map_or(0.0, |s| f.history.boundary[s][n]);
                let mut trial = xi;
                let force = law.force(&c.touch, &mut trial, 0.0);
                let seen = Seen {
                    mass: m,
                    law,
                    overlap: c.touch.overlap,
                    xi,
                    force,
                };
                boundary(&seen, i, (c.vx, c.vy));
            });
        }
    }

    /// [`touching_boundaries`] for this geometry.
    fn boundaries_of(
        &self,
        k: &Kinematics,
        i: usize,
        visit: &mut dyn FnMut(&super::contacts::BoundaryTouch),
    ) {
        fn go<E: BoundaryEffects>(
            v: &View,
            k: &Kinematics,
            i: usize,
            visit: &mut dyn FnMut(&super::contacts::BoundaryTouch),
        ) {
            touching_boundaries::<E>(k, v.boundary_law, &v.plate, i, |c| visit(c));
        }
        match (!self.periodic, self.lid) {
            (true, true) => go::<Every<true, true>>(self, k, i, visit),
            (true, false) => go::<Every<true, false>>(self, k, i, visit),
            (false, true) => go::<Every<false, true>>(self, k, i, visit),
            (false, false) => go::<Every<false, false>>(self, k, i, visit),
        }
    }

    /// The energies of the state.
    pub fn state(&self) -> FrictionEnergy {
        let p = self.particles;
        let (g, gx) = (self.boundary_law.gravity, self.friction.gravity_x);
        let mut e = FrictionEnergy::default();
        for i in 0..p.len() {
            let r = p.radius_of(i);
            let m = self.mass_of_radius(r);
            e.translational += 0.5 * m * (p.vx[i] * p.vx[i] + p.vy[i] * p.vy[i]);
            if !p.omega.is_empty() {
                e.rotational += 0.25 * m * r * r * p.omega[i] * p.omega[i];
            }
            let x = if p.wraps.is_empty() {
                p.x[i]
            } else {
                p.x[i] + p.wraps[i] as f64 * self.width
            };
            e.gravity += m * (g * p.y[i] - gx * x);
        }
        // Pairs and boundaries summed apart (the visitors run interleaved), then added.
        let energies = |s: &Seen| {
            let spring = if s.law.tangential.mu > 0.0 {
                0.5 * s.mass * s.law.tangential.stiffness * s.xi * s.xi
            } else {
                0.0
            };
            (s.mass * s.law.elastic_energy(s.overlap), spring)
        };
        let (mut pairs, mut boundaries) = ((0.0, 0.0), (0.0, 0.0));
        self.contacts(
            |s, _| {
                let (el, sp) = energies(s);
                pairs.0 += el;
                pairs.1 += sp;
            },
            |s, _, _| {
                let (el, sp) = energies(s);
                boundaries.0 += el;
                boundaries.1 += sp;
            },
        );
        let (elastic, springs) = (pairs.0 + boundaries.0, pairs.1 + boundaries.1);
        e.elastic = elastic;
        e.springs = springs;
        e
    }

    /// The rates of every flow at this instant.
    fn powers(&self) -> Powers {
        let mut w = Powers::default();
        let rates = |w: &mut Powers, s: &Seen| {
            let f = &s.force;
            let elastic = s.law.elastic(s.overlap);
            w.dissipated_normal -= s.mass * (f.normal - elastic) * f.vn;
            w.dissipated_shear += s.mass * s.law.shear_damping * f.vt * f.vt;
            w.coulomb += s.mass * f.coulomb * f.vt;
        };
        let mut pairs = Powers::default();
        let mut boundaries = Powers::default();
        self.contacts(
            |s, asymmetry| {
                rates(&mut pairs, s);
                pairs.asymmetry += asymmetry;
            },
            |s, _, (bx, by)| {
                rates(&mut boundaries, s);
                boundaries.plate += s.mass * (s.force.ax * bx + s.force.ay * by);
            },
        );
        w.plate = boundaries.plate;
        w.dissipated_normal = pairs.dissipated_normal + boundaries.dissipated_normal;
        w.dissipated_shear = pairs.dissipated_shear + boundaries.dissipated_shear;
        w.coulomb = pairs.coulomb + boundaries.coulomb;
        w.asymmetry = pairs.asymmetry;
        w
    }

    /// Opens the books at this state.
    pub fn open(&self) -> FrictionLedger {
        FrictionLedger::open(self.state(), self.powers())
    }

    /// Adds the step of `h` that ended at this state.
    pub fn record(&self, ledger: &mut FrictionLedger, h: f64) {
        let springs = self.state().springs;
        ledger.record(h, self.powers(), springs);
    }
}

impl crate::engine::Simulation {
    /// The frictional path's view of the state for its books (`None` on the paper's path).
    fn friction_view(&self) -> Option<View<'_>> {
        let d = &self.now;
        let friction = d.friction.as_deref()?;
        Some(View {
            particles: &d.particles,
            neighbours: &d.neighbours,
            boundary_law: &d.boundary_law,
            friction,
            plate: d.plate.now(self.physics.width),
            d0: self.physics.d0,
            width: self.physics.width,
            periodic: self.effects.periodic,
            lid: self.effects.lid,
        })
    }

    /// The energies of the current state on the frictional path (docs/model.md §9),
    /// rotation and springs apart; `None` on the paper's path.
    pub fn friction_energy(&self) -> Option<FrictionEnergy> {
        self.friction_view().map(|v| v.state())
    }

    /// The frictional path's energy books since the start, if
    /// [`SimOptions::energy_ledger`](crate::engine::SimOptions::energy_ledger) is on.
    pub fn friction_ledger(&self) -> Option<&FrictionLedger> {
        self.now.friction.as_ref()?.ledger.as_ref()
    }

    /// Opens the books at the initial state if the options ask for them.
    pub(in crate::engine) fn open_friction_ledger(&mut self) {
        if !self.options.energy_ledger {
            return;
        }
        let ledger = self.friction_view().map(|v| v.open());
        if let Some(f) = self.now.friction.as_mut() {
            f.ledger = ledger;
        }
    }

    /// Books the step of `h` that just ended.
    pub(in crate::engine) fn record_friction_ledger(&mut self, h: f64) {
        let Some(mut ledger) = self.now.friction.as_mut().and_then(|f| f.ledger.take()) else {
            return;
        };
        if let Some(v) = self.friction_view() {
            v.record(&mut ledger, h);
        }
        if let Some(f) = self.now.friction.as_mut() {
            f.ledger = Some(ledger);
        }
    }
}
