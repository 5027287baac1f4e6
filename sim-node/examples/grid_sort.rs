//! Times the grid's counting sort alone (`CellGrid::rebuild_with`) on one and on two
//! threads, for a bed of ten rows in the order of a previous sort, as the engine hands it
//! over: `cargo run --release -p sim-node --example grid_sort -- [N]` (default 10⁴).
//! Prints the median and least time of 2000 sorts per thread count, and whether the pool
//! was used (it is only from `MIN_PER_THREAD` particles per thread).

use sim_node::engine::internals::CellGrid;
use sim_node::engine::internals::Pool;

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("N"))
        .unwrap_or(10_000);
    let width = n as f64 / 10.0;
    // Column-major like the grid's numbering, each disk jittered within its cell.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut jitter = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        0.3 * ((state % 1_000_000) as f64 / 1e6 - 0.5)
    };
    let x: Vec<f64> = (0..n).map(|i| (i / 10) as f64 + 0.5 + jitter()).collect();
    let y: Vec<f64> = (0..n).map(|i| (i % 10) as f64 + 0.5 + jitter()).collect();
    for threads in [1, 2] {
        let pool = Pool::new(threads);
        let mut grid = CellGrid::new(width, 1.35, false);
        grid.rebuild_with(&x, &y, &pool);
        let mut times: Vec<f64> = (0..2000)
            .map(|_| {
                let t = std::time::Instant::now();
                grid.rebuild_with(&x, &y, &pool);
                t.elapsed().as_secs_f64() * 1e6
            })
            .collect();
        times.sort_by(f64::total_cmp);
        println!(
            "{n} particles, {threads} thread(s): median {:.1} µs, least {:.1} µs, on the pool: {}",
            times[times.len() / 2],
            times[0],
            grid.sorted_in_parallel
        );
    }
}
