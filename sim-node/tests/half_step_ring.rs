//! Verlet's half-step velocities kept in a small ring per thread between a particle's drift
//! and its kick (`SimOptions::half_step_ring`) give the same bits as keeping them in whole
//! arrays: the same operations, only another place for an intermediate. The scenes are
//! large enough for a ring (it needs a few blocks' worth of particles per strip: 4096 slots
//! with blocks of 1024, so 12,000 particles on two threads), with walls and with
//! periodic sides (whose seam makes strip 0's head wait to the end of the sweep, in the
//! whole arrays), on one and two threads; the engine also asserts at every block that the
//! drift ahead never comes round to a slot not yet kicked.

mod common;

use common::state_bits;
use msgs::Scene;
use sim_node::engine::{SimOptions, Simulation};

fn scene(n: usize, extra: &[&str]) -> Scene {
    let mut overrides = vec![
        format!("particles.count={n}"),
        format!("container.width_d0={}", n / 10),
        "run.integrator=verlet".to_string(),
    ];
    overrides.extend(extra.iter().map(|s| s.to_string()));
    sim_node::engine::internals::repo_scene("fig3d.toml", &overrides)
}

#[test]
fn the_half_step_ring_gives_the_same_bits_as_whole_arrays() {
    let cases: [&[&str]; 3] = [
        &[],
        &["container.sides=periodic"],
        &["container.sides=periodic", "particles.polydispersity=0.5"],
    ];
    for extra in cases {
        let s = scene(12_000, extra);
        for threads in [1, 2] {
            let run = |ring| {
                let options = SimOptions {
                    threads,
                    half_step_ring: ring,
                    energy_ledger: true,
                    ..SimOptions::default()
                };
                let mut sim = Simulation::with_options(&s, options).unwrap();
                sim.run(2500).unwrap();
                let ledger = sim.energy_ledger().expect("the ledger is on").clone();
                let slots = sim.half_step_ring_slots();
                (
                    state_bits(&sim),
                    sim.neighbour_builds(),
                    ledger,
                    slots,
                    sim.threads_in_use(),
                )
            };
            let (ring, arrays) = (run(true), run(false));
            assert_eq!(
                ring.4, threads,
                "{extra:?}: {threads} threads expected in use"
            );
            assert!(
                ring.1 > 10,
                "{extra:?} {threads}T: the run must rebuild the list"
            );
            assert!(
                ring.3[..threads].iter().all(|&m| m > 0 && m < 12_000),
                "{extra:?} {threads}T: every thread must use a ring, slots {:?}",
                ring.3
            );
            assert!(arrays.3.iter().all(|&m| m == 0), "ring off: {:?}", arrays.3);
            assert!(
                ring.0 == arrays.0,
                "{extra:?} {threads}T: the ring changed the trajectory"
            );
            assert!(
                ring.2 == arrays.2,
                "{extra:?} {threads}T: the ledgers differ"
            );
        }
    }
}
