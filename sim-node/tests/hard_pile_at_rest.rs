//! docs/model.md §7.3: a dense pile at rest.
//!
//! 200 equal disks in a periodic box of 20 d0 on a still plate (reading C, γ_s = 40 s⁻¹, the
//! Fig. 1 value at 50 Hz) start from the engine's regular rows and fall into a hexagonal pile
//! of ten layers. Once settled the pile must be still — kinetic energy per particle below
//! 1e-8 g d0 (mass unit: a d0 disk) — and in static balance: with mass-independent
//! accelerations each bottom disk carries the ten disks of its column, so the largest overlap
//! is the plate's, n_layers g / Y, within 20 %; and the plate's mean force on the bed (Σ of
//! its elastic and dashpot accelerations over 2000 steps) is N g within 0.1 %. A missing
//! factor in a boundary law, a wrong virtual radius or a dashpot with the wrong plate
//! velocity would break one of these. Both integrators.

mod common;

use common::*;

const N: u64 = 200;
const G: f64 = 10.0;

fn settle(integrator: &'static str, dt: f64) {
    let mut spec = Spec::quiet(N, integrator).with_dt(dt);
    spec.gravity = G;
    spec.shear = Shear::PerS(40.0);
    let scene = spec.build();
    let mut sim = sim_node::engine::Simulation::new(&scene).unwrap_or_else(|e| panic!("{e}"));
    let target = 1e-8 * G * D0;
    let limit = (3.0 / dt) as u64;
    let chunk = (0.01 / dt) as u64;
    // Settled when the largest energy over a window of 10 ms (several periods of the pile's
    // slowest vertical mode, whose energy passes through zero twice a period) is low.
    loop {
        let mut window: f64 = 0.0;
        for _ in 0..chunk {
            sim.step().unwrap_or_else(|e| panic!("{e}"));
            window = window.max(sim.kinetic_energy() / N as f64);
        }
        if window <= 0.1 * target {
            break;
        }
        assert!(
            sim.steps() < limit,
            "{integrator}: still moving after 3 s: E/N up to {window:.3e} m²/s²"
        );
    }
    let settled_at = sim.steps() as f64 * dt;
    // Measure over 2000 further steps: stillness, overlaps, plate force.
    let layers = N as f64 / scene.container.width_d0;
    let expected_overlap = layers * G / scene.contact_rates().stiffness;
    let mut worst_energy: f64 = 0.0;
    let mut force = 0.0;
    let steps = 2000;
    for _ in 0..steps {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        worst_energy = worst_energy.max(sim.kinetic_energy() / N as f64);
        force += plate_acceleration_sum(&sim);
    }
    let force = force / steps as f64;
    let states = sim.states();
    let b = Boundaries::of(&scene);
    let h = sim.header();
    let pair_max = pair_overlaps(&states, b.width, true)
        .iter()
        .map(|p| -p.2)
        .fold(0.0, f64::max);
    let plate_max = states
        .iter()
        .filter_map(|s| b.plate_overlap(s, &h))
        .map(|d| -d)
        .fold(0.0, f64::max);
    let max_overlap = pair_max.max(plate_max);
    eprintln!(
        "{integrator} dt = {dt:e}: settled after {settled_at:.3} s; E/N = {worst_energy:.2e} vs {target:.0e} m²/s²; max overlap {:.4e} m (plate {:.4e}, pairs {:.4e}) vs n g/Y = {expected_overlap:.4e}; plate force {force:.6} vs N g = {}",
        max_overlap,
        plate_max,
        pair_max,
        N as f64 * G
    );
    assert!(
        worst_energy < target,
        "{integrator}: kinetic energy per particle {worst_energy:e} ≥ {target:e}"
    );
    assert!(
        (max_overlap / expected_overlap - 1.0).abs() < 0.2,
        "{integrator}: max overlap {max_overlap:e} vs {expected_overlap:e}"
    );
    assert!(
        (force / (N as f64 * G) - 1.0).abs() < 1e-3,
        "{integrator}: plate force {force} vs {}",
        N as f64 * G
    );
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "slow without optimisation: run with cargo test --release"
)]
fn gear_pile_settles_into_static_balance() {
    settle("gear5", 1e-5);
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "slow without optimisation: run with cargo test --release"
)]
fn verlet_pile_settles_into_static_balance() {
    settle("verlet", 2e-5);
}
