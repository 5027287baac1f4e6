//! `control-cli bench`: what a scene costs on this machine, per integrator and thread
//! count, without the bus. Each round builds every configuration afresh, lets the bed leave
//! its initial state for `--warmup` steps and times `--steps` more; rounds interleave the
//! configurations so that a shared machine's drift hits them alike, and the speed-up of
//! each against the first is the median of the per-round ratios (which cancels most of
//! that drift). Every round of a configuration must end in the same state, bit for bit:
//! the engine is deterministic for a given thread count, and the bench says so if not.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use msgs::Scene;
use serde::Serialize;
use sim_node::engine::{SimOptions, Simulation};

use crate::commands::Format;
use crate::study::measure::median;

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Scene file (TOML), e.g. scenes/fig3d.toml.
    pub scene: PathBuf,
    /// Override a scene key (repeatable): --set particles.count=10000 --set container.width_d0=1000.
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Integrators to time, comma-separated (default: the scene's run.integrator).
    #[arg(long, value_delimiter = ',', value_name = "verlet|gear5,...")]
    pub integrator: Vec<String>,
    /// Thread counts to time, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1", value_name = "N,...")]
    pub threads: Vec<usize>,
    /// Steps before the timed ones, so that the bed has left its initial rows.
    #[arg(long, default_value_t = 1500, value_name = "STEPS")]
    pub warmup: u64,
    /// Steps timed in each round.
    #[arg(long, default_value_t = 2000, value_name = "STEPS")]
    pub steps: u64,
    /// Rounds; every configuration runs once per round.
    #[arg(long, default_value_t = 3, value_name = "R")]
    pub rounds: usize,
    /// Keep the energy ledger on (as `run` does unless --no-energy-ledger).
    #[arg(long)]
    pub energy_ledger: bool,
    /// Output format: a table for people, JSON (one object per configuration per line).
    #[arg(long, value_enum, default_value_t = Format::Table, value_name = "FORMAT")]
    pub format: Format,
}

/// One configuration's timings over all rounds.
#[derive(Debug, Serialize)]
pub struct BenchResult {
    pub scene: String,
    pub particles: usize,
    pub integrator: String,
    pub threads: usize,
    /// Threads the engine ran on: fewer than asked when the box is too narrow or holds
    /// fewer than 1024 particles per thread.
    pub threads_used: usize,
    pub energy_ledger: bool,
    pub warmup_steps: u64,
    pub steps: u64,
    /// Median over the rounds, wall-clock ns per particle-step.
    pub ns_per_particle_step: f64,
    /// Every round's figure, in order.
    pub rounds_ns: Vec<f64>,
    /// The first configuration's time over this one's, median of the per-round ratios.
    pub speedup_vs_first: f64,
    /// The same integrator's time on the first of --threads over this one's, likewise.
    pub speedup_vs_first_threads: f64,
    pub particle_steps_per_second: f64,
    /// Simulated seconds per wall second at the median.
    pub times_real_time: f64,
    /// Neighbour-list builds in the timed steps (the same every round).
    pub list_builds: u64,
    /// Per-particle state the engine holds for the step (particles and integrator).
    pub state_bytes_per_particle: f64,
    /// FNV-1a of the final state's bits, the same every round.
    pub state_checksum: String,
    /// Peak resident memory of the bench process so far (Linux `VmHWM`), MB: that of the
    /// largest configuration timed, as every configuration runs in this one process.
    pub process_peak_rss_mb: Option<f64>,
}

/// A configuration to time, and what its rounds measured.
struct Config {
    integrator: String,
    threads: usize,
    scene: Scene,
    ns: Vec<f64>,
    builds: u64,
    bytes_per_particle: f64,
    time_step: f64,
    threads_used: usize,
    checksum: Option<u64>,
}

pub fn run(args: BenchArgs) -> Result<()> {
    if args.threads.contains(&0) {
        bail!(
            "--threads: every count must be at least 1 (got {:?})",
            args.threads
        );
    }
    if args.steps == 0 {
        bail!("--steps must be at least 1: the number of steps timed in each round");
    }
    if args.rounds == 0 {
        bail!("--rounds must be at least 1");
    }
    let base = Scene::load(&args.scene, &args.overrides)?;
    let integrators = if args.integrator.is_empty() {
        vec![None]
    } else {
        args.integrator.iter().map(Some).collect()
    };
    let mut configs = Vec::new();
    for integrator in integrators {
        // The scene's own parser checks the name and says which ones it knows.
        let scene = match integrator {
            None => base.clone(),
            Some(name) => {
                let mut overrides = args.overrides.clone();
                overrides.push(format!("run.integrator={name}"));
                Scene::load(&args.scene, &overrides)
                    .with_context(|| format!("--integrator {name}"))?
            }
        };
        for &threads in &args.threads {
            configs.push(Config {
                integrator: scene.run.integrator.to_string(),
                threads,
                scene: scene.clone(),
                ns: Vec::new(),
                builds: 0,
                bytes_per_particle: 0.0,
                time_step: 0.0,
                threads_used: 0,
                checksum: None,
            });
        }
    }
    let table = args.format == Format::Table;
    for round in 0..args.rounds {
        if table {
            eprintln!("round {}/{}", round + 1, args.rounds);
        }
        for c in configs.iter_mut() {
            if let Err(e) = time_one(c, &args) {
                // What the finished rounds measured is still worth printing.
                print_results(&configs_done(&configs, &args), args.format);
                return Err(e);
            }
        }
    }
    print_results(&configs_done(&configs, &args), args.format);
    Ok(())
}

