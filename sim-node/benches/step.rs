//! Cost of one step, reported by criterion as particle-steps per second (divide 1e9 by it
//! for ns per particle-step).
//!
//! - `step/fig1/200/*`: the Fig. 1 scene (periodic, modulated, polydisperse), both integrators.
//! - `step/walls/{10000,100000}/*`: the Fig. 3d wall scene (~10 layers, γ_s = 0) made wider.
//! - `effects/{shear_off,shear_off_mono}/*`: a γ_s = 0 scene (polydisperse, and monodisperse)
//!   through its specialised kernel against the same scene forced through the general kernel
//!   (same trajectory, see tests/specialisation.rs).
//! - `threads/walls/{10000,100000}/{verlet,gear5}/{1,2}`: the wall scene on 1 and 2 threads
//!   (`SimOptions::threads`), interleaved so that both see the same load.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use msgs::Scene;
use sim_node::engine::{SimOptions, Simulation};
use std::time::Duration;

fn scene(file: &str, overrides: &[String]) -> Scene {
    sim_node::engine::internals::repo_scene(file, overrides)
}

/// The Fig. 3d wall scene with `n` disks in a box `n / 10` d0 wide (the same ~10 layers).
fn walls(n: u64, integrator: &str) -> Scene {
    scene(
        "fig3d.toml",
        &[
            format!("particles.count={n}"),
            format!("container.width_d0={}", n / 10),
            format!("run.integrator={integrator}"),
        ],
    )
}

/// Lets the regular rows fall into contact so that the step costs what a packing costs.
fn settled(scene: &Scene, options: SimOptions) -> Simulation {
    let mut sim = Simulation::with_options(scene, options).expect("bench scene is stable");
    sim.run(1500).expect("warm-up stays finite");
    sim
}

fn step(c: &mut Criterion) {
    let mut group = c.benchmark_group("step");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    for integrator in ["verlet", "gear5"] {
        let cases = [
            (
                "fig1",
                200,
                scene("fig1b.toml", &[format!("run.integrator={integrator}")]),
            ),
            ("walls", 10_000, walls(10_000, integrator)),
            ("walls", 100_000, walls(100_000, integrator)),
        ];
        for (name, n, s) in cases {
            let mut sim = settled(&s, SimOptions::default());
            group.throughput(Throughput::Elements(n));
            group.bench_function(BenchmarkId::new(format!("{name}/{n}"), integrator), |b| {
                b.iter(|| sim.step().expect("finite"))
            });
        }
    }
    group.finish();
}

fn specialisation(c: &mut Criterion) {
    let mut group = c.benchmark_group("effects");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    group.throughput(Throughput::Elements(10_000));
    // Fig. 3d (γ_s = 0) as it is, and monodisperse (w = 0) as well.
    for (case, w) in [("shear_off", 0.5), ("shear_off_mono", 0.0)] {
        let mut s = walls(10_000, "verlet");
        s.particles.polydispersity = w;
        for (label, general) in [("specialised", false), ("general", true)] {
            let options = SimOptions {
                general_kernels: general,
                ..SimOptions::default()
            };
            let mut sim = settled(&s, options);
            group.bench_function(format!("{case}/{label}"), |b| {
                b.iter(|| sim.step().expect("finite"))
            });
        }
    }
    group.finish();
}

fn threads(c: &mut Criterion) {
    let mut group = c.benchmark_group("threads");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    for n in [10_000u64, 100_000] {
        for integrator in ["verlet", "gear5"] {
            let s = walls(n, integrator);
            group.throughput(Throughput::Elements(n));
            for threads in [1usize, 2] {
                let options = SimOptions {
                    threads,
                    ..SimOptions::default()
                };
                let mut sim = settled(&s, options);
                group.bench_function(
                    BenchmarkId::new(format!("walls/{n}/{integrator}"), threads),
                    |b| b.iter(|| sim.step().expect("finite")),
                );
            }
        }
    }
    group.finish();
}

criterion_group!(benches, step, specialisation, threads);
criterion_main!(benches);
