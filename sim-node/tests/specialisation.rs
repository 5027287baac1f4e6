//! Simulate only the effects a scene calls for: the scene's enabled set selects a specialised
//! step at start-up. These tests check that the specialised step computes the same physics
//! as the general one (every effect on, with zero coefficients where the scene has none), and
//! that a disabled effect holds no per-particle memory. The speed difference is measured in
//! `benches/step.rs` (`effects/shear_off/*`), not here.

use msgs::Scene;
use sim_node::engine::{SimOptions, Simulation};

fn scene(file: &str, overrides: &[&str]) -> Scene {
    sim_node::engine::internals::repo_scene(file, overrides)
}

fn max_difference(a: &Simulation, b: &Simulation) -> f64 {
    a.states()
        .iter()
        .zip(b.states())
        .map(|(p, q)| {
            [
                (p.x - q.x) / 1e-3,
                (p.y - q.y) / 1e-3,
                p.vx - q.vx,
                p.vy - q.vy,
            ]
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()))
        })
        .fold(0.0, f64::max)
}

fn same_trajectory(s: &Scene) {
    let mut special = Simulation::new(s).unwrap();
    let general_options = SimOptions {
        general_kernels: true,
        ..SimOptions::default()
    };
    let mut general = Simulation::with_options(s, general_options).unwrap();
    assert_ne!(
        special.effects(),
        general.effects(),
        "the scene must switch something off"
    );
    for _ in 0..4 {
        special.run(500).unwrap();
        general.run(500).unwrap();
        let d = max_difference(&special, &general);
        assert!(
            d <= 1e-12,
            "specialised and general steps differ by {d:e} (positions in mm, velocities in m/s)"
        );
    }
}

#[test]
fn shear_off_walls_scene_matches_general_kernel() {
    // Fig. 3d: γ_s = 0, walls, polydisperse.
    for integrator in ["verlet", "gear5"] {
        same_trajectory(&scene(
            "fig3d.toml",
            &[&format!("run.integrator={integrator}")],
        ));
    }
}

#[test]
fn monodisperse_periodic_scene_matches_general_kernel() {
    for integrator in ["verlet", "gear5"] {
        same_trajectory(&scene(
            "fig1b.toml",
            &[
                "particles.polydispersity=0",
                &format!("run.integrator={integrator}"),
            ],
        ));
    }
}

#[test]
fn disabled_effects_hold_no_memory() {
    let full = Simulation::new(&scene("fig1b.toml", &["run.integrator=verlet"])).unwrap();
    let lean = Simulation::new(&scene(
        "fig3d.toml",
        &["particles.polydispersity=0", "run.integrator=verlet"],
    ))
    .unwrap();
    let n = 200;
    // Periodic + polydisperse: radius (8 B) and seam counter (4 B) per particle on top.
    assert_eq!(full.state_bytes() - lean.state_bytes(), n * (8 + 4));
    assert!(!lean.effects().polydisperse && !lean.effects().periodic && !lean.effects().pair_shear);
}
