//! bus/N: what the bus costs. Throughput (steps per second of the stepping loop) of
//!
//! - the headless engine in this process (`Simulation::step` only), the engine plus the
//!   copy of the state into a `Vec`, and the whole headless run (engine, copy and
//!   `CycleAnalysis::push` in one thread, as `control-cli run` does);
//! - `sim-node` publishing every step to one `analysis-node` that reads every sample, in
//!   the default mode (never waits; lost samples counted) and in lossless mode;
//!
//! at N = 200 (Fig. 1b) and N = 100,000 (the same bed 500 times wider). Each configuration
//! runs `REPEATS` times, interleaved, because the machine is shared; the table gives the
//! median and the best run, and the cost 1 - x/baseline from the medians.
//!
//! `cargo bench -p tests --bench bus [-- N...]`

use std::time::{Duration, Instant};

use analysis_node::CycleAnalysis;
use msgs::Scene;
use sim_node::engine::Simulation;
use tests::{read_json, scene, Harness};

const REPEATS: usize = 5;

fn overrides(n: u64) -> Vec<String> {
    vec![
        format!("particles.count={n}"),
        // Ten layers, as Fig. 1b (N = 200, L = 20 d0).
        format!("container.width_d0={}", n / 10),
        // Measure from the first cycle on, so the analysis works on every sample.
        "run.relax_cycles=0".into(),
        "run.measure_cycles=1000".into(),
    ]
}

fn steps_for(n: u64) -> u64 {
    if n <= 1000 {
        40_000
    } else {
        400
    }
}

/// What the headless stepping loop does besides `step`.
#[derive(Clone, Copy, PartialEq)]
enum Headless {
    EngineOnly,
    /// The state copied into a `Vec` every step.
    Copy,
    /// Copy and `CycleAnalysis::push` every step: the loop of `control-cli run`.
    Analysis,
}

fn headless(n: u64, mode: Headless) -> f64 {
    let scene = Scene::load(&scene("fig1b.toml"), &overrides(n)).expect("scene");
    let mut sim = Simulation::new(&scene).expect("engine");
    let mut analysis = CycleAnalysis::from_scene(&scene);
    let mut states = Vec::new();
    let steps = steps_for(n);
    let started = Instant::now();
    for _ in 0..steps {
        sim.step().expect("finite");
        if mode != Headless::EngineOnly {
            sim.copy_states(&mut states);
            std::hint::black_box(&states);
        }
        if mode == Headless::Analysis {
            analysis.push(&sim.header(), &states).expect("analysis");
        }
    }
    steps as f64 / started.elapsed().as_secs_f64()
}

struct BusRun {
    steps_per_second: f64,
    received: u64,
    lost: u64,
}

fn bus(n: u64, lossless: bool) -> BusRun {
    let mut h = Harness::new(&format!("bench{n}"), Duration::from_secs(3600));
    let mut a = h.command("analysis-node");
    a.arg("--once")
        .arg("--no-figures")
        .arg("--quiet")
        .arg("--out")
        .arg(h.dir.join("a"));
    h.spawn("a", a);
    let report = h.dir.join("report.json");
    let mut sim = h.command("sim-node");
    sim.arg(scene("fig1b.toml"))
        .args([
            "--quiet",
            "--wait-for-subscribers",
            "1",
            "--steps",
            &steps_for(n).to_string(),
        ])
        .arg("--report")
        .arg(&report);
    for o in overrides(n) {
        sim.arg("--set").arg(o);
    }
    if lossless {
        sim.arg("--lossless");
    }
    h.spawn("sim", sim);
    let patience = Duration::from_secs(1800);
    assert!(h.wait("sim", patience).success(), "{}", h.log("sim"));
    assert!(h.wait("a", patience).success(), "{}", h.log("a"));
    let r = read_json(&report);
    let s = read_json(&h.dir.join("a/summary.json"));
    let run = BusRun {
        steps_per_second: r["steps_per_second"].as_f64().unwrap(),
        received: s["samples_received"].as_u64().unwrap(),
        lost: s["samples_lost"].as_u64().unwrap(),
    };
    h.finish();
    run
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn best(v: &[f64]) -> f64 {
    v.iter().cloned().fold(f64::MIN, f64::max)
}

fn main() {
    let ns: Vec<u64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let ns = if ns.is_empty() {
        vec![200, 100_000]
    } else {
        ns
    };
    println!("| N | steps | configuration | steps/s median | best | cost vs engine | cost vs headless run | samples received / lost |");
    println!("|---|---|---|---|---|---|---|---|");
    for n in ns {
        let (mut engine, mut engine_copy, mut engine_analysis) = (vec![], vec![], vec![]);
        let (mut safe, mut lossless) = (vec![], vec![]);
        let (mut safe_counts, mut lossless_counts) = (vec![], vec![]);
        for _ in 0..REPEATS {
            engine.push(headless(n, Headless::EngineOnly));
            engine_copy.push(headless(n, Headless::Copy));
            engine_analysis.push(headless(n, Headless::Analysis));
            let r = bus(n, false);
            safe.push(r.steps_per_second);
            safe_counts.push((r.received, r.lost));
            let r = bus(n, true);
            lossless.push(r.steps_per_second);
            lossless_counts.push((r.received, r.lost));
        }
        let base = median(engine.clone());
        let run = median(engine_analysis.clone());
        let row = |name: &str, v: &[f64], counts: &str| {
            let m = median(v.to_vec());
            println!(
                "| {n} | {} | {name} | {m:.0} | {:.0} | {:+.1} % | {:+.1} % | {counts} |",
                steps_for(n),
                best(v),
                100.0 * (1.0 - m / base),
                100.0 * (1.0 - m / run)
            );
        };
        let fmt = |c: &[(u64, u64)]| {
            c.iter()
                .map(|(r, l)| format!("{r}/{l}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        row("headless engine", &engine, "-");
        row("headless engine + copy of the state", &engine_copy, "-");
        row(
            "headless run (engine + copy + analysis, one thread)",
            &engine_analysis,
            "-",
        );
        row("bus, default (never waits)", &safe, &fmt(&safe_counts));
        row("bus, lossless", &lossless, &fmt(&lossless_counts));
    }
}