/// Builds, warms up and times one configuration once; checks its final state against the
/// earlier rounds'.
fn time_one(c: &mut Config, args: &BenchArgs) -> Result<()> {
    let what = format!("{} on {} thread(s)", c.integrator, c.threads);
    let options = SimOptions {
        threads: c.threads,
        energy_ledger: args.energy_ledger,
        ..SimOptions::default()
    };
    let mut sim = Simulation::with_options(&c.scene, options)
        .with_context(|| format!("{}: cannot start {what}", args.scene.display()))?;
    sim.run(args.warmup)
        .with_context(|| format!("{what}: during the {} warm-up steps", args.warmup))?;
    let builds = sim.neighbour_builds();
    let t = Instant::now();
    sim.run(args.steps)
        .with_context(|| format!("{what}: during the timed steps"))?;
    let wall = t.elapsed().as_secs_f64();
    // A round that ended elsewhere than round 1 is not a timing of the same work.
    let sum = sim.state_checksum();
    match c.checksum {
        None => c.checksum = Some(sum),
        Some(earlier) if earlier != sum => bail!(
            "{what}: round {} ended in another state than round 1 ({sum:016x} against \
             {earlier:016x}); the engine should be deterministic for a given thread count",
            c.ns.len() + 1
        ),
        Some(_) => {}
    }
    let n = sim.particle_count().max(1);
    c.ns.push(wall * 1e9 / (args.steps as f64 * n as f64));
    c.builds = sim.neighbour_builds() - builds;
    c.bytes_per_particle = sim.state_bytes() as f64 / n as f64;
    c.time_step = sim.time_step();
    c.threads_used = sim.threads_in_use();
    Ok(())
}

/// The results of every configuration with at least one finished round.
fn configs_done(configs: &[Config], args: &BenchArgs) -> Vec<BenchResult> {
    let first = &configs[0].ns;
    let peak = peak_rss_mb();
    configs
        .iter()
        .filter(|c| !c.ns.is_empty())
        .map(|c| {
            let ns = median(&c.ns);
            let ratio = |base: &[f64]| {
                let r: Vec<f64> = base.iter().zip(&c.ns).map(|(a, b)| a / b).collect();
                median(&r)
            };
            let same = configs
                .iter()
                .find(|o| o.integrator == c.integrator)
                .map_or(&c.ns, |o| &o.ns);
            let n = c.scene.particles.count as f64;
            BenchResult {
                scene: c.scene.scene.name.clone(),
                particles: c.scene.particles.count as usize,
                integrator: c.integrator.clone(),
                threads: c.threads,
                threads_used: c.threads_used,
                energy_ledger: args.energy_ledger,
                warmup_steps: args.warmup,
                steps: args.steps,
                ns_per_particle_step: ns,
                rounds_ns: c.ns.clone(),
                speedup_vs_first: ratio(first),
                speedup_vs_first_threads: ratio(same),
                particle_steps_per_second: 1e9 / ns,
                times_real_time: c.time_step / (ns * 1e-9 * n),
                list_builds: c.builds,
                state_bytes_per_particle: c.bytes_per_particle,
                state_checksum: format!("{:016x}", c.checksum.unwrap_or(0)),
                process_peak_rss_mb: peak,
            }
        })
        .collect()
}

fn print_results(results: &[BenchResult], format: Format) {
    match format {
        Format::Json => {
            for r in results {
                println!(
                    "{}",
                    serde_json::to_string(r).expect("plain numbers and strings")
                );
            }
        }
        Format::Table => {
            let Some(r0) = results.first() else {
                return;
            };
            println!(
                "{}: {} particles, {} warm-up + {} timed steps, {} round(s){}",
                r0.scene,
                r0.particles,
                r0.warmup_steps,
                r0.steps,
                results.iter().map(|r| r.rounds_ns.len()).max().unwrap_or(0),
                if r0.energy_ledger {
                    ", energy ledger on"
                } else {
                    ""
                }
            );
            println!(
                "{:<10} {:>7} {:>12} {:>9} {:>10} {:>12} {:>11} {:>7} {:>11}  rounds (ns)",
                "integrator",
                "threads",
                "ns/particle",
                "vs first",
                "vs thr[0]",
                "particle/s",
                "× real time",
                "builds",
                "B/particle"
            );
            for r in results {
                let rounds: Vec<String> = r.rounds_ns.iter().map(|v| format!("{v:.2}")).collect();
                let threads = if r.threads_used == r.threads {
                    r.threads.to_string()
                } else {
                    format!("{} ({})", r.threads, r.threads_used)
                };
                println!(
                    "{:<10} {:>7} {:>12.2} {:>8.2}× {:>9.2}× {:>12.3e} {:>11.2} {:>7} {:>11.0}  {}",
                    r.integrator,
                    threads,
                    r.ns_per_particle_step,
                    r.speedup_vs_first,
                    r.speedup_vs_first_threads,
                    r.particle_steps_per_second,
                    r.times_real_time,
                    r.list_builds,
                    r.state_bytes_per_particle,
                    rounds.join(" ")
                );
            }
            if let Some(mb) = r0.process_peak_rss_mb {
                println!("peak RSS of this process (the largest configuration): {mb:.0} MB");
            }
            if results.iter().any(|r| r.threads_used != r.threads) {
                println!(
                    "threads \"a (b)\": a asked for, b used (fewer when the box is too narrow or \
                     holds fewer than 1024 particles per thread)"
                );
            }
        }
    }
}

/// `VmHWM` of /proc/self/status in MB (10⁶ bytes); None where there is no such file.
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0 / 1e6)
}
