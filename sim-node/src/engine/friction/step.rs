//! The two integrators on the frictional path, with the engine's conventions
//! (docs/model.md §4). Velocity Verlet: kick half a step, drift a whole one, evaluate the
//! forces at the new positions and at the predicted velocities v + h a and ω + h α, then
//! kick again. Gear 5th order: predict x, y and θ with their scaled derivatives, evaluate
//! at the predicted positions and velocities, correct with the coefficients of §4.

use super::contacts::{touching_boundaries, touching_pairs, Forces, Kinematics};
use super::history::{pair_key, BOUNDARIES};
use super::law::{spin_up, ContactLaw};
use super::{Frictional, GearDerivatives};
use crate::engine::boundary::{BoundaryEffects, BoundaryLaw, Fx};
use crate::engine::integrate::wrapped;
use crate::engine::neighbours::{min_image, NeighbourList};
use crate::engine::particles::Particles;
use crate::engine::plate::PlateNow;
use crate::engine::{Dynamic, Simulation, Stepper};
use msgs::scene::IntegratorKind;

/// Every boundary the geometry has (walls `W`, lid `L`): the shear flags of the paper's
/// path do not matter here, where each boundary's law carries its own coefficients.
pub(super) type Every<const W: bool, const L: bool> = Fx<W, W, true, true, true, L>;

impl Simulation {
    /// a(0) and α(0) at the initial state: the forces with ξ = 0 and no step; Gear's
    /// derivatives from them when the scene integrates with Gear.
    pub(in crate::engine) fn start_frictional(&mut self) {
        let p = &mut self.now.particles;
        p.ax.fill(0.0);
        p.ay.fill(0.0);
        p.alpha.fill(0.0);
        self.frictional_forces(0.0, false);
        if self.physics.integrator == IntegratorKind::Gear5 {
            let d = &mut self.now;
            let f = d
                .friction
                .as_mut()
                .expect("the frictional path has its state");
            f.gear = Some(GearDerivatives::start(&d.particles, self.physics.dt));
            // Cleared for the first evaluation, as every corrector leaves them.
            d.particles.ax.fill(0.0);
            d.particles.ay.fill(0.0);
            d.particles.alpha.fill(0.0);
        }
        self.open_friction_ledger();
    }

    /// One step of the frictional path; says whether every position, velocity and ω is
    /// finite after it.
    pub(in crate::engine) fn advance_frictional(&mut self) -> bool {
        let gear = self.now.friction.as_ref().is_some_and(|f| f.gear.is_some());
        let finite = if gear {
            self.advance_frictional_gear()
        } else {
            self.advance_frictional_verlet()
        };
        self.record_friction_ledger(self.physics.dt);
        finite
    }

    /// Gear's step: predict, rebuild if a particle went too far, evaluate, correct.
    fn advance_frictional_gear(&mut self) -> bool {
        let h = self.physics.dt;
        let (width, periodic) = (self.physics.width, self.effects.periodic);
        self.now.plate.advance(h);
        let d = &mut self.now;
        let f = d
            .friction
            .as_mut()
            .expect("the frictional path has its state");
        let g = f.gear.as_mut().expect("a Gear run");
        predict(&mut d.particles, g, h, width, periodic);
        let far = moved_far(&d.particles, &d.neighbours, width, periodic);
        if far || d.plate.top() > d.near.plate_top {
            self.rebuild_neighbours();
            self.mark_boundary_candidates();
        }
        self.frictional_forces(h, true);
        let d = &mut self.now;
        let f = d
            .friction
            .as_mut()
            .expect("the frictional path has its state");
        let g = f.gear.as_mut().expect("a Gear run");
        let finite = correct(&mut d.particles, g, h, width, periodic);
        d.step += 1;
        finite
    }

    /// Verlet's step: half a kick and a drift, rebuild if a particle went too far,
    /// evaluate, the second half kick.
    fn advance_frictional_verlet(&mut self) -> bool {
        let h = self.physics.dt;
        let (width, periodic) = (self.physics.width, self.effects.periodic);
        self.now.plate.advance(h);
        let d = &mut self.now;
        let Stepper::Verlet(v, ..) = &mut d.stepper else {
            unreachable!(
                "the frictional path keeps the Verlet stepper, for its half-step velocities"
            )
        };
        let f = d
            .friction
            .as_mut()
            .expect("the frictional path has its state");
        drift(
            &mut d.particles,
            &mut v.vhx,
            &mut v.vhy,
            f,
            h,
            width,
            periodic,
        );
        let far = moved_far(&d.particles, &d.neighbours, width, periodic);
        if far || d.plate.top() > d.near.plate_top {
            self.rebuild_neighbours();
            self.mark_boundary_candidates();
        }
        self.frictional_forces(h, true);
        let d = &mut self.now;
        let Stepper::Verlet(v, ..) = &d.stepper else {
            unreachable!(
                "the frictional path keeps the Verlet stepper, for its half-step velocities"
            )
        };
        let f = d
            .friction
            .as_ref()
            .expect("the frictional path has its state");
        let finite = kick(&mut d.particles, &v.vhx, &v.vhy, f, h);
        d.step += 1;
        finite
    }

