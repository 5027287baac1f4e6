//! The analysis node: subscribes to the simulation's states and feeds [`CycleAnalysis`].
//!
//! - It learns the scene from the scene service (history 1), so it can attach at any time.
//! - A change of `drive_revision` closes the epoch (its files are written) and starts a new
//!   one, which relaxes for `--relax-cycles` before measuring again.
//! - Gaps in the sequence numbers are lost samples: counted, reported, never hidden. With
//!   `--lossless` (what `control-cli launch` starts) the simulation waits for this node
//!   and nothing is lost, while other subscribers still never slow it.
//! - An epoch keeps measuring for as long as its drive holds; its files are written when
//!   its first `measure_cycles` are in (the result is ready) and again when it ends.
//! - When the publisher goes away (a clean end, or a death noticed through the node list
//!   and cleaned up here) it writes what it has; then it exits (`--once`) or waits for the
//!   next simulation on the same prefix.
//! - Each closed measured cycle is published as a [`CycleReport`] on the results service,
//!   with the epoch's running means and blocking error bars.
//!
//! - A scene with rotation (docs/model.md §9) publishes ω and θ on a service of their own;
//!   the node follows it too when an export asks for frames, matching each rotation
//!   sample to the states sample of the same sequence number, so the dump and VTK frames
//!   carry `omegaz`/`omega` and `theta`/`angle` as those of a headless run do.
//!
//! Samples are analysed in place in shared memory; nothing is copied per sample (but the
//! rotations of an export's frames).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use msgs::bus::iceoryx2;
use msgs::bus::{
    self, events, Bus, CycleReport, RotationSubscriber, StatesService, StatesSubscriber,
};
use msgs::{ParticleState, RotationState, Scene, StepHeader};
use serde::Serialize;

use crate::export::{ExportArgs, Exports};
use crate::outputs::{write_atomic, write_epoch_outputs, OutputOptions};
use crate::summary::finite_estimate;
use crate::{CycleAnalysis, Summary};

/// `analysis-node --out DIR [--once]`
#[derive(Debug, Clone, Parser)]
#[command(
    name = "analysis-node",
    version,
    about = "Subscribes to a simulation on the iceoryx2 bus and measures v1, v2, ⟨E⟩, fields and displacements"
)]
pub struct AnalysisArgs {
    /// Folder for summary.json, one sub-folder per epoch (CSV and figures).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Exit when the first simulation seen ends (or dies); otherwise wait for the next one.
    #[arg(long)]
    pub once: bool,
    /// Ask for every sample: the simulation waits for this node when its queue is full, so
    /// the results equal a headless `run` of the same scene; other subscribers still never
    /// slow the simulation. Without it a loaded machine may drop samples (counted).
    #[arg(long)]
    pub lossless: bool,
    /// Relaxation cycles of an epoch that starts at a drive change (default: the scene's
    /// run.relax_cycles).
    #[arg(long)]
    pub relax_cycles: Option<u64>,
    /// Give up if no simulation appears within this many seconds (default: wait forever).
    #[arg(long, value_name = "SECONDS", value_parser = seconds)]
    pub wait_for_sim: Option<f64>,
    /// Write one line per received sample (sequence, step, cycle, checksum of the particle
    /// bytes) to this file, to compare what two subscribers saw.
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
    /// iceoryx2 prefix of the run (default: $GRANULAR_IOX2_PREFIX, else `granular_`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// No figures (tables and summaries only).
    #[arg(long)]
    pub no_figures: bool,
    /// Replace results already in --out.
    #[arg(long)]
    pub force: bool,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
    /// LAMMPS dump, VTK time series and GIF of every sample received, in --out.
    #[command(flatten)]
    pub exports: ExportArgs,
    /// Write a checkpoint of the accumulators into DIR at every K-th drive cycle boundary
    /// (the sample that opens the cycle taken), as sim-node does at the same boundaries;
    /// DIR from --checkpoint-dir or --resume.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    pub checkpoint_every_cycles: Option<u64>,
    /// Folder of the checkpoints.
    #[arg(long, value_name = "DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue the first run seen from the newest checkpoint in DIR (or that of
    /// --resume-cycle): epochs, running means and sample counts carry on, and the
    /// simulation must resume from the checkpoint of the same cycle.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    #[arg(long, value_name = "C", requires = "resume")]
    pub resume_cycle: Option<u64>,
}

