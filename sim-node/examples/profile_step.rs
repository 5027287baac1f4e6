//! Runs the wall scene of the step benchmark for a fixed number of steps, for profilers
//! (`perf record`, `valgrind --tool=callgrind`) that want a plain binary:
//! `cargo run --release -p sim-node --example profile_step -- [N] [STEPS] [verlet|gear5] [special|general] [KEY=VALUE]...`
//! (the trailing arguments override scene keys, e.g. `particles.polydispersity=0`; `threads=T`
//! sets `SimOptions::threads`, `window=K` prints the cost of every K steps, `simd=false` the baseline passes instead of AVX2, `ledger=true` the energy ledger on, `ring=false` Verlet's half-step velocities in whole arrays, `skin=S` the skin in d0, `scene=FILE` another scene from
//! `scenes/` with its own N and width, e.g. `scene=fig1b.toml`). The last field is a checksum of the
//! final state, to check that an optimisation kept the trajectory bit for bit. Built with
//! `--features phase-timers` it also prints the mean time of each phase of a rebuild and of
//! the sweeps (to stderr; the warm-up's steps count too). It ends with the listed pairs per
//! particle and the half-step rings' slots (stderr).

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
    let mut overrides = vec![
        format!("particles.count={n}"),
        format!("container.width_d0={}", n / 10),
        format!("run.integrator={integrator}"),
    ];
    let mut threads = 1;
    let mut window = 0u64;
    let mut simd = true;
    let mut skin = SimOptions::default().skin_d0;
    let mut ledger = false;
    let mut ring = true;
    let mut file = "fig3d.toml".to_string();
    for a in args.iter().skip(5) {
        if let Some(t) = a.strip_prefix("threads=") {
            threads = t.parse().expect("threads=T");
        } else if let Some(w) = a.strip_prefix("window=") {
            window = w.parse().expect("window=K");
        } else if let Some(s) = a.strip_prefix("simd=") {
            simd = s.parse().expect("simd=true|false");
        } else if let Some(l) = a.strip_prefix("ledger=") {
            ledger = l.parse().expect("ledger=true|false");
        } else if let Some(r) = a.strip_prefix("ring=") {
            ring = r.parse().expect("ring=true|false");
        } else if let Some(s) = a.strip_prefix("skin=") {
            skin = s.parse().expect("skin=S");
        } else if let Some(f) = a.strip_prefix("scene=") {
            file = f.to_string();
            overrides.retain(|o| o.starts_with("run."));
        } else {
            overrides.push(a.clone());
        }
    }
    let scene = sim_node::engine::internals::repo_scene(&file, &overrides);
    let n = scene.particles.count;
    let options = SimOptions {
        general_kernels: general,
        threads,
        simd,
        skin_d0: skin,
        energy_ledger: ledger,
        half_step_ring: ring,
        ..SimOptions::default()
    };
    let mut sim = Simulation::with_options(&scene, options).expect("stable");
    sim.run(1500).expect("warm-up");
    let cpu0 = cpu_ns();
    let t = std::time::Instant::now();
    if window > 0 {
        // The cost as the run goes on: ns per particle-step and list builds of each window.
        let mut done = 0;
        while done < steps {
            let k = window.min(steps - done);
            let (t0, b0) = (std::time::Instant::now(), sim.neighbour_builds());
            sim.run(k).expect("finite");
            let ns = t0.elapsed().as_secs_f64() * 1e9 / (k * n) as f64;
            done += k;
            let builds = sim.neighbour_builds() - b0;
            println!(
                "steps {:>7}: {ns:.2} ns per particle-step, {builds} list builds",
                1500 + done
            );
        }
    } else {
        sim.run(steps).expect("finite");
    }
    let ns = t.elapsed().as_secs_f64() * 1e9 / (steps * n) as f64;
    let cpu = (cpu_ns() - cpu0) as f64 / (steps * n) as f64;
    println!(
        "{n} particles, {steps} steps, {integrator}, {threads} thread(s): {ns:.2} ns per particle-step, {} list builds, {cpu:.2} CPU-ns per particle-step (all threads), state {:016x}",
        sim.neighbour_builds(),
        sim.state_checksum()
    );
    eprintln!(
        "{:.3} listed pairs per particle, ring slots {:?}",
        sim.listed_pairs() as f64 / n as f64,
        sim.half_step_ring_slots()
    );
    if cfg!(feature = "phase-timers") {
        eprintln!("{}", sim_node::engine::internals::phase_report());
    }
}

/// Time this process's threads have spent on a CPU, ns (Linux `schedstat`; 0 elsewhere):
/// on a shared machine it excludes the time other jobs held the cores.
fn cpu_ns() -> u64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .sum()
}