    /// The accelerations and angular accelerations at the current positions and
    /// velocities, into `ax, ay, alpha` (cleared by the drift); advances every spring by
    /// `h` and keeps the touching ones if `commit`.
    fn frictional_forces(&mut self, h: f64, commit: bool) {
        let (width, periodic) = (self.physics.width, self.effects.periodic);
        let plate = self.now.plate.now(width);
        let d: &mut Dynamic = &mut self.now;
        let f = d
            .friction
            .as_mut()
            .expect("the frictional path has its state");
        pairs(&mut d.particles, &d.neighbours, f, h, width, periodic);
        let walls = !periodic;
        let lid = self.effects.lid;
        let (p, law) = (&mut d.particles, &d.boundary_law);
        let w = (width, periodic);
        let advance = Advance { h, commit };
        match (walls, lid) {
            (true, true) => boundaries::<Every<true, true>>(p, law, &plate, f, advance, w),
            (true, false) => boundaries::<Every<true, false>>(p, law, &plate, f, advance, w),
            (false, true) => boundaries::<Every<false, true>>(p, law, &plate, f, advance, w),
            (false, false) => boundaries::<Every<false, false>>(p, law, &plate, f, advance, w),
        }
        let (g, gx) = (d.boundary_law.gravity, f.gravity_x);
        for (ax, ay) in p.ax.iter_mut().zip(p.ay.iter_mut()) {
            *ax += gx;
            *ay -= g;
        }
        if commit {
            f.history.commit();
        } else {
            f.history.discard();
        }
    }
}

/// How far the springs advance in an evaluation (`h`), and whether it keeps them (the
/// evaluation of a(0) does not).
#[derive(Debug, Clone, Copy)]
struct Advance {
    h: f64,
    commit: bool,
}

/// Gear's corrector coefficients for forces that depend on velocity (docs/model.md §4),
/// as on the paper's path.
const GEAR_C: [f64; 6] = [
    3.0 / 16.0,
    251.0 / 360.0,
    1.0,
    11.0 / 18.0,
    1.0 / 6.0,
    1.0 / 60.0,
];

/// Gear's predictor (the Pascal triangle) of one coordinate `x` with velocity `v`
/// (`inv_h` = 1/h: a product, as on the paper's path, rather than a division per
/// coordinate).
#[inline]
fn predict_one(x: &mut f64, v: &mut f64, [r2, r3, r4, r5]: [&mut f64; 4], h: f64, inv_h: f64) {
    *x += h * *v + *r2 + *r3 + *r4 + *r5;
    *v += (2.0 * *r2 + 3.0 * *r3 + 4.0 * *r4 + 5.0 * *r5) * inv_h;
    *r2 += 3.0 * *r3 + 6.0 * *r4 + 10.0 * *r5;
    *r3 += 4.0 * *r4 + 10.0 * *r5;
    *r4 += 5.0 * *r5;
}

/// Gear's corrector of one coordinate from its acceleration `a` at the prediction.
#[inline]
fn correct_one(
    x: &mut f64,
    v: &mut f64,
    a: f64,
    [r2, r3, r4, r5]: [&mut f64; 4],
    h: f64,
    inv_h: f64,
) {
    let [c0, c1, _, c3, c4, c5] = GEAR_C;
    let delta = 0.5 * h * h * a - *r2;
    *x += c0 * delta;
    *v += c1 * delta * inv_h;
    *r2 += delta;
    *r3 += c3 * delta;
    *r4 += c4 * delta;
    *r5 += c5 * delta;
}

/// The `i`-th entries of four derivative arrays.
#[inline]
fn at(r: &mut [Vec<f64>; 4], i: usize) -> [&mut f64; 4] {
    let [r2, r3, r4, r5] = r;
    [&mut r2[i], &mut r3[i], &mut r4[i], &mut r5[i]]
}