/// How the simulation's run ended, as far as this node could tell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PublisherEnd {
    /// The simulation ended its run and said so.
    Ended,
    /// The publisher disappeared without an end-of-run event (killed, crashed).
    Vanished,
    /// The publisher's node was found dead and cleaned up by this node.
    Dead,
    /// This node was stopped (signal) while the simulation still ran.
    StillRunning,
    /// No simulation appeared in time.
    NeverSeen,
}

/// What summary.json holds: the run as a whole and every epoch's numbers.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct RunSummary {
    pub scene_id: u64,
    pub scene_name: String,
    pub particle_count: u64,
    pub prefix: String,
    pub publisher: PublisherEnd,
    pub samples_received: u64,
    /// Sequence gaps over the whole run (every epoch and the relaxation included), and the
    /// samples sent after the last one received.
    pub samples_lost: u64,
    /// Samples the run sent before this node's first received one (it attached late), or
    /// all of them if it received none; `None` if it received none and the run went away
    /// before its count of samples sent could be read.
    pub samples_before_attach: Option<u64>,
    pub first_sequence: Option<u64>,
    pub last_sequence: Option<u64>,
    pub first_step: Option<u64>,
    pub last_step: Option<u64>,
    /// Wall time from the first to the last sample, s.
    pub receiving_seconds: f64,
    pub epochs: Vec<Summary>,
}

/// Parses `std::env::args` and runs; what `main` calls.
pub fn main_from_env() -> anyhow::Result<()> {
    run(AnalysisArgs::parse()).map(|_| ())
}

/// Idle time spent polling before sleeping on the wake event: cheap next to the simulation's
/// step at small N, and it keeps the subscriber's queue short.
const SPIN: Duration = Duration::from_micros(300);
/// Longest sleep on the wake event before looking at the bus again.
const SLEEP: Duration = Duration::from_millis(20);
/// How often an idle node checks whether the publisher is still there.
const LIVENESS_EVERY: Duration = Duration::from_millis(100);

