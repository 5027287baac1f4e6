//! docs/model.md §7.1: a head-on pair without gravity.
//!
//! Two disks approach along x, far above a still plate, and collide once. The measured
//! restitution e = -(v_ij·n after)/(v_ij·n before) is compared with the linear
//! spring-dashpot of §3, e = exp(-γ t_c) with t_c = π / sqrt(2Y - γ²), in both readings
//! (C: Y = 5e6, γ = 500; A: Y = 5e7, γ = 5000) and with both integrators. The dashpot
//! switches on at first touch and off at release with a finite force, and both fall
//! anywhere within a step: the error is first order, |Δe| ≈ 2γh·|θ_out − θ_in| (θ where
//! touch and release fall within their steps). So the contact is sampled at fractional
//! numbers of steps per contact and at touch phases spread over a step, and the worst case
//! must stay within 2.5 γh; at an exact integer number of steps per contact θ_out = θ_in up
//! to O(h), and the error must fall as h² instead. The number of steps in contact must
//! give t_c within two steps. Accelerations do not
//! depend on mass, so a 0.75 d0 disk against a 1.25 d0 one has the same e, and the pair
//! accelerations are exactly antisymmetric: started with v_1 = -v_2, the two velocities stay
//! exact negatives of each other at every step (also in an oblique collision with shear
//! friction), which any asymmetry in how a pair is computed or applied would break. At 20
//! steps per contact (past the a-priori check, so with `run.skip_stability_check`) the
//! result need only be finite with |e| < 1.1.

mod common;

use common::*;

/// Approach speed of each disk, m/s.
const V0: f64 = 0.1;

fn analytic(y: f64, g: f64) -> (f64, f64) {
    let tc = std::f64::consts::PI / (2.0 * y - g * g).sqrt();
    ((-g * tc).exp(), tc)
}

struct Collision {
    e: f64,
    steps_in_contact: usize,
    dt: f64,
    antisymmetric: bool,
}

/// Collides disks of diameters `d1`, `d2` with impact parameter `b` (in d0) at
/// `per_contact` steps per analytic contact time, the touch `phase` (0..1) of a step later
/// than with the bare starting gap.
#[allow(clippy::too_many_arguments)]
fn collide_at(
    integrator: &'static str,
    reading: (f64, f64),
    d1: f64,
    d2: f64,
    b: f64,
    shear: f64,
    per_contact: f64,
    phase: f64,
    skip: bool,
) -> Collision {
    let (_, tc) = analytic(reading.0, reading.1);
    let dt = tc / per_contact;
    let mut spec = Spec::quiet(2, integrator).reading(reading).with_dt(dt);
    spec.shear = Shear::PerS(shear);
    spec.skip_stability_check = skip;
    let scene = spec.build();
    let width = scene.width();
    let reach = 0.5 * (d1 + d2);
    let (xc, yc) = (0.5 * width, 30.0 * D0);
    // Start 0.02 d0 apart along x, plus the distance the pair closes in `phase` of a step.
    let dx = (reach * reach - (b * D0).powi(2)).sqrt() + 0.02 * D0 + 2.0 * V0 * dt * phase;
    let states = [
        state(xc - dx / 2.0, yc - b * D0 / 2.0, V0, 0.0, d1),
        state(xc + dx / 2.0, yc + b * D0 / 2.0, -V0, 0.0, d2),
    ];
    let mut sim = start(&scene, &states);
    let normal_speed = |s: &[msgs::ParticleState]| {
        let (nx, ny) = (separation_x(&s[0], &s[1], width, true), s[1].y - s[0].y);
        let r = (nx * nx + ny * ny).sqrt();
        ((s[0].vx - s[1].vx) * nx + (s[0].vy - s[1].vy) * ny) / r
    };
    let before = normal_speed(&states);
    let mut antisymmetric = true;
    let (mut steps_in_contact, mut separated_for) = (0usize, 0usize);
    let mut touched = false;
    while separated_for < 200 {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        let s = sim.states();
        assert!(all_finite(&s));
        antisymmetric &= s[0].vx == -s[1].vx && s[0].vy == -s[1].vy;
        if pair_overlaps(&s, width, true).is_empty() {
            if touched {
                separated_for += 1;
            }
        } else {
            touched = true;
            steps_in_contact += 1;
            assert!(separated_for == 0, "the pair touched twice");
        }
        assert!(sim.steps() < 100 * per_contact as u64, "no collision");
    }
    let after = normal_speed(&sim.states());
    Collision {
        e: -after / before,
        steps_in_contact,
        dt,
        antisymmetric,
    }
}

/// [`collide_at`] with the bare starting gap.
fn collide(
    integrator: &'static str,
    reading: (f64, f64),
    d1: f64,
    d2: f64,
    b: f64,
    shear: f64,
    per_contact: f64,
    skip: bool,
) -> Collision {
    collide_at(
        integrator,
        reading,
        d1,
        d2,
        b,
        shear,
        per_contact,
        0.0,
        skip,
    )
}

