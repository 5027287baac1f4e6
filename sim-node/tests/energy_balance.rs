//! The energy ledger closes: over a few drive cycles, the change of kinetic, gravitational
//! and elastic energy equals the plate's work minus the normal and shear dissipation plus
//! the asymmetry work of unequal masses, up to the integration error, which must shrink as
//! the step is refined. This is what makes the ledger usable as an accuracy measure.

use msgs::Scene;
use sim_node::engine::{EnergyLedger, SimOptions, Simulation};

fn wall_scene(integrator: &str, steps_per_cycle: u64, polydispersity: f64) -> Scene {
    let overrides = vec![
        format!("run.integrator={integrator}"),
        format!("run.steps_per_cycle={steps_per_cycle}"),
        format!("particles.polydispersity={polydispersity}"),
        "particles.count=60".to_string(),
        "container.width_d0=10".to_string(),
        // Shear on, so that both dissipation channels are exercised.
        "contact.shear_damping_per_s=300".to_string(),
    ];
    sim_node::engine::internals::repo_scene("fig3d.toml", &overrides)
}

/// Largest |residual| over the run, sampled every tenth of a cycle, relative to the plate's
/// work by then. The maximum over time is a robust norm: the residual at one instant can
/// pass through zero by chance.
fn relative_residual(scene: &Scene, cycles: u64) -> (f64, f64) {
    let (residual, ledger) = relative_residual_of(scene, cycles, true);
    (residual, ledger.plate_work)
}

/// [`relative_residual`] and the ledger at the end, checking that the shear dissipation
/// books something if `shear`.
fn relative_residual_of(scene: &Scene, cycles: u64, shear: bool) -> (f64, EnergyLedger) {
    let options = SimOptions {
        energy_ledger: true,
        ..SimOptions::default()
    };
    let mut sim = Simulation::with_options(scene, options).unwrap();
    let mut worst = 0.0f64;
    for _ in 0..10 * cycles {
        sim.run(scene.run.steps_per_cycle / 10).unwrap();
        let ledger = sim.energy_ledger().unwrap();
        worst = worst.max(ledger.residual(&sim.energy()).abs());
    }
    let ledger = sim.energy_ledger().unwrap();
    assert!(
        ledger.plate_work > 0.0
            && ledger.dissipated_normal > 0.0
            && (!shear || ledger.dissipated_shear > 0.0),
        "{ledger:?}"
    );
    (worst / ledger.plate_work, ledger.clone())
}

/// Verlet's own O(h²) error dominates its residual, which falls 16x for a 4x finer step.
/// Gear's integration error is far smaller; what remains is the ledger's trapezoidal rule
/// across the instants where a contact opens or closes (the dashpot's power jumps there),
/// an O(h) term per event, so its residual only has to stay small and fall.
#[test]
fn the_ledger_closes_and_converges_with_the_step() {
    for (integrator, bound, factor) in [("verlet", 1e-3, 8.0), ("gear5", 1e-4, 1.0)] {
        for w in [0.0, 0.5] {
            let coarse = relative_residual(&wall_scene(integrator, 2000, w), 3).0;
            let fine = relative_residual(&wall_scene(integrator, 8000, w), 3).0;
            eprintln!("{integrator} w = {w}: relative residual {coarse:.3e} at 2000 steps/cycle, {fine:.3e} at 8000");
            assert!(
                coarse < bound,
                "{integrator} w = {w}: residual {coarse:e} of the plate work"
            );
            assert!(
                fine < coarse / factor,
                "{integrator} w = {w}: {coarse:e} -> {fine:e} does not converge"
            );
        }
    }
}

#[test]
fn monodisperse_pairs_do_no_asymmetry_work() {
    let options = SimOptions {
        energy_ledger: true,
        ..SimOptions::default()
    };
    let mut sim = Simulation::with_options(&wall_scene("verlet", 2000, 0.0), options).unwrap();
    sim.run(2000).unwrap();
    assert_eq!(sim.energy_ledger().unwrap().asymmetry_work, 0.0);
}

#[test]
fn the_ledger_does_not_change_the_trajectory() {
    let scene = wall_scene("gear5", 2000, 0.5);
    let mut plain = Simulation::new(&scene).unwrap();
    let mut booked = Simulation::with_options(
        &scene,
        SimOptions {
            energy_ledger: true,
            ..SimOptions::default()
        },
    )
    .unwrap();
    plain.run(1000).unwrap();
    booked.run(1000).unwrap();
    assert_eq!(plain.states(), booked.states());
}

/// The Fig. 1(b) scene, B = 0.5: a modulated plate, whose slope the contact force ignores.
fn modulated_scene(integrator: &str, steps_per_cycle: u64) -> Scene {
    let overrides = vec![
        format!("run.integrator={integrator}"),
        format!("run.steps_per_cycle={steps_per_cycle}"),
    ];
    sim_node::engine::internals::repo_scene("fig1b.toml", &overrides)
}

/// With B ≠ 0 the balance closes only with the slope work booked (docs/model.md §5): without
/// it the residual would be the slope work itself, a fixed part of the plate's work (about
/// 4e-3 here) that no finer step removes. With it the residual is the integration error:
/// Verlet's falls about 4× for every halving of the step (second order), and Gear's is
/// small already at the paper's step.
#[test]
fn the_slope_work_closes_the_balance_on_a_modulated_plate() {
    let cycles = 3;
    let mut residuals = Vec::new();
    for steps_per_cycle in [4000, 8000, 16000] {
        let (residual, ledger) =
            relative_residual_of(&modulated_scene("verlet", steps_per_cycle), cycles, false);
        let slope = ledger.slope_work / ledger.plate_work;
        eprintln!("verlet {steps_per_cycle} steps/cycle: residual {residual:.3e}, slope work {slope:.3e} of the plate work");
        assert!(
            slope.abs() > 20.0 * residual,
            "{steps_per_cycle}: the slope work ({slope:e}) must be far above the residual ({residual:e})"
        );
        residuals.push(residual);
    }
    for w in residuals.windows(2) {
        let ratio = w[0] / w[1];
        assert!(
            (3.0..5.5).contains(&ratio),
            "halving the step divides the residual by {ratio} (second order: 4), {residuals:?}"
        );
    }
    let (residual, ledger) = relative_residual_of(&modulated_scene("gear5", 2000), cycles, false);
    let slope = ledger.slope_work / ledger.plate_work;
    eprintln!(
        "gear5 2000 steps/cycle: residual {residual:.3e}, slope work {slope:.3e} of the plate work"
    );
    assert!(
        residual < 1e-4 && slope.abs() > 20.0 * residual,
        "gear5: residual {residual:e}, slope work {slope:e}"
    );
}