/// Runs until the simulation ends (`--once`) or a signal; returns the last run's summary.
pub fn run(args: AnalysisArgs) -> anyhow::Result<RunSummary> {
    let checkpoint_dir = args.resume.clone().or_else(|| args.checkpoint_dir.clone());
    if args.checkpoint_every_cycles.is_some() && checkpoint_dir.is_none() {
        anyhow::bail!("--checkpoint-every-cycles needs --checkpoint-dir DIR (or --resume DIR) for the checkpoints");
    }
    if let (Some(dir), Some(_)) = (&checkpoint_dir, args.checkpoint_every_cycles) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the checkpoint folder {}", dir.display()))?;
    }
    let resuming = args.resume.is_some();
    if let (Some(dir), false) = (&checkpoint_dir, resuming) {
        msgs::checkpoint::remove_all(dir, crate::checkpoint::NODE_KIND);
    }
    if let Some(found) = existing_results(&args.out).filter(|_| !args.force && !resuming) {
        anyhow::bail!(
            "{} already holds results ({found}); choose another --out or pass --force to replace them",
            args.out.display()
        );
    }
    let prefix = bus::resolve_prefix(args.prefix.as_deref());
    let bus = Bus::new("analysis-node", &prefix)?;
    let scene_service = bus.scene()?;
    let scene_subscriber = scene_service
        .subscriber_builder()
        .create()
        .map_err(|e| bus.port_err(bus::names::SCENE, e))?;
    let run_end_service = bus.run_end()?;
    let run_end = run_end_service
        .subscriber_builder()
        .create()
        .map_err(|e| bus.port_err(bus::names::RUN_END, e))?;
    let wake = bus.wake()?;
    let listener = wake
        .listener_builder()
        .create()
        .map_err(|e| bus.port_err(bus::names::WAKE, e))?;
    let results = bus.results()?;
    let results_publisher = results
        .publisher_builder()
        .create()
        .map_err(|e| too_many(&bus, bus::names::RESULTS, e))?;
    let mut trace = match &args.trace {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p)
                .with_context(|| format!("cannot create the trace file {}", p.display()))?,
        )),
        None => None,
    };
    let started = Instant::now();
    let mut run_index = 0u32;
    loop {
        // Wait for a scene: a simulation (alive) published it, history 1 keeps it for us.
        let scene = loop {
            if let Some(sample) = scene_subscriber
                .receive()
                .map_err(|e| bus.port_err(bus::names::SCENE, e))?
            {
                match Scene::from_bytes(sample.payload()) {
                    Ok(s) => break Some(s),
                    Err(e) => {
                        eprintln!("analysis-node: ignoring a scene that does not decode: {e}")
                    }
                }
            }
            if bus.termination_requested() {
                break None;
            }
            if let Some(limit) = args.wait_for_sim {
                if run_index == 0 && started.elapsed().as_secs_f64() > limit {
                    anyhow::bail!(
                        "no simulation appeared on the iceoryx2 prefix `{prefix}` within {limit} s; \
                         start one (sim-node SCENE --prefix {prefix}) or check the prefix"
                    );
                }
            }
            let _ = listener.timed_wait(|_| {}, SLEEP);
        };
        let Some(scene) = scene else {
            let summary = RunSummary::empty(&prefix);
            return Ok(summary);
        };
        let out = if run_index == 0 {
            args.out.clone()
        } else {
            args.out.join(format!("run-{run_index}"))
        };
        let states = match bus.states(scene.particles.count as usize) {
            Ok(states) => states,
            // SIGINT/SIGTERM while the service was still being created or removed: stop as
            // if it had come while waiting for the scene.
            Err(e) if e.is_interrupted() => return Ok(RunSummary::empty(&prefix)),
            Err(e) => return Err(e.into()),
        };
        // Before the states subscriber: the simulation waits for that one, so once it sends,
        // the rotation publisher sees this subscriber too, and every states sample received
        // has its rotation sent first.
        let rotation = match bus::rotates(&scene) && args.exports.any() {
            true => {
                let service = bus.rotation(scene.particles.count as usize)?;
                let subscriber = bus
                    .rotation_subscriber(&service, args.lossless)
                    .map_err(|e| too_many(&bus, bus::names::ROTATION, e))?;
                Some(RotationFollower::new(service, subscriber))
            }
            false => None,
        };
        let subscriber = if args.lossless {
            bus.states_subscriber_lossless(&states)
        } else {
            bus.states_subscriber(&states)
        }
        .map_err(|e| too_many(&bus, bus::names::STATES, e))?;
        if !args.quiet {
            eprintln!(
                "analysis-node: attached to `{}` ({} particles, prefix `{prefix}`), writing to {}",
                scene.scene.name,
                scene.particles.count,
                out.display()
            );
        }
        // What is queued came after the last run's end was taken: a run so short that it
        // ended before we attached (its count tells what we missed).
        let mut early_end = None;
        while let Ok(Some(r)) = run_end.receive() {
            if r.scene_id == scene.id() {
                early_end = Some(r.samples_sent);
            }
        }
        let mut followed = FollowedRun::new(
            &scene,
            &prefix,
            &out,
            args.relax_cycles.unwrap_or(scene.run.relax_cycles),
        );
        followed.no_figures = args.no_figures;
        followed.rotation = rotation;
        followed.run_end_sent = early_end;
        if args.exports.any() {
            followed.exports = Some(Exports::new(&args.exports, &out, &scene)?);
        }
        if let (Some(dir), 0) = (&args.resume, run_index) {
            let (state, analysis) = crate::checkpoint::load_node(dir, args.resume_cycle, &scene)?;
            followed.analysis = analysis;
            followed.summary = serde_json::from_str(&state.summary)
                .context("the checkpoint's run summary does not decode")?;
            followed.summary.publisher = PublisherEnd::StillRunning;
            followed.revision = state.revision;
            followed.expected_sequence = state.expected_sequence;
            followed.written = state.written;
            if !args.quiet {
                eprintln!(
                    "analysis-node: resumed from {} (next sample {:?})",
                    dir.display(),
                    state.expected_sequence
                );
            }
        }
        followed.checkpoints = checkpoint_dir.clone().zip(args.checkpoint_every_cycles);
        let end = followed.follow(
            &bus,
            &states,
            &subscriber,
            &listener,
            &run_end,
            &results_publisher,
            trace.as_mut(),
        )?;
        followed.summary.publisher = end;
        // Samples dropped for us after the last one we received leave no sequence gap; the
        // simulation's count at its end reveals them.
        if end == PublisherEnd::Ended {
            followed.take_run_end(&run_end);
        }
        // The first sequence number received says how many were sent before; with nothing
        // received only the run's own count can tell (unknown if it went away first).
        let s = &mut followed.summary;
        match (s.first_sequence, s.last_sequence, followed.run_end_sent) {
            (Some(first), Some(last), sent) => {
                s.samples_before_attach = Some(first);
                if let Some(sent) = sent.filter(|_| end == PublisherEnd::Ended) {
                    s.samples_lost += sent.saturating_sub(last + 1);
                }
            }
            (_, _, sent) => s.samples_before_attach = sent,
        }
        followed.write_all()?;
        if let Some(x) = followed.exports.take() {
            x.finish()?;
        }
        if !args.quiet {
            followed.print();
        }
        if let Some(t) = trace.as_mut() {
            t.flush()?;
        }
        if args.once || end == PublisherEnd::StillRunning {
            return Ok(followed.summary);
        }
        run_index += 1;
    }
}

