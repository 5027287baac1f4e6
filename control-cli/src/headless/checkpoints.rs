//! Checkpoints of `control-cli run`: when to write one, what it holds, and resuming.
//!
//! A checkpoint is written at a cycle boundary (the first sample of a new drive cycle,
//! after the analysis took it) into `OUT/checkpoint.bin`, atomically, and holds the engine
//! ([`Simulation::checkpoint_bytes`]), the analysis ([`CycleAnalysis::checkpoint_bytes`])
//! and how far the LAMMPS dump had been written. `--resume OUT` reads it back, truncates the
//! dump to that length, and steps on: the results equal those of the run that was never
//! interrupted, bit for bit (timings aside).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use analysis_node::CycleAnalysis;
use anyhow::{bail, Context, Result};
use clap::Args;
use msgs::checkpoint::{Checkpoint, Stamp};
use msgs::{Scene, StepHeader};
use serde::{Deserialize, Serialize};
use sim_node::engine::{SimOptions, Simulation};

/// The checkpoint's file name in the run's --out.
pub const FILE: &str = "checkpoint.bin";
const KIND: &str = "run";

#[derive(Debug, Args)]
pub struct CheckpointArgs {
    /// Write OUT/checkpoint.bin (atomically: temporary file, fsync, rename) at every K-th
    /// drive cycle boundary; `--resume OUT` continues from the last one. With checkpoints,
    /// SIGUSR1 (a batch system's warning before its time limit) writes one at the next cycle
    /// boundary and stops the run.
    #[arg(long, value_name = "K")]
    pub checkpoint_every_cycles: Option<u64>,
    /// Write a checkpoint at the first cycle boundary after every T minutes of wall time
    /// (with --checkpoint-every-cycles: whichever comes first).
    #[arg(long, value_name = "T")]
    pub checkpoint_every_minutes: Option<f64>,
    /// Continue the run whose --out is DIR from DIR/checkpoint.bin, with the same scene,
    /// --set overrides, --threads and flags; results go to DIR and equal, bit for bit, those
    /// of a run that was never interrupted (timings aside). Refused, naming what differs,
    /// for a checkpoint of another build, layout or scene.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
}

impl CheckpointArgs {
    /// Whether this run writes or reads checkpoints.
    pub fn any(&self) -> bool {
        self.checkpoint_every_cycles.is_some()
            || self.checkpoint_every_minutes.is_some()
            || self.resume.is_some()
    }

    /// Checks the values before any work is done.
    pub fn schedule(&self) -> Result<Schedule> {
        if self.checkpoint_every_cycles == Some(0) {
            bail!("--checkpoint-every-cycles must be at least 1");
        }
        let every = match self.checkpoint_every_minutes {
            Some(t) if !(t.is_finite() && t > 0.0) => {
                bail!("--checkpoint-every-minutes must be a positive number of minutes, got {t}")
            }
            Some(t) => Some(Duration::from_secs_f64(t * 60.0)),
            None => None,
        };
        Ok(Schedule {
            every_cycles: self.checkpoint_every_cycles,
            every,
            last_cycle: None,
            last_time: Instant::now(),
        })
    }
}

/// Set by SIGUSR1: a batch system's warning before its time limit (`sbatch
/// --signal=USR1@T`, or `control-cli sweep` passing it on) asks a run that writes checkpoints
/// to write one at the next cycle boundary and stop, so that `--resume` loses nothing.
static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_: libc::c_int) {
    STOP_REQUESTED.store(true, Ordering::SeqCst);
}

/// Catches SIGUSR1 (see [`STOP_REQUESTED`]); a run without checkpoints keeps the default,
/// which ends it.
pub fn catch_stop_signal() {
    // SAFETY: the handler only stores to a lock-free atomic, which is async-signal-safe.
    unsafe {
        libc::signal(
            libc::SIGUSR1,
            on_stop_signal as extern "C" fn(libc::c_int) as libc::sighandler_t,
        );
    }
}

/// Whether SIGUSR1 asked for a checkpoint and a stop.
pub fn stop_requested() -> bool {
    STOP_REQUESTED.load(Ordering::SeqCst)
}

