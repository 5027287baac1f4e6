//! The energy ledger: where the energy of the bed comes from and where it goes.
//!
//! Every force of the paper carries the particle's own mass, so with masses m_i = (d_i/d0)²
//! (in units of the mass of a d0 disk) the power of a pair force splits into a part that
//! involves only the relative velocity, with the pair's mean mass m̄ = (m_i + m_j)/2,
//! and a part proportional to m_i − m_j that exists because the pair forces are not equal
//! and opposite for unequal sizes (docs/model.md §1):
//!
//! ```text
//! m_i a·v_i − m_j a·v_j = m̄ a·(v_i − v_j) + (m_i − m_j)/2 a·(v_i + v_j)
//! ```
//!
//! The first part is the change of the elastic energy m̄ Y δ²/2 and the dissipation
//! m̄ (γ v_n² + γ_s v_t²); the second is the "asymmetry work" (zero when monodisperse).
//!
//! A modulated plate (B ≠ 0) adds one more term. Its contact's elastic energy m Y δ²/2 has
//! δ = y − z0(x, t) − reach, so it changes by −m Y δ ∂z0/∂x v_x as the particle moves along
//! the slope; but the model's plate force is along +y (the slope ignored, docs/model.md §2)
//! and does no work on v_x. That power, the "slope work", is booked on its own. For the
//! exact dynamics
//!
//! ```text
//! Δ(kinetic + gravity + elastic) = plate work + slope work − dissipated (normal) − dissipated (shear) + asymmetry work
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