/// What in `out` shows an earlier run wrote there: summary.json, or an epoch or run folder
/// (a run killed before its first summary leaves only those).
fn existing_results(out: &Path) -> Option<String> {
    if out.join("summary.json").exists() {
        return Some("summary.json".into());
    }
    let entries = std::fs::read_dir(out).ok()?;
    entries
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .find(|n| n.starts_with("epoch-") || n.starts_with("run-"))
}

/// `--wait-for-sim`: 0 to 1e6 s (`inf` or `NaN` would wait forever unasked).
fn seconds(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if (0.0..=1e6).contains(&v) => Ok(v.max(0.0)),
        _ => Err(format!("`{text}` is not a number of seconds from 0 to 1e6")),
    }
}

/// A port refused because the service's limit is reached says which limit and what to do.
fn too_many(bus: &Bus, service: &str, e: impl std::fmt::Debug) -> anyhow::Error {
    let text = format!("{e:?}");
    if text.contains("ExceedsMaxSupported") {
        anyhow::anyhow!(
            "{}: {} nodes already follow the prefix `{}` (the limit of `{service}`); stop one \
             or give this run its own prefix",
            bus.port_err(service, &text),
            bus::MAX_STATE_SUBSCRIBERS,
            bus.prefix()
        )
    } else {
        bus.port_err(service, text).into()
    }
}

impl RunSummary {
    fn empty(prefix: &str) -> RunSummary {
        RunSummary {
            scene_id: 0,
            scene_name: String::new(),
            particle_count: 0,
            prefix: prefix.to_string(),
            publisher: PublisherEnd::NeverSeen,
            samples_received: 0,
            samples_lost: 0,
            samples_before_attach: None,
            first_sequence: None,
            last_sequence: None,
            first_step: None,
            last_step: None,
            receiving_seconds: 0.0,
            epochs: Vec::new(),
        }
    }
}

/// One simulation run as seen by this node.
struct FollowedRun {
    scene: Scene,
    analysis: CycleAnalysis,
    relax_cycles: u64,
    out: PathBuf,
    summary: RunSummary,
    revision: Option<u64>,
    expected_sequence: Option<u64>,
    first_sample_at: Option<Instant>,
    last_sample_at: Option<Instant>,
    /// Epoch numbers whose files have been written (finished epochs).
    written: Vec<u64>,
    no_figures: bool,
    /// Samples sent, from the run's end message (read as soon as it comes: it cannot be
    /// read once the simulation has exited).
    run_end_sent: Option<u64>,
    /// The exports asked for, fed every sample received.
    exports: Option<Exports>,
    /// Folder and cycles between checkpoints.
    checkpoints: Option<(PathBuf, u64)>,
    /// Cycle of the last sample taken.
    last_cycle: Option<u64>,
    /// The rotation service of a rotating scene, followed for the exports.
    rotation: Option<RotationFollower>,
}

/// The rotation samples of a rotating run, matched to the states samples by sequence number.
struct RotationFollower {
    _service: bus::RotationService,
    subscriber: RotationSubscriber,
    /// Sequence of the last rotation sample received, and whether `held` is its copy.
    last: Option<(u64, bool)>,
    held: Vec<RotationState>,
    /// Frames written without rotation because their rotation sample was lost.
    missing: u64,
}

impl RotationFollower {
    fn new(service: bus::RotationService, subscriber: RotationSubscriber) -> RotationFollower {
        RotationFollower {
            _service: service,
            subscriber,
            last: None,
            held: Vec::new(),
            missing: 0,
        }
    }

