//! docs/model.md §7.12: the convection regression (the slowest hard case).
//!
//! The paper's central result in the Fig. 1 scene (scenes/fig1b.toml: N = 200, L = 20 d0,
//! w = 0.5, A0 = 0.5 d0, B = 0.5, reading C, periodic, regular initial rows): with the drive
//! modulated, the bed rises where the amplitude is largest (the centre) and sinks at the
//! edges. The Eulerian v1 (mean vy of every particle-sample at every step with
//! x ∈ [0.4L, 0.6L)) and v2 (x ∈ [0, 0.1L) ∪ [0.9L, L)) of §5 are measured after 10
//! relaxation cycles, for two seeds of the diameters and both integrators. At 50 Hz
//! (Γ = 4.9): v1 > 0 > v2 and v1 - v2 > 5 mm/s. At 20 Hz (Γ = 0.79): |v1 - v2| < 2 mm/s.
//!
//! §7 says 40 cycles. At 20 Hz 10 + 30 are used. At 50 Hz 30 measured cycles are too few
//! for a 5 mm/s threshold: single cycles scatter by about 25 mm/s around a mean near
//! 9 mm/s, so a 30-cycle mean has σ ≈ 4.6 mm/s, and one of the four runs gave 3.98 mm/s
//! there (Verlet, seed 2; the first-30 value is still printed). 200 measured cycles, the
//! paper's longest average (§5), bring σ to about 1.8 mm/s. The threshold is unchanged.
//!
//! Both integrators run at the paper's 2000 steps per cycle wherever the engine accepts
//! that without advice. At 20 Hz it refuses Gear, because γ_s = 2000/f is larger there; the
//! test takes the number of steps from the refusal, which checks that advice too. It warns
//! Verlet that 2000 steps per cycle give fewer than 100 steps per contact oscillation. So
//! both run finer at 20 Hz (2582 and 2517 steps per cycle). At 20 Hz the local Γ at the
//! centre is 0.79 (1 + B) = 1.18, so the bed there lifts off and rearranges in bursts.
//! Single cycles reach v1 - v2 = ±10 mm/s; with the coarse Verlet step, seed 2 gave
//! 2.4 mm/s over 30 cycles.

mod common;

use common::*;
use sim_node::engine::{EngineError, Simulation};

/// Measured cycles at 50 Hz (see the module docs: 30 are too few for a 5 mm/s criterion).
const MEASURED_AT_50_HZ: u64 = 200;

/// The Fig. 1 scene at `f` with the paper's 2000 steps per cycle, or with as many more as
/// the engine asks for: past its stability bound it refuses and names the number; below 100
/// steps per contact oscillation it warns (a coarse contact), and the test resolves it.
fn scene(f: f64, seed: u64, integrator: &'static str) -> msgs::Scene {
    let mut spc = 2000;
    if let Err(EngineError::Unstable {
        min_steps_per_cycle,
        ..
    }) = Simulation::new(&Spec::fig1(f, seed, integrator, spc).build())
    {
        spc = min_steps_per_cycle;
    }
    let scene = Spec::fig1(f, seed, integrator, spc).build();
    let sim = Simulation::new(&scene)
        .unwrap_or_else(|e| panic!("the advised {spc} steps per cycle are refused: {e}"));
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
#[cfg_attr(
    debug_assertions,
    ignore = "slow without optimisation: run with cargo test --release"
)]
fn modulated_drive_at_50_hz_convects_up_in_the_centre() {
    for integrator in INTEGRATORS {
        for seed in [1, 2] {
            let scene = scene(50.0, seed, integrator);
            let v = convection_windows(&scene, 10, &[30, MEASURED_AT_50_HZ]);
            let ((s1, s2), (v1, v2)) = (v[0], v[1]);
            eprintln!(
                "{integrator} seed {seed}, 50 Hz ({} steps/cycle): over {MEASURED_AT_50_HZ} cycles v1 = {:.2} mm/s, v2 = {:.2} mm/s, v1 - v2 = {:.2} mm/s (over the first 30: {:.2}, {:.2}, {:.2})",
                scene.run.steps_per_cycle,
                v1 * 1e3,
                v2 * 1e3,
                (v1 - v2) * 1e3,
                s1 * 1e3,
                s2 * 1e3,
                (s1 - s2) * 1e3
            );
            assert!(
                v1 > 0.0 && v2 < 0.0,
                "{integrator} seed {seed}: v1 = {v1}, v2 = {v2} m/s"
            );
            assert!(
                v1 - v2 > 5e-3,
                "{integrator} seed {seed}: v1 - v2 = {} m/s",
                v1 - v2
            );
        }
    }
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "slow without optimisation: run with cargo test --release"
)]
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
            assert!(
                (v1 - v2).abs() < 2e-3,
                "{integrator} seed {seed}: |v1 - v2| = {} m/s",
                (v1 - v2).abs()
            );
        }
    }
}