/// When the next checkpoint is due.
#[derive(Debug)]
pub struct Schedule {
    every_cycles: Option<u64>,
    every: Option<Duration>,
    /// Cycle of the last sample seen (None before the first).
    last_cycle: Option<u64>,
    last_time: Instant,
}

impl Schedule {
    /// Whether a checkpoint is due after the sample with `header`: at the first sample of a
    /// cycle that is a multiple of K, or of any cycle once T has passed or a stop was asked.
    pub fn due(&mut self, header: &StepHeader) -> bool {
        let new_cycle = self.last_cycle.is_some_and(|c| header.cycle > c);
        self.last_cycle = Some(header.cycle);
        if !new_cycle {
            return false;
        }
        let by_cycles = self
            .every_cycles
            .is_some_and(|k| header.cycle.is_multiple_of(k));
        let by_time = self.every.is_some_and(|t| self.last_time.elapsed() >= t);
        by_cycles || by_time || stop_requested()
    }

    /// A checkpoint was written (or the run resumed from one) at `cycle`.
    pub fn written(&mut self, cycle: u64) {
        self.last_cycle = Some(cycle);
        self.last_time = Instant::now();
    }
}

/// What the run itself needs to resume besides the engine and the analysis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// The sums behind a rotating run's `rotation` block, so that a resumed run's mean
    /// covers every measured step (None without rotation).
    pub rotation: Option<analysis_node::rotation::RotationStats>,
    /// --dump-every of the run, and the bytes of dump.lammpstrj written at the checkpoint.
    pub dump_every: Option<u64>,
    pub dump_len: u64,
}

fn encode<T: Serialize>(v: &T) -> Vec<u8> {
    bincode::serde::encode_to_vec(v, bincode::config::standard()).expect("run state encodes")
}

/// Writes OUT/checkpoint.bin.
pub fn save(
    out: &Path,
    scene: &Scene,
    sim: &Simulation,
    analysis: &CycleAnalysis,
    run: &RunState,
) -> Result<()> {
    let h = sim.header();
    let c = Checkpoint::new(Stamp::now(KIND, scene, h.step, h.cycle))
        .with_section("engine", sim.checkpoint_bytes())
        .with_section("analysis", analysis.checkpoint_bytes())
        .with_section("run", encode(run));
    let path = out.join(FILE);
    c.write(&path)
        .with_context(|| format!("cannot write the checkpoint {}", path.display()))
}

/// The engine, the analysis and the run's own state from DIR/checkpoint.bin.
pub fn load(
    dir: &Path,
    scene: &Scene,
    options: SimOptions,
    dump_every: Option<u64>,
) -> Result<(Simulation, CycleAnalysis, RunState)> {
    let path = dir.join(FILE);
    if !path.exists() {
        bail!(
            "{} does not exist: --resume DIR needs the --out of a run started with \
             --checkpoint-every-cycles or --checkpoint-every-minutes that wrote a checkpoint",
            path.display()
        );
    }
    let c = Checkpoint::read(&path, KIND, scene)?;
    let section = |name: &str| {
        c.section(name).with_context(|| {
            format!(
                "{} has no {name} section; it is damaged, start the run again",
                path.display()
            )
        })
    };
    let sim = Simulation::resume(scene, options, section("engine")?)
        .with_context(|| format!("cannot resume from {}", path.display()))?;
    let analysis = CycleAnalysis::resume(scene, section("analysis")?)
        .with_context(|| format!("cannot resume from {}", path.display()))?;
    let (run, _): (RunState, usize) =
        bincode::serde::decode_from_slice(section("run")?, bincode::config::standard())
            .with_context(|| format!("{} has a damaged run section", path.display()))?;
    if run.dump_every != dump_every {
        let show = |d: Option<u64>| {
            d.map_or("no --dump-every".to_string(), |k| {
                format!("--dump-every {k}")
            })
        };
        bail!(
            "checkpoint {} was written by a run with {}, this one has {}; resume with the same flags",
            path.display(),
            show(run.dump_every),
            show(dump_every)
        );
    }
    Ok((sim, analysis, run))
}