    /// Takes every rotation sample up to the states sample `header`'s (sent before it, so
    /// queued already) and returns that one's rotations if `needed` (copied, for a frame
    /// only), `None` if it was lost. Called for every states sample, so that the rotation
    /// queue empties as fast as the states queue.
    fn for_sample(
        &mut self,
        bus: &Bus,
        header: &StepHeader,
        needed: bool,
    ) -> anyhow::Result<Option<&[RotationState]>> {
        let sequence = header.sequence;
        loop {
            match self.last {
                Some((s, held)) if s == sequence => {
                    return Ok((needed && held).then_some(&self.held[..]));
                }
                // The rotation of `sequence` never came; a later one waits for its own.
                Some((s, _)) if s > sequence => return Ok(self.lost(needed)),
                _ => {}
            }
            let Some(sample) = self
                .subscriber
                .receive()
                .map_err(|e| bus.port_err(bus::names::ROTATION, e))?
            else {
                return Ok(self.lost(needed));
            };
            let h = sample.user_header();
            if h.sequence < sequence {
                self.last = Some((h.sequence, false));
                continue;
            }
            let keep = (needed || h.sequence > sequence)
                && h.scene_id == header.scene_id
                && sample.payload().len() as u64 == header.particle_count;
            if keep {
                self.held.clear();
                self.held.extend_from_slice(sample.payload());
            }
            self.last = Some((h.sequence, keep));
        }
    }

    fn lost(&mut self, needed: bool) -> Option<&[RotationState]> {
        if needed {
            if self.missing == 0 {
                eprintln!(
                    "analysis-node: a rotation sample was lost; its frame is written without ω and θ (follow with --lossless to get every one)"
                );
            }
            self.missing += 1;
        }
        None
    }
}

impl FollowedRun {
    fn new(scene: &Scene, prefix: &str, out: &Path, relax_cycles: u64) -> FollowedRun {
        let mut summary = RunSummary::empty(prefix);
        summary.scene_id = scene.id();
        summary.scene_name = scene.scene.name.clone();
        summary.particle_count = scene.particles.count;
        summary.publisher = PublisherEnd::StillRunning;
        FollowedRun {
            scene: scene.clone(),
            analysis: CycleAnalysis::from_scene(scene),
            relax_cycles,
            out: out.to_path_buf(),
            summary,
            revision: None,
            expected_sequence: None,
            first_sample_at: None,
            last_sample_at: None,
            written: Vec::new(),
            no_figures: false,
            run_end_sent: None,
            exports: None,
            checkpoints: None,
            last_cycle: None,
            rotation: None,
        }
    }

    /// Receives until the publisher is gone or a signal arrives.
    fn follow(
        &mut self,
        bus: &Bus,
        states: &StatesService,
        subscriber: &StatesSubscriber,
        listener: &iceoryx2::port::listener::Listener<bus::Ipc>,
        run_end: &iceoryx2::port::subscriber::Subscriber<bus::Ipc, bus::RunEnd, ()>,
        results: &iceoryx2::port::publisher::Publisher<bus::Ipc, CycleReport, ()>,
        mut trace: Option<&mut std::io::BufWriter<std::fs::File>>,
    ) -> anyhow::Result<PublisherEnd> {
        use iceoryx2::prelude::PortFactory;
        let mut idle_since: Option<Instant> = None;
        let mut last_liveness = Instant::now();
        let mut last_signal_check = Instant::now();
        let mut end_announced = self.run_end_sent.is_some();
        let mut saw_publisher = false;
        loop {
            let mut got = 0u64;
            while let Some(sample) = subscriber
                .receive()
                .map_err(|e| bus.port_err(bus::names::STATES, e))?
            {
                got += 1;
                self.take(bus, sample.user_header(), sample.payload(), results)?;
                if let Some(t) = trace.as_deref_mut() {
                    trace_line(t, sample.user_header(), sample.payload())?;
                }
                if got.checked_rem(256) == Some(0)
                    && last_signal_check.elapsed() > Duration::from_millis(5)
                {
                    break;
                }
            }
            if last_signal_check.elapsed() > Duration::from_millis(1) {
                last_signal_check = Instant::now();
                if bus.termination_requested() {
                    return Ok(PublisherEnd::StillRunning);
                }
            }
            if got > 0 {
                idle_since = None;
                continue;
            }
            let now = Instant::now();
            let idle = *idle_since.get_or_insert(now);
            if now - idle < SPIN {
                std::thread::yield_now();
                continue;
            }
            let mut dead = false;
            let _ = listener.timed_wait(
                |e| {
                    if e.id == events::END_OF_RUN || e.id == events::PUBLISHER_DROPPED {
                        end_announced = true;
                    }
                    if e.id == events::PUBLISHER_DEAD {
                        dead = true;
                    }
                },
                SLEEP,
            );
            if self.take_run_end(run_end) {
                end_announced = true;
            }
            if dead {
                // Whatever is still queued was sent before the death; take it, then stop.
                self.drain(bus, subscriber, results, trace.as_deref_mut())?;
                return Ok(PublisherEnd::Dead);
            }
            if last_liveness.elapsed() >= LIVENESS_EVERY || end_announced {
                last_liveness = Instant::now();
                let cleaned = bus.cleanup_dead_nodes();
                let publishers = states.dynamic_config().number_of_publishers();
                if publishers > 0 {
                    saw_publisher = true;
                    continue;
                }
                if !saw_publisher
                    && self.summary.samples_received == 0
                    && !end_announced
                    && cleaned == 0
                {
                    // The states service exists but the simulation has not opened its
                    // publisher yet (or is between runs): keep waiting.
                    continue;
                }
                if subscriber.has_samples().unwrap_or(false) {
                    continue;
                }
                self.drain(bus, subscriber, results, trace.as_deref_mut())?;
                return Ok(if end_announced {
                    PublisherEnd::Ended
                } else if cleaned > 0 {
                    PublisherEnd::Dead
                } else {
                    PublisherEnd::Vanished
                });
            }
        }
    }