use super::lanes::Lanes;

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
    slope: f64,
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
    /// The change of the plate contacts' elastic energy as particles move along a
    /// modulated plate's slope, which the vertical plate force does not pay for (zero when
    /// B = 0; see the module docs).
    pub slope_work: f64,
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
        self.slope_work += half * (self.last.slope + now.slope);
        self.last = now;
    }

    /// The powers at the last step's end (plate, normal and shear dissipation, asymmetry,
    /// slope): the next step's trapezoid starts from them, so a checkpoint keeps them.
    pub(crate) fn last_powers(&self) -> [f64; 5] {
        let l = &self.last;
        [
            l.plate,
            l.dissipated_normal,
            l.dissipated_shear,
            l.asymmetry,
            l.slope,
        ]
    }

    pub(crate) fn set_last_powers(&mut self, p: [f64; 5]) {
        self.last = Powers {
            plate: p[0],
            dissipated_normal: p[1],
            dissipated_shear: p[2],
            asymmetry: p[3],
            slope: p[4],
        };
    }

    /// Δ(energy) − (plate work + slope work − dissipation + asymmetry work): zero for exact
    /// dynamics.
    pub fn residual(&self, now: &EnergyState) -> f64 {
        (now.total() - self.initial.total())
            - (self.plate_work + self.slope_work - self.dissipated_normal - self.dissipated_shear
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
    /// Use the AVX2 pair loop of the rates where the CPU has it (same bits).
    pub simd: bool,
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
        self.pairs_from(0, visit)
    }

    /// [`View::for_each_pair`] from the list's pair `first` on.
    fn pairs_from(&self, first: usize, visit: impl FnMut(usize, usize, f64, (f64, f64), f64, f64)) {
        match (!self.particles.radius.is_empty(), self.periodic) {
            (true, true) => self.pairs::<true, true>(first, visit),
            (true, false) => self.pairs::<true, false>(first, visit),
            (false, true) => self.pairs::<false, true>(first, visit),
            (false, false) => self.pairs::<false, false>(first, visit),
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
        first: usize,
        mut visit: impl FnMut(usize, usize, f64, (f64, f64), f64, f64),
    ) {
        let p = self.particles;
        let n = p.len();
        let list = &self.neighbours;
        let m = list.owners().len();
        let (owners, partners) = (&list.owners()[first..], &list.partners()[first..m]);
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
        #[cfg(target_arch = "x86_64")]
        if self.simd && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2.
            unsafe { avx2::pair_powers(self, &mut w) };
        } else {
            self.for_each_pair(|i, j, overlap, n, mi, mj| {
                pair_power(&mut w, p, law, i, j, overlap, n, mi, mj)
            });
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.for_each_pair(|i, j, overlap, n, mi, mj| {
            pair_power(&mut w, p, law, i, j, overlap, n, mi, mj)
        });
        // In index order as a loop over all particles would be, so the same sums.
        for &i in self.near {
            let i = i as usize;
            let m = self.mass(i);
            let (vx, vy) = (p.vx[i], p.vy[i]);
            self.for_each_boundary(i, |c| {
                // −m Y δ ∂z0/∂x v_x (0 but at a modulated plate).
                w.slope -= m * blaw.stiffness * c.overlap * c.slope * vx;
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

/// Adds one touching pair's rates (overlap δ < 0, unit vector n from i to j, masses) to `w`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn pair_power(
    w: &mut Powers,
    p: &Particles,
    law: &PairLaw,
    i: usize,
    j: usize,
    overlap: f64,
    (nx, ny): (f64, f64),
    mi: f64,
    mj: f64,
) {
    let (dvx, dvy) = (p.vx[i] - p.vx[j], p.vy[i] - p.vy[j]);
    let (sx, sy) = (p.vx[i] + p.vx[j], p.vy[i] + p.vy[j]);
    let [dn, ds, asym] = pair_rates(law, overlap, nx, ny, dvx, dvy, sx, sy, mi, mj);
    w.dissipated_normal -= dn;
    w.dissipated_shear += ds;
    w.asymmetry += asym;
}

/// One touching pair's normal dissipation, shear dissipation and asymmetry power, from its
/// overlap, normal, relative velocity v_i − v_j, velocity sum v_i + v_j and masses: the
/// arithmetic of the scalar and the AVX2 loops, written once for `f64` and for four lanes.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn pair_rates<T: Lanes>(
    law: &PairLaw,
    overlap: T,
    nx: T,
    ny: T,
    dvx: T,
    dvy: T,
    sx: T,
    sy: T,
    mi: T,
    mj: T,
) -> [T; 3] {
    let (stiffness, damping, shear) = (
        T::splat(law.stiffness),
        T::splat(law.normal_damping),
        T::splat(law.shear_damping),
    );
    let vn = dvx * nx + dvy * ny;
    let (tx, ty) = (-ny, nx);
    let vt = dvx * tx + dvy * ty;
    let mut normal = stiffness * overlap - damping * vn;
    if law.clip_attraction {
        normal = normal.zero_where_positive();
    }
    let damping_part = normal - stiffness * overlap;
    let mean_mass = T::splat(0.5) * (mi + mj);
    // a_i = normal n − γ_s v_t t; asymmetry power (m_i − m_j)/2 · a_i·(v_i + v_j).
    let (ax, ay) = (normal * nx - shear * vt * tx, normal * ny - shear * vt * ty);
    [
        mean_mass * damping_part * vn,
        mean_mass * shear * vt * vt,
        T::splat(0.5) * (mi - mj) * (ax * sx + ay * sy),
    ]
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::super::lanes::{gather, min_image, select, F4};
    use super::{pair_rates, Powers, View};

    /// `View::mass_of_radius` on four lanes: (2 r / d0)².
    #[inline]
    #[target_feature(enable = "avx2")]
    fn mass(r: __m256d, two: __m256d, d0: __m256d) -> __m256d {
        let t = _mm256_div_pd(_mm256_mul_pd(two, r), d0);
        _mm256_mul_pd(t, t)
    }

    /// The pair part of [`View::powers`], four listed pairs at a time: each touching
    /// pair's rates with the scalar loop's operations ([`pair_rates`] on four lanes, the
    /// same distance tests and divisions), added into `w` pair by pair in list order, so
    /// the ledger's sums come out bit for bit the same.
    ///
    /// # Safety
    /// The CPU has AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn pair_powers(view: &View<'_>, w: &mut Powers) {
        let p = view.particles;
        let n = p.len();
        let list = view.neighbours;
        // Every listed index is < n by the list's construction (as the pair kernel relies on).
        assert!(list.start().len() == n + 1 && list.owners().len() == list.partners().len());
        let (owners, partners) = (list.owners(), list.partners());
        let poly = !p.radius.is_empty();
        assert!(!poly || p.radius.len() == n);
        let (x, y, vx, vy) = (p.x.as_ptr(), p.y.as_ptr(), p.vx.as_ptr(), p.vy.as_ptr());
        let law = view.pair_law;
        let d0 = view.d0;
        let m0 = view.mass_of_radius(p.radius0);
        let whole = owners.len() / 4 * 4;
        // Only the loads and gathers below are unsafe: every index is < n (the list's
        // build checked them, the asserts above tie the list to these particles), the one
        // reason each `SAFETY` below stands on.
        let loose = _mm256_set1_pd(1.0 + 1e-9);
        let (zero, one, two) = (
            _mm256_setzero_pd(),
            _mm256_set1_pd(1.0),
            _mm256_set1_pd(2.0),
        );
        let d04 = _mm256_set1_pd(d0);
        let radius = p.radius.as_ptr();
        let mut k = 0;
        while k < whole {
            // SAFETY: k + 3 < whole <= owners.len().
            let i = [0, 1, 2, 3].map(|l| unsafe { *owners.get_unchecked(k + l) } as usize);
            // SAFETY: likewise for the partners.
            let j = [0, 1, 2, 3].map(|l| unsafe { *partners.get_unchecked(k + l) } as usize);
            k += 4;
            let (ri, rj) = if poly {
                // SAFETY: i, j < n (see above).
                (unsafe { gather(radius, i) }, unsafe { gather(radius, j) })
            } else {
                let r = _mm256_set1_pd(p.radius0);
                (r, r)
            };
            // SAFETY: as above.
            let mut dx = _mm256_sub_pd(unsafe { gather(x, j) }, unsafe { gather(x, i) });
            if view.periodic {
                dx = min_image(dx, law.width);
            }
            // SAFETY: as above.
            let dy = _mm256_sub_pd(unsafe { gather(y, j) }, unsafe { gather(y, i) });
            let reach = _mm256_add_pd(ri, rj);
            let d2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy));
            let bound = _mm256_mul_pd(_mm256_mul_pd(reach, reach), loose);
            // The scalar loop goes on unless d2 >= bound (a NaN goes on).
            let near = _mm256_cmp_pd::<_CMP_NGE_UQ>(d2, bound);
            if _mm256_movemask_pd(near) == 0 {
                continue;
            }
            let r = _mm256_sqrt_pd(d2);
            // ... and visits the pair if r < reach (a NaN does not).
            let touch = _mm256_and_pd(near, _mm256_cmp_pd::<_CMP_LT_OQ>(r, reach));
            let mut mask = _mm256_movemask_pd(touch);
            if mask == 0 {
                continue;
            }
            let apart = _mm256_cmp_pd::<_CMP_GT_OQ>(r, zero);
            let nx = select(apart, _mm256_div_pd(dx, r), zero);
            let ny = select(apart, _mm256_div_pd(dy, r), one);
            let (mi, mj) = if poly {
                (mass(ri, two, d04), mass(rj, two, d04))
            } else {
                (_mm256_set1_pd(m0), _mm256_set1_pd(m0))
            };
            // SAFETY: as above.
            let (vxi, vxj) = (unsafe { gather(vx, i) }, unsafe { gather(vx, j) });
            // SAFETY: as above.
            let (vyi, vyj) = (unsafe { gather(vy, i) }, unsafe { gather(vy, j) });
            let rates = pair_rates(
                law,
                F4::new(_mm256_sub_pd(r, reach)),
                F4::new(nx),
                F4::new(ny),
                F4::new(_mm256_sub_pd(vxi, vxj)),
                F4::new(_mm256_sub_pd(vyi, vyj)),
                F4::new(_mm256_add_pd(vxi, vxj)),
                F4::new(_mm256_add_pd(vyi, vyj)),
                F4::new(mi),
                F4::new(mj),
            );
            let mut lanes = [[0.0f64; 4]; 3];
            for (out, v) in lanes.iter_mut().zip(rates) {
                // SAFETY: four f64 fit each array.
                unsafe { _mm256_storeu_pd(out.as_mut_ptr(), v.get()) };
            }
            while mask != 0 {
                let l = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                w.dissipated_normal -= lanes[0][l];
                w.dissipated_shear += lanes[1][l];
                w.asymmetry += lanes[2][l];
            }
        }
        // The last pairs, fewer than four, as the scalar loop does them.
        view.pairs_from(whole, |i, j, overlap, nrm, mi, mj| {
            super::pair_power(w, p, law, i, j, overlap, nrm, mi, mj)
        });
    }
}

impl EnergyLedger {
    /// Books one step of length `h` that ended at the state `view`.
    pub(crate) fn step(&mut self, h: f64, view: &View<'_>) {
        self.record(h, view.powers());
    }
}
