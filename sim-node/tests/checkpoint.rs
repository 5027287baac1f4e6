//! An engine checkpoint resumes bit for bit: save, load into a new simulation and step on
//! gives the same state as stepping on without the round trip, for both integrators,
//! periodic and walls, one and two threads, with a drive change pending across the save.

use msgs::Scene;
use sim_node::engine::ResumeError;
use sim_node::engine::{SimOptions, Simulation};

fn scene(file: &str, overrides: &[String]) -> Scene {
    let path = format!("{}/../scenes/{file}", env!("CARGO_MANIFEST_DIR"));
    Scene::load(path.as_ref(), overrides).unwrap()
}

/// Wide enough (N = 2400, 240 d0) for two threads to share the step.
fn wide(file: &str, integrator: &str) -> Scene {
    scene(
        file,
        &[
            "particles.count=2400".into(),
            "container.width_d0=240".into(),
            format!("run.integrator={integrator}"),
        ],
    )
}

fn options(threads: usize) -> SimOptions {
    SimOptions {
        threads,
        energy_ledger: true,
        ..SimOptions::default()
    }
}

/// Every bit of the state in id order, with the step header and the energy ledger.
fn fingerprint(sim: &Simulation) -> (u64, String, String) {
    let ledger = sim.energy_ledger().map(|l| {
        [l.plate_work, l.dissipated_normal, l.dissipated_shear]
            .map(f64::to_bits)
            .to_vec()
    });
    (
        sim.state_checksum(),
        format!("{:?}", sim.header()),
        format!("{ledger:?} {}", sim.energy().kinetic.to_bits()),
    )
}

#[test]
fn save_load_continue_equals_continue() {
    for file in ["fig1b.toml", "fig3d.toml"] {
        for integrator in ["verlet", "gear5"] {
            for threads in [1, 2] {
                let s = wide(file, integrator);
                let what = format!("{file} {integrator} {threads} thread(s)");
                let mut straight = Simulation::with_options(&s, options(threads)).unwrap();
                assert_eq!(straight.threads_in_use(), threads, "{what}");
                straight.run(250).unwrap();
                // A change of f now and of A0 pending at the save.
                straight.set_frequency(55.0).unwrap();
                straight.set_amplitude(0.6 * s.d0()).unwrap();
                straight.run(3).unwrap();
                let bytes = straight.checkpoint_bytes();
                let mut resumed = Simulation::resume(&s, options(threads), &bytes).unwrap();
                assert_eq!(fingerprint(&resumed), fingerprint(&straight), "{what}");
                let builds = straight.neighbour_builds();
                straight.run(400).unwrap();
                resumed.run(400).unwrap();
                assert!(
                    straight.neighbour_builds() > builds,
                    "{what}: the list must rebuild after the save"
                );
                assert_eq!(fingerprint(&resumed), fingerprint(&straight), "{what}");
                assert_eq!(resumed.plate(), straight.plate(), "{what}");
            }
        }
    }
}

#[test]
fn a_checkpoint_of_another_scene_or_options_is_refused() {
    let s = wide("fig1b.toml", "verlet");
    let mut sim = Simulation::with_options(&s, options(1)).unwrap();
    sim.run(10).unwrap();
    let bytes = sim.checkpoint_bytes();
    let other = scene(
        "fig1b.toml",
        &[
            "particles.count=2400".into(),
            "container.width_d0=240".into(),
            "run.integrator=gear5".into(),
        ],
    );
    let e = Simulation::resume(&other, options(1), &bytes).unwrap_err();
    assert!(matches!(e, ResumeError::Mismatch(_)), "{e}");
    let e = Simulation::resume(&s, options(2), &bytes).unwrap_err();
    assert!(
        e.to_string()
            .contains("threads is 1 in the checkpoint, 2 now"),
        "{e}"
    );
    let e = Simulation::resume(&s, options(1), &bytes[..bytes.len() / 2]).unwrap_err();
    assert!(matches!(e, ResumeError::Decode(_)), "{e}");
}