    /// Reads the run's end message if it is there; whether it was.
    fn take_run_end(
        &mut self,
        run_end: &iceoryx2::port::subscriber::Subscriber<bus::Ipc, bus::RunEnd, ()>,
    ) -> bool {
        let mut found = false;
        while let Ok(Some(r)) = run_end.receive() {
            if r.scene_id == self.summary.scene_id {
                self.run_end_sent = Some(r.samples_sent);
                found = true;
            }
        }
        found
    }

    fn drain(
        &mut self,
        bus: &Bus,
        subscriber: &StatesSubscriber,
        results: &iceoryx2::port::publisher::Publisher<bus::Ipc, CycleReport, ()>,
        mut trace: Option<&mut std::io::BufWriter<std::fs::File>>,
    ) -> anyhow::Result<()> {
        while let Ok(Some(sample)) = subscriber.receive() {
            self.take(bus, sample.user_header(), sample.payload(), results)?;
            if let Some(t) = trace.as_deref_mut() {
                trace_line(t, sample.user_header(), sample.payload())?;
            }
        }
        Ok(())
    }

    /// One sample: sequence bookkeeping, epochs, the analysis, results.
    fn take(
        &mut self,
        bus: &Bus,
        header: &StepHeader,
        particles: &[ParticleState],
        results: &iceoryx2::port::publisher::Publisher<bus::Ipc, CycleReport, ()>,
    ) -> anyhow::Result<()> {
        let now = Instant::now();
        self.first_sample_at.get_or_insert(now);
        self.last_sample_at = Some(now);
        let s = &mut self.summary;
        s.samples_received += 1;
        if let Some(expected) = self.expected_sequence {
            if header.sequence > expected {
                s.samples_lost += header.sequence - expected;
            }
        }
        self.expected_sequence = Some(header.sequence + 1);
        s.first_sequence.get_or_insert(header.sequence);
        s.last_sequence = Some(header.sequence);
        s.first_step.get_or_insert(header.step);
        s.last_step = Some(header.step);
        if header.scene_id != self.summary.scene_id {
            // Another scene on the same prefix without the scene service telling us first:
            // its samples do not belong to this analysis.
            return Ok(());
        }
        match self.revision {
            Some(r) if r != header.drive_revision => {
                self.finish_epoch()?;
                self.analysis.start_epoch(self.relax_cycles);
            }
            _ => {}
        }
        self.revision = Some(header.drive_revision);
        let blocks_before = self.analysis.blocks().len();
        let was_ready = self.analysis.is_ready();
        let progress = self.analysis.push(header, particles);
        if let Some(x) = self.exports.as_mut() {
            let rotation = match self.rotation.as_mut() {
                Some(r) => r.for_sample(bus, header, x.needs_particles(header.step))?,
                None => None,
            };
            x.push(header, particles, rotation)?;
        }
        if self.analysis.blocks().len() > blocks_before {
            let _ = results.send_copy(self.report(header));
        }
        match progress {
            Ok(_) => {
                // The result is ready: write the epoch's files now, so that they exist while
                // the measurement goes on (they are written again when the epoch ends).
                if self.analysis.is_ready() && !was_ready {
                    let epoch = self.analysis.epoch();
                    if !self.written.contains(&epoch) {
                        self.write_epoch()?;
                        self.written.push(epoch);
                    }
                }
            }
            Err(e) => {
                eprintln!("analysis-node: {e}; starting a new epoch");
                self.finish_epoch()?;
                self.analysis.start_epoch(self.relax_cycles);
            }
        }
        self.checkpoint_at(header)
    }