/// Wraps x into [0, L) across the seam, counting the crossing.
#[inline]
fn wrap(p: &mut Particles, i: usize, width: f64) {
    let x = p.x[i];
    p.wraps[i] += (x >= width) as i32 - (x < 0.0) as i32;
    p.x[i] = wrapped(x, width);
}

/// Gear's prediction of every particle (positions, velocities, θ, ω).
fn predict(p: &mut Particles, g: &mut GearDerivatives, h: f64, width: f64, periodic: bool) {
    let rotation = !p.omega.is_empty();
    let inv_h = 1.0 / h;
    for i in 0..p.len() {
        predict_one(&mut p.x[i], &mut p.vx[i], at(&mut g.x, i), h, inv_h);
        predict_one(&mut p.y[i], &mut p.vy[i], at(&mut g.y, i), h, inv_h);
        if rotation {
            predict_one(
                &mut p.theta[i],
                &mut p.omega[i],
                at(&mut g.theta, i),
                h,
                inv_h,
            );
        }
        if periodic {
            wrap(p, i, width);
        }
    }
}

/// Gear's correction of every particle from the accelerations at the prediction, which it
/// clears; whether every position, velocity and ω is finite.
fn correct(p: &mut Particles, g: &mut GearDerivatives, h: f64, width: f64, periodic: bool) -> bool {
    let rotation = !p.omega.is_empty();
    let inv_h = 1.0 / h;
    let mut finite = true;
    for i in 0..p.len() {
        correct_one(
            &mut p.x[i],
            &mut p.vx[i],
            p.ax[i],
            at(&mut g.x, i),
            h,
            inv_h,
        );
        correct_one(
            &mut p.y[i],
            &mut p.vy[i],
            p.ay[i],
            at(&mut g.y, i),
            h,
            inv_h,
        );
        p.ax[i] = 0.0;
        p.ay[i] = 0.0;
        if rotation {
            correct_one(
                &mut p.theta[i],
                &mut p.omega[i],
                p.alpha[i],
                at(&mut g.theta, i),
                h,
                inv_h,
            );
            p.alpha[i] = 0.0;
            finite &= p.omega[i].is_finite() && p.theta[i].is_finite();
        }
        if periodic {
            wrap(p, i, width);
        }
        finite &= [p.x[i], p.y[i], p.vx[i], p.vy[i]]
            .iter()
            .all(|v| v.is_finite());
    }
    finite
}

/// Half a kick and a whole drift, for positions and angles; leaves the predicted velocity
/// v + h a (and ω + h α) for the force evaluation and clears the accelerations. The arrays
/// are cut to N first, so that the loops index without bounds checks; the arithmetic of
/// each particle is the same whichever loop it sits in.
fn drift(
    p: &mut Particles,
    vhx: &mut [f64],
    vhy: &mut [f64],
    f: &mut Frictional,
    h: f64,
    width: f64,
    periodic: bool,
) {
    let half = 0.5 * h;
    let n = p.len();
    {
        let (x, y) = (&mut p.x[..n], &mut p.y[..n]);
        let (vx, vy) = (&mut p.vx[..n], &mut p.vy[..n]);
        let (ax, ay) = (&mut p.ax[..n], &mut p.ay[..n]);
        let (vhx, vhy) = (&mut vhx[..n], &mut vhy[..n]);
        for i in 0..n {
            let (u, w) = (vx[i] + half * ax[i], vy[i] + half * ay[i]);
            vhx[i] = u;
            vhy[i] = w;
            x[i] += h * u;
            y[i] += h * w;
            vx[i] = u + half * ax[i];
            vy[i] = w + half * ay[i];
            ax[i] = 0.0;
            ay[i] = 0.0;
        }
    }
    if periodic {
        for i in 0..n {
            wrap(p, i, width);
        }
    }
    if f.rotation {
        let (omega, theta) = (&mut p.omega[..n], &mut p.theta[..n]);
        let (alpha, omega_half) = (&mut p.alpha[..n], &mut f.omega_half[..n]);
        for i in 0..n {
            let w = omega[i] + half * alpha[i];
            omega_half[i] = w;
            theta[i] += h * w;
            omega[i] = w + half * alpha[i];
            alpha[i] = 0.0;
        }
    }
}

