//! The AVX2 versions of the per-particle passes and of the pair kernel (picked at start-up
//! where the CPU has them) give the same bits as the baseline ones: they run the same IEEE
//! operations on each particle or pair, four at a time, reduce only booleans, and the pair
//! kernel adds its pairs into the accelerations in list order. On a CPU without AVX2 both
//! runs take the baseline passes and the test holds trivially.

mod common;

use common::state_bits;
use msgs::Scene;
use sim_node::engine::{SimOptions, Simulation};

fn scene(file: &str, integrator: &str, extra: &[&str]) -> Scene {
    let mut overrides = vec![format!("run.integrator={integrator}")];
    overrides.extend(extra.iter().map(|s| s.to_string()));
    sim_node::engine::internals::repo_scene(file, &overrides)
}

/// The scenes: walls, periodic sides, and the two boundary branches the plain scenes leave
/// out, a lid and the clipped (never attractive) contact law; and equal disks (the pair
/// kernel without radii).
const CASES: [(&str, &[&str]); 6] = [
    ("fig3d.toml", &[]),
    ("fig3d.toml", &["particles.polydispersity=0"]),
    ("fig1b.toml", &[]),
    ("fig1b.toml", &["container.lid_height_d0=12"]),
    ("fig3d.toml", &["contact.clip_attraction=true"]),
    (
        "fig1b.toml",
        &["container.lid_height_d0=12", "contact.clip_attraction=true"],
    ),
];

#[test]
fn avx2_and_baseline_passes_give_the_same_bits() {
    for (file, extra) in CASES {
        for integrator in ["verlet", "gear5"] {
            let s = scene(file, integrator, extra);
            let run = |simd| {
                let options = SimOptions {
                    simd,
                    energy_ledger: true,
                    ..SimOptions::default()
                };
                let mut sim = Simulation::with_options(&s, options).unwrap();
                sim.run(3000).unwrap();
                let ledger = sim.energy_ledger().expect("the ledger is on").clone();
                (state_bits(&sim), sim.neighbour_builds(), ledger)
            };
            let (simd, baseline) = (run(true), run(false));
            assert!(
                simd.1 > 10,
                "{file} {extra:?} {integrator}: the run must rebuild the list"
            );
            assert!(
                simd.0 == baseline.0,
                "{file} {extra:?} {integrator}: AVX2 and baseline passes differ"
            );
            // The ledger's AVX2 pair loop: the same sums, bit for bit.
            assert!(
                simd.2.dissipated_normal > 0.0 && simd.2.plate_work != 0.0,
                "{file} {extra:?} {integrator}: the ledger must book something"
            );
            assert!(
                simd.2 == baseline.2,
                "{file} {extra:?} {integrator}: AVX2 and baseline ledgers differ: {:?} against {:?}",
                simd.2,
                baseline.2
            );
        }
    }
}
