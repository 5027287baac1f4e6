//! Throughput of `CycleAnalysis::push` at N = 200 and 100 000, with the velocity field on,
//! on every 10th sample, and off, with ids shuffled as after many cycles of convection.
//! `cargo run --release -p analysis-node --example push_throughput`

#[allow(unused_imports)]
use analysis_node::{cycles, displacement};
use analysis_node::{AnalysisConfig, CycleAnalysis};
use msgs::{ParticleState, StepHeader};

// The test data, shared with the unit tests (its `crate::` paths resolve to the imports
// above).
#[allow(dead_code)]
#[path = "../src/test_support.rs"]
mod test_support;
use test_support::{header, particle, scene_of_width};

fn main() {
    for (n, width_d0, steps) in [(200u64, 20.0, 200_000u64), (100_000, 1000.0, 300)] {
        let s = scene_of_width(n, "periodic", width_d0, 0, 1_000_000);
        let d0 = s.d0();
        let columns = width_d0 as u64;
        // Shuffled ids, as after many cycles of convection: neighbours in memory are
        // not neighbours in space.
        let mut ps: Vec<ParticleState> = (0..n)
            .map(|i| {
                let k = (i * 7919) % n;
                particle(
                    (k % columns) as f64 * d0,
                    (k / columns) as f64 * d0,
                    1e-3,
                    -1e-3,
                    d0,
                )
            })
            .collect();
        for (label, field_cycles, interval) in [
            ("field on", None, 1),
            ("field every 10th sample", None, 10),
            ("field off", Some(0), 1),
        ] {
            let mut config = AnalysisConfig::from_scene(&s);
            config.field_cycles = field_cycles;
            config.field_sample_interval = interval;
            let mut a = CycleAnalysis::new(&s, config);
            let headers: Vec<StepHeader> = (0..steps).map(|step| header(&s, step)).collect();
            let start = std::time::Instant::now();
            for h in &headers {
                ps[0].vy = h.time;
                a.push(h, &ps).unwrap();
            }
            let per_particle = start.elapsed().as_secs_f64() / (steps * n) as f64;
            println!(
                "push, N = {n} ({label}): {:.2} ns per particle",
                per_particle * 1e9
            );
        }
    }
}
