//! The energy ledger closes: over a few drive cycles, the change of kinetic, gravitational
//! and elastic energy equals the plate's work minus the normal and shear dissipation plus
//! the asymmetry work of unequal masses, up to the integration error, which must shrink as
//! the step is refined. This is what makes the ledger usable as an accuracy measure (issue 5).

use msgs::Scene;
use sim_node::engine::{SimOptions, Simulation};

fn wall_scene(integrator: &str, steps_per_cycle: u64, polydispersity: f64) -> Scene {
    let path = format!("{}/../scenes/fig3d.toml", env!("CARGO_MANIFEST_DIR"));
    let overrides = vec![
        format!("run.integrator={integrator}"),
        format!("run.steps_per_cycle={steps_per_cycle}"),
        format!("particles.polydispersity={polydispersity}"),
        "particles.count=60".to_string(),
        "container.width_d0=10".to_string(),
        // Shear on, so that both dissipation channels are exercised.
        "contact.shear_damping_per_s=300".to_string(),
    ];
    Scene::load(path.as_ref(), &overrides).unwrap()
}

/// |residual| / plate work after `cycles` drive cycles.
fn relative_residual(scene: &Scene, cycles: u64) -> (f64, f64) {
    let options = SimOptions {
        energy_ledger: true,
        ..SimOptions::default()
    };
    let mut sim = Simulation::with_options(scene, options).unwrap();
    sim.run(cycles * scene.run.steps_per_cycle).unwrap();
    let ledger = sim.energy_ledger().unwrap();
    let residual = ledger.residual(&sim.energy());
    assert!(
        ledger.plate_work > 0.0 && ledger.dissipated_normal > 0.0 && ledger.dissipated_shear > 0.0,
        "{ledger:?}"
    );
    (residual.abs() / ledger.plate_work, ledger.plate_work)
}

#[test]
fn the_ledger_closes_and_converges_with_the_step() {
    for integrator in ["verlet", "gear5"] {
        for w in [0.0, 0.5] {
            let coarse = relative_residual(&wall_scene(integrator, 2000, w), 3).0;
            let fine = relative_residual(&wall_scene(integrator, 8000, w), 3).0;
            eprintln!("{integrator} w = {w}: relative residual {coarse:.3e} at 2000 steps/cycle, {fine:.3e} at 8000");
            assert!(
                coarse < 1e-2,
                "{integrator} w = {w}: residual {coarse:e} of the plate work"
            );
            assert!(
                fine < coarse / 3.0,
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
