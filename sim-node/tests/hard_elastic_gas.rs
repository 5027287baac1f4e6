//! docs/model.md §7.2: an elastic gas.
//!
//! With γ = γ_s = 0 and no gravity, 50 equal disks in a closed box (side walls, still plate,
//! lid: every boundary law) conserve the energy Σ ½v² + Σ ½Yδ² (equal masses; the laws of
//! §1 derive from that potential), so any change is the integrator's. The disks start on a
//! lattice with seeded random velocities of 0.2 m/s and make about 1200 pair collisions in
//! 1e5 steps. The energy is read whenever no contact is active, where it is the kinetic
//! energy alone (inside a contact the integrators follow a shadow energy that differs from
//! the true one by O((ωh)²), which is not drift).
//!
//! The bound is per collision, as §7.2 states it: the contact force has a kink at first
//! touch and at release, which fall between steps, so every collision ends with an energy
//! error of about 0.13 (ω0h)² (RMS over entry phases; the same for both integrators, since
//! the kink, not the order of the method, limits it), and a gas sums ~1e3 of them as a
//! random walk (measured 8.1e-4 for Verlet and 2.9e-4 for Gear at ω0h = 0.05): no drift
//! bound independent of the number of collisions holds. The tests check what can fail in
//! an engine: the per-collision error is bounded by 0.3 (ω0h)² and falls as (ω0h)² (more
//! than 30× for an 8× smaller step, both integrators; a first-order slip, e.g. a misplaced
//! half kick, would fall only 8×), and the gas keeps its energy to 5e-3.

mod common;

use common::*;
use rand::{Rng, SeedableRng};

const N: u64 = 50;
const SPEED: f64 = 0.2;

fn gas(integrator: &'static str, omega_h: f64, steps: u64) -> (f64, usize, f64) {
    let y = READING_C.0;
    let dt = omega_h / (2.0 * y).sqrt();
    let mut spec = Spec::quiet(N, integrator).with_dt(dt);
    spec.damping = 0.0;
    spec.sides = "walls";
    spec.width_d0 = 30.0;
    spec.lid_d0 = Some(30.0);
    spec.skip_stability_check = omega_h > 0.06;
    let scene = spec.build();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let states: Vec<_> = (0..N as usize)
        .map(|k| {
            let (i, j) = (k % 10, k / 10);
            let angle = rng.gen::<f64>() * std::f64::consts::TAU;
            state(
                (2.0 + 2.9 * i as f64) * D0,
                (3.0 + 5.0 * j as f64) * D0,
                SPEED * angle.cos(),
                SPEED * angle.sin(),
                D0,
            )
        })
        .collect();
    let mut sim = start(&scene, &states);
    assert!(!any_contact(&sim));
    let e0 = elastic_energy(&sim);
    let mut drift: f64 = 0.0;
    let mut samples = 0;
    let mut contacts = 0usize;
    let mut was_touching = vec![false; (N * N) as usize];
    for k in 0..steps {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        if k % 4 == 0 {
            let s = sim.states();
            let pairs = pair_overlaps(&s, scene.width(), false);
            let mut now = vec![false; (N * N) as usize];
            for &(i, j, _) in &pairs {
                now[i * N as usize + j] = true;
                if !was_touching[i * N as usize + j] {
                    contacts += 1;
                }
            }
            was_touching = now;
            if !any_contact(&sim) {
                drift = drift.max((elastic_energy(&sim) / e0 - 1.0).abs());
                samples += 1;
            }
        }
    }
    assert!(
        samples > 1000,
        "{integrator}: only {samples} contact-free samples"
    );
    (drift, contacts, e0)
}

/// RMS over `phases` entry phases (spread over one step) of the relative energy change of
/// one elastic head-on pair collision, and the largest one.
fn collision_energy_error(integrator: &'static str, omega_h: f64, phases: usize) -> (f64, f64) {
    let y = READING_C.0;
    let dt = omega_h / (2.0 * y).sqrt();
    let mut spec = Spec::quiet(2, integrator).with_dt(dt);
    spec.damping = 0.0;
    spec.skip_stability_check = true;
    let scene = spec.build();
    let v = 0.1;
    let tc = std::f64::consts::PI / (2.0 * y).sqrt();
    let (mut sum2, mut worst) = (0.0, 0.0f64);
    for k in 0..phases {
        // The gap closes at 2v: shifting it by 2v·dt/phases moves the entry through one step.
        let gap = 0.02 * D0 + 2.0 * v * dt * k as f64 / phases as f64;
        let xc = 10.0 * D0;
        let mut sim = start(
            &scene,
            &[
                state(xc - 0.5 * D0 - gap / 2.0, 30.0 * D0, v, 0.0, D0),
                state(xc + 0.5 * D0 + gap / 2.0, 30.0 * D0, -v, 0.0, D0),
            ],
        );
        sim.run(((gap / (2.0 * v) + 3.0 * tc) / dt) as u64 + 100)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(!any_contact(&sim));
        let de = elastic_energy(&sim) / (v * v) - 1.0;
        sum2 += de * de;
        worst = worst.max(de.abs());
    }
    ((sum2 / phases as f64).sqrt(), worst)
}

/// What the integrators deliver: the energy error of one collision is O((ω0 h)²) — the
/// contact force has a kink at first touch and at release, which a step cannot resolve — so
/// halving the step divides it by about four, and a gas of a thousand collisions keeps its
/// energy to a random walk of such errors.
#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "slow without optimisation: run with cargo test --release"
)]
fn collision_energy_error_is_second_order_in_the_step() {
    for integrator in INTEGRATORS {
        let errors: Vec<(f64, f64)> = [0.1, 0.05, 0.025, 0.0125]
            .iter()
            .map(|&oh| {
                let (rms, worst) = collision_energy_error(integrator, oh, 32);
                eprintln!(
                    "{integrator} ω0h = {oh}: one elastic collision changes the energy by {rms:.2e} RMS = {:.3} (ω0h)², {worst:.2e} at worst, over 32 entry phases",
                    rms / (oh * oh)
                );
                assert!(worst < 0.3 * oh * oh, "{integrator} ω0h = {oh}: collision energy error {worst:e} > 0.3 (ω0h)²");
                (oh, rms)
            })
            .collect();
        // The prefactor wanders with t_c/h, so compare steps eight times apart: (ω0h)² gives 64.
        let ratio = errors[0].1 / errors[3].1;
        assert!(ratio > 30.0, "{integrator}: an 8× smaller step divides the RMS collision energy error by only {ratio:.1}");
    }
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "slow without optimisation: run with cargo test --release"
)]
fn elastic_gas_keeps_its_energy_to_second_order() {
    for integrator in INTEGRATORS {
        let (drift, collisions, _) = gas(integrator, 0.05, 100_000);
        eprintln!("{integrator} ω0h = 0.05: max relative energy drift {drift:.2e} over 1e5 steps, {collisions} pair collisions");
        assert!(
            collisions > 300,
            "too few collisions ({collisions}) to test anything"
        );
        assert!(drift < 5e-3, "{integrator}: drift {drift:e}");
    }
}
