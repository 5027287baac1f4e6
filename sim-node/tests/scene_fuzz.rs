//! Any scene the parser accepts either starts or is refused with a reason: random valid
//! scenes (sizes kept small) never panic the engine, and what starts stays finite for a few
//! steps or stops with a non-finite report. A step past the stability bound is refused with
//! the fix.

use msgs::Scene;
use proptest::prelude::*;
use sim_node::engine::{EngineError, Simulation};
use std::sync::atomic::{AtomicUsize, Ordering};

static STARTED: AtomicUsize = AtomicUsize::new(0);
static REFUSED: AtomicUsize = AtomicUsize::new(0);

const BASE: &str = include_str!("../../scenes/fig3d.toml");

// Cases are run by the test below, which also checks that both outcomes were exercised.
proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    fn accepted_scenes_start_or_are_refused_with_a_reason(
        count in 1u64..300,
        width in 1.0f64..60.0,
        periodic in any::<bool>(),
        w in 0.0f64..1.9,
        f in 1.0f64..400.0,
        a0 in 0.0f64..3.0,
        b in 0.0f64..1.0,
        stiffness in 1e3f64..2e7,
        damping in 0.0f64..3e3,
        shear in 0.0f64..3e3,
        log_steps in 1.4f64..13.8,
        random in any::<bool>(),
        integrator in prop_oneof![Just("gear5"), Just("verlet")],
    ) {
        // Log-uniform from 4 to 10⁶ steps per cycle, so both sides of the bound are drawn.
        let steps = log_steps.exp() as u64;
        let sides = if periodic { "periodic" } else { "walls" };
        let placement = if random { "random" } else { "regular" };
        let overrides = vec![
            format!("particles.count={count}"), format!("container.width_d0={width}"),
            format!("container.sides=\"{sides}\""), format!("particles.polydispersity={w}"),
            format!("plate.frequency_hz={f}"), format!("plate.amplitude_d0={a0}"),
            format!("plate.modulation={b}"), format!("contact.stiffness_per_s2={stiffness}"),
            format!("contact.normal_damping_per_s={damping}"), format!("contact.shear_damping_per_s={shear}"),
            format!("run.steps_per_cycle={steps}"), format!("initial.placement={placement}"),
            format!("run.integrator={integrator}"),
        ];
        let Ok(scene) = Scene::parse(BASE, "fuzz.toml", &overrides) else { return Ok(()) };
        match Simulation::new(&scene) {
            Ok(mut sim) => {
                STARTED.fetch_add(1, Ordering::Relaxed);
                for _ in 0..50 {
                    match sim.step() {
                        Ok(()) => {}
                        Err(EngineError::NonFinite { .. }) => break,
                        Err(e) => prop_assert!(false, "unexpected error while stepping: {}", e),
                    }
                }
                prop_assert!(sim.states().iter().all(|p| [p.x, p.y, p.vx, p.vy].iter().all(|v| v.is_finite())));
            }
            Err(EngineError::Unstable { min_steps_per_cycle, .. }) => {
                REFUSED.fetch_add(1, Ordering::Relaxed);
                prop_assert!(min_steps_per_cycle > steps);
                let fixed = Scene::parse(BASE, "fuzz.toml", &[overrides, vec![format!("run.steps_per_cycle={min_steps_per_cycle}")]].concat());
                if let Ok(fixed) = fixed {
                    prop_assert!(!matches!(Simulation::new(&fixed), Err(EngineError::Unstable { .. })), "the advised step count is refused too");
                }
            }
            Err(EngineError::Initial(reason)) => prop_assert!(reason.to_string().contains("initial"), "{}", reason),
            Err(e) => prop_assert!(false, "unexpected refusal: {}", e),
        }
    }
}

#[test]
fn random_valid_scenes_start_or_are_refused() {
    accepted_scenes_start_or_are_refused_with_a_reason();
    let (started, refused) = (
        STARTED.load(Ordering::Relaxed),
        REFUSED.load(Ordering::Relaxed),
    );
    eprintln!("{started} scenes started, {refused} refused by the stability check");
    assert!(
        started >= 30 && refused >= 30,
        "the cases must exercise both outcomes: {started} started, {refused} refused"
    );
}
