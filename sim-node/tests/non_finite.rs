//! A NaN or an infinity is never visible: when the state stops being finite, the run stops
//! with the step, the particle and that particle's last finite state, and the simulation is
//! rolled back to the last finite step, so whatever was computed until then is kept.
//!
//! The engine's own step check keeps valid scenes from blowing up to NaN (an unstable
//! contact ejects particles rather than overflowing), so the test drives the state to
//! overflow directly: a disk launched at 1.7e308 m/s leaves the range of f64 after about
//! 10⁵ steps of 10 µs.

use msgs::{ParticleState, Scene};
use sim_node::engine::{EngineError, SimOptions, Simulation};

#[test]
fn an_overflow_is_reported_and_rolled_back_verlet() {
    overflow_is_reported_and_rolled_back("verlet");
}

/// Gear's corrector has no finiteness test of its own: the test of the next prediction
/// against the list build stands for it (a NaN fails `d² <= trigger`), so this checks that
/// the step it reports is still the first non-finite one.
#[test]
fn an_overflow_is_reported_and_rolled_back_gear() {
    overflow_is_reported_and_rolled_back("gear5");
}

fn overflow_is_reported_and_rolled_back(integrator: &str) {
    let text = r#"
        [particles]
        count = 2
        [container]
        width_d0 = 10
        sides = "periodic"
        [plate]
        frequency_hz = 50
        amplitude_d0 = 0.5
        [contact]
        stiffness_per_s2 = 5e6
        normal_damping_per_s = 500
        [run]
        steps_per_cycle = 2000
    "#;
    let set = format!("run.integrator={integrator}");
    let scene = Scene::parse(text, "overflow", &[set]).unwrap();
    let d0 = scene.d0();
    let at = |x: f64, y: f64, vy: f64| ParticleState {
        x,
        y,
        vx: 0.0,
        vy,
        x_unwrapped: x,
        diameter: d0,
    };
    let states = [at(2.0 * d0, d0, 0.0), at(6.0 * d0, 5.0 * d0, 1.7e308)];
    let mut sim = Simulation::with_particles(&scene, SimOptions::default(), &states).unwrap();
    let err = sim.run(1_000_000).unwrap_err();
    let EngineError::NonFinite {
        step,
        particle,
        bad,
        last_finite_step,
        last_finite,
    } = err.clone()
    else {
        panic!("expected a non-finite report, got {err}");
    };
    assert_eq!(particle, 1, "the launched disk is the one that overflows");
    assert_eq!(last_finite_step + 1, step);
    assert!(
        step > 100,
        "the overflow takes many steps, and they were all kept"
    );
    assert_eq!(
        sim.steps(),
        last_finite_step,
        "the simulation is rolled back to the last finite step"
    );
    assert!(![bad.x, bad.y, bad.vx, bad.vy].iter().all(|v| v.is_finite()));
    assert!(
        [last_finite.x, last_finite.y, last_finite.vx, last_finite.vy]
            .iter()
            .all(|v| v.is_finite())
    );
    assert_eq!(sim.states()[particle], last_finite);
    assert!(sim
        .states()
        .iter()
        .all(|p| [p.x, p.y, p.vx, p.vy].iter().all(|v| v.is_finite())));
    let message = err.to_string();
    assert!(
        message.contains(&format!("step {step}")) && message.contains("particle 1"),
        "{message}"
    );
    // The rolled-back simulation steps on from its last finite state.
    assert!(sim.step().is_err());
}