/// Whether a particle is more than half the skin from where the list was built (minimum
/// image across the seam): the list would miss a contact, so it is rebuilt first.
fn moved_far(p: &Particles, list: &NeighbourList, width: f64, periodic: bool) -> bool {
    let trigger = list.trigger();
    let n = p.len();
    let (x, y) = (&p.x[..n], &p.y[..n]);
    let (xb, yb) = (&list.x_build()[..n], &list.y_build()[..n]);
    (0..n).any(|i| {
        let mut dx = x[i] - xb[i];
        if periodic {
            dx = min_image(dx, width, 0.5 * width);
        }
        let dy = y[i] - yb[i];
        dx * dx + dy * dy > trigger
    })
}

/// The second half kick; whether every position, velocity and ω is finite.
fn kick(p: &mut Particles, vhx: &[f64], vhy: &[f64], f: &Frictional, h: f64) -> bool {
    let half = 0.5 * h;
    let n = p.len();
    let mut finite = true;
    let (x, y) = (&p.x[..n], &p.y[..n]);
    let (vx, vy) = (&mut p.vx[..n], &mut p.vy[..n]);
    let (ax, ay) = (&p.ax[..n], &p.ay[..n]);
    let (vhx, vhy) = (&vhx[..n], &vhy[..n]);
    for i in 0..n {
        vx[i] = vhx[i] + half * ax[i];
        vy[i] = vhy[i] + half * ay[i];
        finite &= x[i].is_finite() & y[i].is_finite() & vx[i].is_finite() & vy[i].is_finite();
    }
    if f.rotation {
        let (omega, theta) = (&mut p.omega[..n], &p.theta[..n]);
        let (alpha, omega_half) = (&p.alpha[..n], &f.omega_half[..n]);
        for i in 0..n {
            omega[i] = omega_half[i] + half * alpha[i];
            finite &= omega[i].is_finite() & theta[i].is_finite();
        }
    }
    finite
}

/// Every touching listed pair's accelerations and torques, and its spring.
fn pairs(
    p: &mut Particles,
    list: &NeighbourList,
    f: &mut Frictional,
    h: f64,
    width: f64,
    periodic: bool,
) {
    let law = f.pairs;
    let spring = law.tangential.mu > 0.0 && law.tangential.stiffness > 0.0;
    let (k, Forces { ax, ay, alpha }) = Kinematics::with_forces(p, width, periodic);
    let rotation = f.rotation;
    let history = &mut f.history;
    touching_pairs(&k, list, |c| {
        let (i, j) = (c.i, c.j);
        let key = pair_key(k.id[i], k.id[j]);
        let mut xi = if spring { history.pair(key) } else { 0.0 };
        let force = law.force(&c.touch, &mut xi, h);
        ax[i] += force.ax;
        ay[i] += force.ay;
        ax[j] -= force.ax;
        ay[j] -= force.ay;
        if rotation {
            alpha[i] += spin_up(force.tangential, c.li, c.ri);
            alpha[j] += spin_up(force.tangential, c.lj, c.rj);
        }
        if spring {
            history.keep(key, xi);
        }
    });
}

/// Every boundary contact's accelerations and torques; a boundary's spring is kept per
/// particle identity and reset when the contact opens.
fn boundaries<E: BoundaryEffects>(
    p: &mut Particles,
    law: &BoundaryLaw,
    plate: &PlateNow,
    f: &mut Frictional,
    Advance { h, commit }: Advance,
    (width, periodic): (f64, bool),
) {
    let laws: [ContactLaw; BOUNDARIES] = [f.plate, f.walls, f.walls];
    let (k, Forces { ax, ay, alpha }) = Kinematics::with_forces(p, width, periodic);
    for i in 0..k.x.len() {
        let n = k.id[i] as usize;
        let r = k.radius_of(i);
        let (mut bx, mut by, mut spin) = (0.0, 0.0, 0.0);
        let mut next = [0.0; BOUNDARIES];
        let history = &f.history.boundary;
        touching_boundaries::<E>(&k, law, plate, i, |c| {
            let contact = c.slot.map_or(f.lid, |s| laws[s]);
            let mut xi = c.slot.map_or(0.0, |s| history[s][n]);
            let force = contact.force(&c.touch, &mut xi, h);
            bx += force.ax;
            by += force.ay;
            spin += spin_up(force.tangential, c.lever, r);
            if let Some(s) = c.slot {
                next[s] = xi;
            }
        });
        ax[i] += bx;
        ay[i] += by;
        if f.rotation {
            alpha[i] += spin;
        }
        if commit {
            for (s, xi) in next.into_iter().enumerate() {
                f.history.boundary[s][n] = xi;
            }
        }
    }
}
