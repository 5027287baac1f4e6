//! Runs the wall scene of the step benchmark for a fixed number of steps, for profilers
//! (`perf record`, `valgrind --tool=callgrind`) that want a plain binary:
//! `cargo run --release -p sim-node --example profile_step -- [N] [STEPS] [verlet|gear5] [special|general] [KEY=VALUE]...`
//! (the trailing arguments override scene keys, e.g. `particles.polydispersity=0`).

use msgs::Scene;
use sim_node::engine::{SimOptions, Simulation};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: u64 = args.get(1).map(|s| s.parse().expect("N")).unwrap_or(10_000);
    let steps: u64 = args
        .get(2)
        .map(|s| s.parse().expect("STEPS"))
        .unwrap_or(2000);
    let integrator = args.get(3).cloned().unwrap_or_else(|| "verlet".into());
    let general = args.get(4).is_some_and(|s| s == "general");
    let path = format!("{}/../scenes/fig3d.toml", env!("CARGO_MANIFEST_DIR"));
    let mut overrides = vec![
        format!("particles.count={n}"),
        format!("container.width_d0={}", n / 10),
        format!("run.integrator={integrator}"),
    ];
    overrides.extend(args.iter().skip(5).cloned());
    let scene = Scene::load(path.as_ref(), &overrides).expect("scene");
    let options = SimOptions {
        general_kernels: general,
        ..SimOptions::default()
    };
    let mut sim = Simulation::with_options(&scene, options).expect("stable");
    sim.run(1500).expect("warm-up");
    let t = std::time::Instant::now();
    sim.run(steps).expect("finite");
    let ns = t.elapsed().as_secs_f64() * 1e9 / (steps * n) as f64;
    println!(
        "{n} particles, {steps} steps, {integrator}: {ns:.2} ns per particle-step, {} list builds",
        sim.neighbour_builds()
    );
}
