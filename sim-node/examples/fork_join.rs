//! What one fork-join of the step's pool costs on this machine: `Pool::run` with an empty
//! job, many times, against the same calls on one thread.
//! `cargo run --release -p sim-node --example fork_join -- [CALLS]`
use sim_node::engine::internals::Pool;
use std::time::Instant;

fn main() {
    let calls: u32 = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("CALLS"))
        .unwrap_or(200_000);
    for threads in [1, 2] {
        let pool = Pool::new(threads);
        let sink = std::sync::atomic::AtomicUsize::new(0);
        let job = |t: usize| {
            sink.fetch_add(t, std::sync::atomic::Ordering::Relaxed);
        };
        for _ in 0..1000 {
            pool.run(&job);
        }
        let mut per_call = Vec::new();
        for _ in 0..5 {
            let t0 = Instant::now();
            for _ in 0..calls {
                pool.run(&job);
            }
            per_call.push(t0.elapsed().as_secs_f64() * 1e9 / calls as f64);
        }
        per_call.sort_by(f64::total_cmp);
        println!(
            "{threads} thread(s): {:.0} ns per fork-join (median of 5 x {calls} calls; min {:.0}, max {:.0})",
            per_call[2], per_call[0], per_call[4]
        );
    }
}
