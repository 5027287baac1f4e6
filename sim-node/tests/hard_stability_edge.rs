//! docs/model.md §7.4: the stability edge.
//!
//! One disk rests on a still plate, pressed into it by gravity (g = Y δ_eq with δ_eq = 0.05 d0,
//! so the contact never opens while the motion stays linear), with γ = sqrt(Y): the plate
//! contact is then the test equation x'' = -ω²x - cx' of §4 with c = ω, the case where the
//! engine's a-priori bound dt ≤ P / max(ω_max, c_max) is closest to the true edge of each
//! integrator. A lone disk on the plate is exactly what the bound counts (ω_max = sqrt(Y),
//! c_max = γ). A small displacement from equilibrium must decay at 0.9× the bound and grow
//! at 1.1× (run with `run.skip_stability_check`); and without that switch `Simulation`
//! must refuse the 1.1× step with a message that names the bound, the step and the fix
//! (`run.steps_per_cycle`). If the bound were too generous the 0.9× run would grow; if it
//! were far too strict, the 1.1× run would not.

mod common;

use common::*;

const Y: f64 = 5e6;
/// Preload of the contact, m.
const PRELOAD: f64 = 0.05 * D0;
/// Initial displacement from equilibrium, m.
const KICK: f64 = 1e-7;

fn omega() -> f64 {
    Y.sqrt()
}

/// The engine's safe product of §4 for each integrator: dt ≤ P / max(ω_max, c_max).
fn bound(integrator: &str) -> f64 {
    let product = match integrator {
        "gear5" => 0.15,
        // The engine's Verlet constant (0.8 since the dashpot is taken at the predicted
        // velocity; its edge at c = ω is 2(√2 − 1) ≈ 0.83): a looser constant fails at 0.9×.
        _ => sim_node::engine::VERLET_SAFE_PRODUCT,
    };
    product / omega()
}

fn spec(integrator: &'static str, dt: f64, skip: bool) -> Spec {
    let mut s = Spec::quiet(1, integrator).with_dt(dt);
    s.stiffness = Y;
    s.damping = omega();
    s.gravity = Y * PRELOAD;
    s.skip_stability_check = skip;
    s
}

/// Largest |y - y_eq| over the first and the last quarter of `steps` steps.
fn run_contact(integrator: &'static str, factor: f64, steps: usize) -> (f64, f64, f64) {
    let dt = factor * bound(integrator);
    let scene = spec(integrator, dt, true).build();
    let y_eq = D0 - PRELOAD;
    let mut sim = start(&scene, &[state(10.0 * D0, y_eq + KICK, 0.0, 0.0, D0)]);
    let mut devs = Vec::with_capacity(steps);
    for _ in 0..steps {
        if sim.step().is_err() {
            devs.push(f64::INFINITY);
            break;
        }
        devs.push((sim.states()[0].y - y_eq).abs());
    }
    let q = steps / 4;
    let first = devs[..q].iter().cloned().fold(0.0, f64::max);
    let last = devs[devs.len().saturating_sub(q)..]
        .iter()
        .cloned()
        .fold(0.0, f64::max);
    let max = devs.iter().cloned().fold(0.0, f64::max);
    (first, last, max)
}

#[test]
fn below_the_bound_a_contact_decays_above_it_grows() {
    for integrator in INTEGRATORS {
        let steps = 2000;
        let (_, last, max) = run_contact(integrator, 0.9, steps);
        eprintln!("{integrator} 0.9×: max |dev| = {max:.3e} m, last quarter {last:.3e} m (kick {KICK:.1e})");
        assert!(max < 2.0 * KICK && last < 0.1 * KICK, "{integrator} at 0.9× the bound: |y - y_eq| reached {max:.3e} m, last {last:.3e} m, for a kick of {KICK:.1e} m");
        let (_, last, max) = run_contact(integrator, 1.1, steps);
        eprintln!("{integrator} 1.1×: max |dev| = {max:.3e} m, last quarter {last:.3e} m");
        assert!(max > 100.0 * KICK, "{integrator} at 1.1× the bound: |y - y_eq| only reached {max:.3e} m from a kick of {KICK:.1e} m");
    }
}

#[test]
fn the_engine_refuses_the_step_past_its_bound() {
    for integrator in INTEGRATORS {
        let b = bound(integrator);
        let y_eq = D0 - PRELOAD;
        let states = [state(10.0 * D0, y_eq, 0.0, 0.0, D0)];
        // 0.9× is accepted without the switch.
        let ok = spec(integrator, 0.9 * b, false).build();
        sim_node::engine::Simulation::with_particles(&ok, Default::default(), &states)
            .unwrap_or_else(|e| panic!("{integrator}: 0.9× the bound refused: {e}"));
        let scene = spec(integrator, 1.1 * b, false).build();
        let err = sim_node::engine::Simulation::with_particles(&scene, Default::default(), &states)
            .expect_err("1.1× the bound must be refused");
        let msg = err.to_string();
        eprintln!("{integrator}: {msg}");
        let dt = scene.time_step();
        for part in [
            format!("{b:.3e}"),
            format!("{dt:.3e}"),
            "run.steps_per_cycle".to_string(),
            "bound".to_string(),
        ] {
            assert!(
                msg.contains(&part),
                "{integrator}: the refusal does not name `{part}`: {msg}"
            );
        }
        // The advice is right: the suggested steps per cycle are accepted.
        let sim_node::engine::EngineError::Unstable {
            min_steps_per_cycle,
            ..
        } = err
        else {
            panic!("{integrator}: wrong error {err:?}")
        };
        let mut fixed = spec(integrator, 1.1 * b, false);
        fixed.steps_per_cycle = min_steps_per_cycle;
        sim_node::engine::Simulation::with_particles(&fixed.build(), Default::default(), &states)
            .unwrap_or_else(|e| panic!("{integrator}: the advised {min_steps_per_cycle} steps per cycle are refused: {e}"));
    }
}