/// Touch phases spread over one step.
const PHASES: [f64; 5] = [0.0, 0.2, 0.4, 0.6, 0.8];

#[test]
fn restitution_is_within_2_5_gamma_h_at_any_touch_phase() {
    for integrator in INTEGRATORS {
        for (name, reading) in READINGS {
            let (e, tc) = analytic(reading.0, reading.1);
            let gamma = reading.1;
            let mut worst: f64 = 0.0;
            for per_contact in [100.0, 100.25, 100.5, 100.9, 137.7, 200.5] {
                for phase in PHASES {
                    let c = collide_at(
                        integrator,
                        reading,
                        D0,
                        D0,
                        0.0,
                        0.0,
                        per_contact,
                        phase,
                        false,
                    );
                    let bound = 2.5 * gamma * c.dt;
                    let error = (c.e - e).abs();
                    worst = worst.max(error / bound);
                    assert!(
                        error <= bound,
                        "{integrator} reading {name}, {per_contact} steps per contact, touch phase {phase}: e = {} vs {e}, |Δe| = {error:.2e} > 2.5 γh = {bound:.2e}",
                        c.e
                    );
                    let tc_measured = c.steps_in_contact as f64 * c.dt;
                    assert!(
                        (tc_measured - tc).abs() <= 2.0 * c.dt,
                        "{integrator} reading {name}: t_c = {tc_measured} vs {tc}"
                    );
                    assert!(
                        c.antisymmetric,
                        "{integrator} reading {name}: v_1 ≠ -v_2 at some step"
                    );
                }
            }
            eprintln!("{integrator} reading {name}: worst |Δe| = {worst:.2} × 2.5 γh");
        }
    }
}

#[test]
fn restitution_is_second_order_at_integer_steps_per_contact() {
    for integrator in INTEGRATORS {
        for (name, reading) in READINGS {
            let (e, _) = analytic(reading.0, reading.1);
            let worst_at = |per_contact: f64| {
                PHASES
                    .iter()
                    .map(|&phase| {
                        let c = collide_at(
                            integrator,
                            reading,
                            D0,
                            D0,
                            0.0,
                            0.0,
                            per_contact,
                            phase,
                            false,
                        );
                        (c.e - e).abs()
                    })
                    .fold(0.0f64, f64::max)
            };
            let (coarse, fine) = (worst_at(50.0), worst_at(200.0));
            eprintln!("{integrator} reading {name}: worst |Δe| {coarse:.2e} at 50 steps per contact, {fine:.2e} at 200");
            // h² gives 16 for a 4× smaller step, first order 4.
            assert!(
                coarse / fine > 10.0,
                "{integrator} reading {name}: a 4× smaller step divides |Δe| by only {:.1} ({coarse:e} → {fine:e})",
                coarse / fine
            );
        }
    }
}

#[test]
fn unequal_diameters_give_the_same_restitution_and_antisymmetric_accelerations() {
    for integrator in INTEGRATORS {
        for (name, reading) in READINGS {
            let equal = collide(integrator, reading, D0, D0, 0.0, 0.0, 100.0, false);
            let unequal = collide(
                integrator,
                reading,
                0.75 * D0,
                1.25 * D0,
                0.0,
                0.0,
                100.0,
                false,
            );
            // Only the start within a step differs (the gap is the same): e agrees closely.
            assert!(
                (equal.e - unequal.e).abs() < 1e-4,
                "{integrator} {name}: e = {} (equal) vs {} (unequal)",
                equal.e,
                unequal.e
            );
            // Oblique, with shear friction: tangential terms must be antisymmetric too.
            let oblique = collide(
                integrator,
                reading,
                0.75 * D0,
                1.25 * D0,
                0.4,
                reading.1,
                100.0,
                false,
            );
            assert!(
                oblique.antisymmetric,
                "{integrator} {name}: oblique collision with γ_s: v_1 ≠ -v_2 at some step"
            );
            assert!(
                oblique.e > 0.0 && oblique.e < 1.0,
                "{integrator} {name}: oblique e = {}",
                oblique.e
            );
        }
    }
}

#[test]
fn coarse_contact_stays_finite() {
    for integrator in INTEGRATORS {
        for (name, reading) in READINGS {
            let (e, _) = analytic(reading.0, reading.1);
            let c = collide(integrator, reading, D0, D0, 0.0, 0.0, 20.0, true);
            eprintln!(
                "{integrator} reading {name}, 20 steps per contact: e = {:.4} (analytic {e:.4})",
                c.e
            );
            assert!(
                c.e.is_finite() && c.e.abs() < 1.1,
                "{integrator} {name}: e = {} at 20 steps per contact",
                c.e
            );
        }
    }
}
