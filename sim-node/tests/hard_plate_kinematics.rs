//! docs/model.md §7.9: the plate's kinematics seen by one disk.
//!
//! A disk resting on the plate z0 = A0 sin φ (B = 0, reading C, g = 10 m/s²) stays on it as
//! long as the plate's downward acceleration A0 ω² sin φ is below g; it leaves where it first
//! exceeds g, at sin φ* = 1/Γ with Γ = A0 (2πf)²/g. The disk starts in equilibrium on the
//! plate (compressed by g/Y, moving with the plate at φ = 0, so no transient bounce). At
//! Γ = 0.8 it must stay in contact at every step of five cycles; at Γ = 1.2 it must lose
//! contact within the first period, at a phase within 2 % of a period of φ* — which checks
//! the phase convention, the plate velocity in the dashpot and the force at t + h together.
//! Both integrators; f = 25 Hz, 2000 steps per cycle.

mod common;

use common::*;
use std::f64::consts::TAU;

const F: f64 = 25.0;
const G: f64 = 10.0;

fn scene(integrator: &'static str, gamma_drive: f64) -> msgs::Scene {
    let mut s = Spec::quiet(1, integrator);
    s.frequency_hz = F;
    s.steps_per_cycle = 2000;
    s.gravity = G;
    s.amplitude_d0 = gamma_drive * G / (TAU * F).powi(2) / D0;
    s.shear = Shear::TimesFrequency(2000.0);
    let scene = s.build();
    assert!((scene.drive_strength() - gamma_drive).abs() < 1e-12);
    scene
}

/// Steps until the disk first loses the plate (None if it never does within `cycles`), with
/// the plate phase there.
fn first_lift_off(integrator: &'static str, gamma_drive: f64, cycles: u64) -> Option<(u64, f64)> {
    let scene = scene(integrator, gamma_drive);
    let a0 = scene.amplitude();
    let y = scene.contact_rates().stiffness;
    let b = Boundaries::of(&scene);
    // At φ = 0 the plate is at 0 moving up at A0 ω with zero acceleration: the disk sits
    // g/Y deep and moves with it.
    let start_state = state(10.0 * D0, D0 - G / y, 0.0, a0 * TAU * F, D0);
    let mut sim = start(&scene, &[start_state]);
    for _ in 0..cycles * scene.run.steps_per_cycle {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        let h = sim.header();
        if b.plate_overlap(&sim.states()[0], &h).is_none() {
            return Some((h.step, h.phase));
        }
    }
    None
}

#[test]
fn below_gamma_one_the_disk_never_lifts_off() {
    for integrator in INTEGRATORS {
        let lift = first_lift_off(integrator, 0.8, 5);
        assert!(
            lift.is_none(),
            "{integrator}: the disk lifted off at Γ = 0.8: step, phase = {lift:?}"
        );
    }
}

#[test]
fn above_gamma_one_it_lifts_off_where_the_plate_decelerates_faster_than_g() {
    let gamma_drive: f64 = 1.2;
    let expected = (1.0 / gamma_drive).asin();
    for integrator in INTEGRATORS {
        let (step, phase) = first_lift_off(integrator, gamma_drive, 2)
            .unwrap_or_else(|| panic!("{integrator}: no lift-off at Γ = 1.2"));
        let off = (phase - expected) / TAU;
        eprintln!("{integrator}: lift-off at step {step}, φ = {phase:.4} rad vs asin(1/Γ) = {expected:.4} rad: {:.2} % of a period", 100.0 * off);
        assert!(
            step <= 2000,
            "{integrator}: lift-off only at step {step}, after the first period"
        );
        assert!(
            off.abs() < 0.02,
            "{integrator}: lift-off at φ = {phase}, expected {expected} (off by {off} periods)"
        );
    }
}