    /// A checkpoint at the sample that opens every K-th cycle (sim-node saves at the same).
    fn checkpoint_at(&mut self, header: &StepHeader) -> anyhow::Result<()> {
        let opens = self.last_cycle.is_some_and(|c| header.cycle > c);
        self.last_cycle = Some(header.cycle);
        let Some((dir, every)) = &self.checkpoints else {
            return Ok(());
        };
        if !opens || !header.cycle.is_multiple_of(*every) {
            return Ok(());
        }
        let state = crate::checkpoint::NodeState {
            analysis: self.analysis.checkpoint_bytes(),
            summary: serde_json::to_string(&self.summary)?,
            revision: self.revision,
            expected_sequence: self.expected_sequence,
            written: self.written.clone(),
        };
        crate::checkpoint::save_node(dir, &self.scene, header, &state)
    }

    /// The report of the block just closed (by `header`'s sample): its values and the
    /// epoch's running means.
    fn report(&self, header: &StepHeader) -> CycleReport {
        use msgs::wire::report_valid as bit;
        let a = &self.analysis;
        let stats = a.stats();
        let block = a.blocks().last().copied();
        let (lost, relaxation_lost) = a.samples_lost();
        let mut r = CycleReport {
            source: std::process::id() as u64,
            epoch: a.epoch(),
            drive_revision: a.drive_revision(),
            cycle: block.map_or(0, |b| b.cycle),
            step: header.step,
            samples: block.map_or(0, |b| b.samples),
            samples_lost: lost,
            relaxation_samples_lost: relaxation_lost,
            cycles_measured: a.blocks().len() as u64,
            measure_cycles: a.config().measure_cycles,
            ready: u32::from(a.is_ready()),
            frequency: header.frequency,
            amplitude: header.amplitude,
            modulation: header.modulation,
            ..Default::default()
        };
        r.set(bit::V1, |r| &mut r.v1, block.and_then(|b| b.v1));
        r.set(bit::V2, |r| &mut r.v2, block.and_then(|b| b.v2));
        r.set(
            bit::ENERGY,
            |r| &mut r.energy,
            block.map(|b| b.kinetic_energy),
        );
        let d = finite_estimate(&stats.v1_minus_v2, 1.0);
        r.set(
            bit::V1_MINUS_V2_MEAN,
            |r| &mut r.v1_minus_v2_mean,
            d.map(|m| m.mean),
        );
        r.set(
            bit::V1_MINUS_V2_STDERR,
            |r| &mut r.v1_minus_v2_stderr,
            d.and_then(|m| m.stderr),
        );
        r.v1_minus_v2_block_cycles = d
            .filter(|m| m.stderr.is_some())
            .map_or(0, |m| m.block_len as u64);
        let v1 = finite_estimate(&stats.v1, 1.0);
        r.set(bit::V1_MEAN, |r| &mut r.v1_mean, v1.map(|m| m.mean));
        r.set(
            bit::V1_STDERR,
            |r| &mut r.v1_stderr,
            v1.and_then(|m| m.stderr),
        );
        let v2 = finite_estimate(&stats.v2, 1.0);
        r.set(bit::V2_MEAN, |r| &mut r.v2_mean, v2.map(|m| m.mean));
        r.set(
            bit::V2_STDERR,
            |r| &mut r.v2_stderr,
            v2.and_then(|m| m.stderr),
        );
        let e = finite_estimate(&stats.kinetic_energy, 1.0);
        r.set(bit::ENERGY_MEAN, |r| &mut r.energy_mean, e.map(|m| m.mean));
        r.set(
            bit::ENERGY_STDERR,
            |r| &mut r.energy_stderr,
            e.and_then(|m| m.stderr),
        );
        r
    }

    /// Writes the open epoch (if it measured anything) and keeps its summary.
    fn finish_epoch(&mut self) -> anyhow::Result<()> {
        let epoch = self.analysis.epoch();
        if !self.written.contains(&epoch) {
            self.write_epoch()?;
            self.written.push(epoch);
        }
        let summary = self.analysis.summary();
        if let Some(old) = self.summary.epochs.iter_mut().find(|e| e.epoch == epoch) {
            *old = summary;
        } else {
            self.summary.epochs.push(summary);
        }
        Ok(())
    }

