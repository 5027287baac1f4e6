//! Hard case 12 of MODEL.md §7: the convection regression (the slowest hard case).
//!
//! The paper's central result in the Fig. 1 scene (scenes/fig1b.toml: N = 200, L = 20 d0,
//! w = 0.5, A0 = 0.5 d0, B = 0.5, reading C, periodic): with the drive modulated, the bed
//! rises where the amplitude is largest (the centre) and sinks at the edges. At 50 Hz
//! (Γ = 4.9), after 10 relaxation cycles and over 30 measured cycles, the Eulerian v1 (mean
//! vy of every particle-sample at every step with x ∈ [0.4L, 0.6L)) and v2 (x ∈ [0, 0.1L) ∪
//! [0.9L, L)) of §5 must give v1 > 0 > v2 and v1 - v2 > 5 mm/s, for two seeds of the
//! diameters; at 20 Hz (Γ = 0.79 < 1, the bed never leaves the plate) |v1 - v2| < 2 mm/s.
//! Both integrators at the paper's 2000 steps per cycle where the engine accepts it without
//! advice; at 20 Hz Gear is refused (γ_s = 2000/f is larger: the test takes the number from
//! the refusal, which checks that advice too) and Verlet is warned that 2000 steps per cycle
//! give fewer than 100 steps per contact oscillation, so both run finer (2582 and 2517).
//! At 20 Hz the local Γ at the centre is 0.79 (1 + B) = 1.18: the bed there lifts off and
//! rearranges in bursts (single cycles reach v1 - v2 = ±10 mm/s), so the 30-cycle mean
//! is a statistical quantity; with the coarse Verlet step, seed 2 gave 2.4 mm/s.

mod common;

use common::*;
use sim_node::engine::{EngineError, Simulation};

/// The Fig. 1 scene at `f` with the paper's 2000 steps per cycle, or with as many more as
/// the engine asks for: past its stability bound it refuses and names the number; below 100
/// steps per contact oscillation it warns (a coarse contact), and the test resolves it.
fn scene(f: f64, seed: u64, integrator: &'static str) -> msgs::Scene {
    let mut spc = 2000;
    if let Err(EngineError::Unstable { min_steps_per_cycle, .. }) = Simulation::new(&Spec::fig1(f, seed, integrator, spc).build()) {
        spc = min_steps_per_cycle;
    }
    let scene = Spec::fig1(f, seed, integrator, spc).build();
    let sim = Simulation::new(&scene).unwrap_or_else(|e| panic!("the advised {spc} steps per cycle are refused: {e}"));
    if sim.warnings().is_empty() {
        return scene;
    }
    let period = std::f64::consts::TAU / (2.0 * scene.contact_rates().stiffness).sqrt();
    let spc = spc.max((100.0 / (f * period)).ceil() as u64);
    let scene = Spec::fig1(f, seed, integrator, spc).build();
    let sim = Simulation::new(&scene).unwrap_or_else(|e| panic!("{e}"));
    assert!(sim.warnings().is_empty(), "{:?}", sim.warnings());
    scene
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow without optimisation: run with cargo test --release")]
fn modulated_drive_at_50_hz_convects_up_in_the_centre() {
    for integrator in INTEGRATORS {
        for seed in [1, 2] {
            let scene = scene(50.0, seed, integrator);
            let (v1, v2) = convection(&scene, 10, 30);
            eprintln!(
                "{integrator} seed {seed}, 50 Hz ({} steps/cycle): v1 = {:.2} mm/s, v2 = {:.2} mm/s, v1 - v2 = {:.2} mm/s",
                scene.run.steps_per_cycle,
                v1 * 1e3,
                v2 * 1e3,
                (v1 - v2) * 1e3
            );
            assert!(v1 > 0.0 && v2 < 0.0, "{integrator} seed {seed}: v1 = {v1}, v2 = {v2} m/s");
            assert!(v1 - v2 > 5e-3, "{integrator} seed {seed}: v1 - v2 = {} m/s", v1 - v2);
        }
    }
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow without optimisation: run with cargo test --release")]
fn below_gamma_one_at_20_hz_there_is_no_convection() {
    for integrator in INTEGRATORS {
        for seed in [1, 2] {
            let scene = scene(20.0, seed, integrator);
            assert!(scene.drive_strength() < 1.0);
            let (v1, v2) = convection(&scene, 10, 30);
            eprintln!(
                "{integrator} seed {seed}, 20 Hz ({} steps/cycle): v1 = {:.3} mm/s, v2 = {:.3} mm/s, |v1 - v2| = {:.3} mm/s",
                scene.run.steps_per_cycle,
                v1 * 1e3,
                v2 * 1e3,
                (v1 - v2).abs() * 1e3
            );
            assert!((v1 - v2).abs() < 2e-3, "{integrator} seed {seed}: |v1 - v2| = {} m/s", (v1 - v2).abs());
        }
    }
}
