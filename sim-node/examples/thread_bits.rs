//! Runs the wall scene on one and on T threads in lockstep and reports the first step at
//! which any particle's state differs (a diagnostic of what makes the trajectory depend on
//! the thread count): `thread_bits N STEPS T [KEY=VALUE]...`.
use sim_node::engine::{SimOptions, Simulation};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: u64 = args[1].parse().expect("N");
    let steps: u64 = args[2].parse().expect("STEPS");
    let threads: usize = args[3].parse().expect("T");
    let mut overrides = vec![
        format!("particles.count={n}"),
        format!("container.width_d0={}", n / 10),
        "run.integrator=verlet".to_string(),
    ];
    overrides.extend(args.iter().skip(4).cloned());
    let scene = sim_node::engine::internals::repo_scene("fig3d.toml", &overrides);
    // THREAD_BITS_SIMD=false: the baseline passes on both.
    let simd = std::env::var("THREAD_BITS_SIMD").map_or(true, |v| v != "false");
    let one = SimOptions {
        simd,
        ..SimOptions::default()
    };
    let many = SimOptions { threads, ..one };
    let mut a = Simulation::with_options(&scene, one).expect("stable");
    let mut b = Simulation::with_options(&scene, many).expect("stable");
    let mut shown = 0;
    for k in 0..steps {
        let builds = a.neighbour_builds();
        a.step().expect("finite");
        b.step().expect("finite");
        let (sa, sb) = (a.states(), b.states());
        let diff: Vec<usize> = (0..sa.len())
            .filter(|&i| {
                let (p, q) = (&sa[i], &sb[i]);
                p.x.to_bits() != q.x.to_bits()
                    || p.y.to_bits() != q.y.to_bits()
                    || p.vx.to_bits() != q.vx.to_bits()
                    || p.vy.to_bits() != q.vy.to_bits()
            })
            .collect();
        if !diff.is_empty() && shown < 12 {
            shown += 1;
            println!(
                "step {}: {} particles differ (rebuild this step: {}), first ids {:?}",
                k + 1,
                diff.len(),
                a.neighbour_builds() != builds,
                &diff[..diff.len().min(8)]
            );
            for &i in diff.iter().take(2) {
                println!("  id {i}: one {:?}\n        many {:?}", sa[i], sb[i]);
            }
        }
    }
    println!(
        "state after {steps} steps: one {:016x}, many {:016x}",
        a.state_checksum(),
        b.state_checksum()
    );
}