    fn epoch_dir(&self, epoch: u64) -> PathBuf {
        self.out.join(format!("epoch-{epoch:02}"))
    }

    /// The epoch's files: summary.json, the CSV tables (as a headless run writes them) and
    /// the figures.
    fn write_epoch(&self) -> anyhow::Result<()> {
        let dir = self.epoch_dir(self.analysis.epoch());
        let options = OutputOptions {
            figures: !self.no_figures,
            ..OutputOptions::default()
        };
        write_epoch_outputs(&self.scene, &self.analysis, &dir, &options)?;
        Ok(())
    }

    /// Everything: the open epoch and summary.json of the run.
    fn write_all(&mut self) -> anyhow::Result<()> {
        let epoch = self.analysis.epoch();
        self.written.retain(|e| *e != epoch);
        self.finish_epoch()?;
        if let (Some(a), Some(b)) = (self.first_sample_at, self.last_sample_at) {
            self.summary.receiving_seconds = (b - a).as_secs_f64();
        }
        std::fs::create_dir_all(&self.out)
            .with_context(|| format!("cannot create {}", self.out.display()))?;
        let json = serde_json::to_string_pretty(&self.summary)?;
        write_atomic(&self.out.join("summary.json"), json.as_bytes())?;
        Ok(())
    }

    fn print(&self) {
        let s = &self.summary;
        println!(
            "analysis-node: `{}`: {} samples received, {} lost, {} sent before it attached, publisher {:?}",
            s.scene_name,
            s.samples_received,
            s.samples_lost,
            s.samples_before_attach
                .map_or("unknown".to_string(), |n| n.to_string()),
            s.publisher
        );
        for e in &s.epochs {
            println!("  {}", epoch_line(e));
        }
    }
}

/// `v1 ± e` with as many digits as the error asks for (three decimals without one).
pub fn with_error(v: Option<f64>, err: Option<f64>) -> String {
    match (v, err) {
        (Some(v), Some(e)) => format!("{v:.3} ± {e:.3}"),
        (Some(v), None) => format!("{v:.3}"),
        _ => "-".into(),
    }
}

/// v1 − v2 with its error and whether it is significant, e.g.
/// `5.210 ± 0.410 mm/s, significant (12.7σ)`.
pub fn difference_text(e: &Summary) -> String {
    let sig = e
        .v1_minus_v2_mm_s
        .and_then(|d| crate::stats::Significance::of(d, e.v1_minus_v2_stderr_mm_s));
    let mut text = format!(
        "{} mm/s",
        with_error(e.v1_minus_v2_mm_s, e.v1_minus_v2_stderr_mm_s)
    );
    if let Some(sig) = sig {
        text.push_str(&format!(", {sig}"));
    }
    text
}

/// One epoch on one line, v1 − v2 first.
pub fn epoch_line(e: &Summary) -> String {
    format!(
        "epoch {}: f = {} Hz, A0 = {:.3} d0, B = {}: {} cycles{}, v1 - v2 = {}, v1 = {} mm/s, v2 = {} mm/s, <E> = {}",
        e.epoch,
        e.frequency_hz,
        e.amplitude_d0,
        e.modulation,
        e.cycles_measured,
        if e.done { "" } else { " (not ready)" },
        difference_text(e),
        with_error(e.v1_mm_s, e.v1_stderr_mm_s),
        with_error(e.v2_mm_s, e.v2_stderr_mm_s),
        with_error(e.kinetic_energy_mean, e.kinetic_energy_stderr),
    )
}

/// `sequence step cycle checksum f φ A0 B`, floats printed so that they read back exactly.
fn trace_line(
    out: &mut impl Write,
    h: &StepHeader,
    particles: &[ParticleState],
) -> std::io::Result<()> {
    writeln!(
        out,
        "{} {} {} {:016x} {:?} {:?} {:?} {:?}",
        h.sequence,
        h.step,
        h.cycle,
        checksum(particles),
        h.frequency,
        h.phase,
        h.amplitude,
        h.modulation
    )
}

/// FNV-1a over the particle bytes: enough to tell two subscribers saw the same sample.
pub fn checksum(particles: &[ParticleState]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for p in particles {
        for v in [p.x, p.y, p.vx, p.vy, p.x_unwrapped, p.diameter] {
            h ^= v.to_bits();
            h = h.wrapping_mul(0x100000001b3);
        }
    }
    h
}
