//! Cost per particle-step at a large N against a small one, measured in the same seconds:
//! both simulations live in this process and take turns (rounds of 100 steps each, so both
//! stay at the same simulated time), so that a noisy, shared machine slows both alike;
//! prints the medians and the median ratio over rounds.
//! `cargo run --release -p sim-node --example scaling -- [verlet|gear5] [N_SMALL] [N_LARGE] [ROUNDS] [threads=T]`
//! (the Fig. 3d wall scene, N/10 d0 wide, as `profile_step`; defaults 10⁴, 10⁶, 9 rounds).

use sim_node::engine::{SimOptions, Simulation};
use std::time::Instant;

fn sim(n: u64, integrator: &str, threads: usize) -> Simulation {
    let overrides = [
        format!("particles.count={n}"),
        format!("container.width_d0={}", n / 10),
        format!("run.integrator={integrator}"),
    ];
    let scene = sim_node::engine::internals::repo_scene("fig3d.toml", &overrides);
    let options = SimOptions {
        threads,
        ..SimOptions::default()
    };
    let mut sim = Simulation::with_options(&scene, options).expect("stable");
    sim.run(1500).expect("warm-up");
    sim
}

/// Wall ns per particle-step of `steps` steps.
fn measure(sim: &mut Simulation, steps: u64) -> f64 {
    let t = Instant::now();
    sim.run(steps).expect("finite");
    t.elapsed().as_secs_f64() * 1e9 / (steps * sim.particle_count() as u64) as f64
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let integrator = args.get(1).cloned().unwrap_or_else(|| "verlet".into());
    let arg = |k: usize, default: u64| {
        args.get(k)
            .map_or(default, |s| s.parse().expect("a number"))
    };
    let (small, large, rounds) = (arg(2, 10_000), arg(3, 1_000_000), arg(4, 9));
    let threads = args
        .iter()
        .find_map(|a| a.strip_prefix("threads="))
        .map_or(1, |t| t.parse().expect("threads=T"));
    let mut a = sim(small, &integrator, threads);
    let mut b = sim(large, &integrator, threads);
    // Each round runs the same number of steps on both sides: the bed fluidises over the
    // first ~10⁴ steps after the regular rows (the list is then rebuilt twice as often), so
    // the two must stay at the same simulated time; 100 steps hold ~5 rebuilds.
    let steps = 100;
    let (mut ns_a, mut ns_b, mut ratio) = (vec![], vec![], vec![]);
    for _ in 0..rounds {
        let x = measure(&mut a, steps);
        let y = measure(&mut b, steps);
        ns_a.push(x);
        ns_b.push(y);
        ratio.push(y / x);
    }
    println!(
        "{integrator}, {threads} thread(s): N = {small}: {:.2} ns, N = {large}: {:.2} ns per particle-step (medians of {rounds} alternating rounds); ratio {:.3} (median of the rounds' ratios; min {:.3}, max {:.3})",
        median(ns_a),
        median(ns_b),
        median(ratio.clone()),
        ratio.iter().copied().fold(f64::INFINITY, f64::min),
        ratio.iter().copied().fold(0.0, f64::max),
    );
}
