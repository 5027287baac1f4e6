//! The simulation node: runs the engine and puts every step on the bus.
//!
//! Between steps it serves control requests (set f, A0, B; pause, resume, stop; status) and
//! answers each with the step at which the change takes effect, or why it was refused. It
//! writes each step's state straight into a loaned shared-memory sample (no copy through a
//! `Vec`), never publishes a non-finite state (the engine refuses to produce one), and ends
//! cleanly on SIGINT, SIGTERM or a stop request.
//!
//! Work that is not stepping (control, signals, waking subscribers) happens at most about
//! once a millisecond of wall time: at N = 200 a step costs microseconds, and an event
//! notification alone costs tens of them.

mod checkpoint;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Parser;
use msgs::bus::{self, events, Bus, StatesPublisher};
use msgs::control::{Command, ControlReply, ControlRequest, ReplyStatus, RunState};
use msgs::Scene;
use serde::Serialize;

use crate::engine::{DriveChange, DriveError, SimOptions, Simulation};

pub mod scene_json;

/// Where and how often the node writes checkpoints.
struct Checkpoints {
    dir: PathBuf,
    every: u64,
    scene: Scene,
}

/// `sim-node SCENE [--set k=v]... [--stride K] [--lossless]`
#[derive(Debug, Clone, Parser)]
#[command(
    name = "sim-node",
    version,
    about = "Runs a scene and publishes every step on the iceoryx2 bus"
)]
pub struct SimArgs {
    /// Scene file (TOML), e.g. scenes/fig1b.toml.
    pub scene: PathBuf,
    /// Override a scene key, e.g. --set plate.frequency_hz=60 (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
    /// Publish every K-th step only (1: every step).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub stride: u64,
    /// Pace the simulation by its slowest subscriber so that no sample is lost (recorders).
    #[arg(long)]
    pub lossless: bool,
    /// Drive cycles to run; default: the scene's relax_cycles + measure_cycles (plus the
    /// start of one more cycle, whose first sample closes the last measured one).
    #[arg(long, conflicts_with = "forever")]
    pub cycles: Option<u64>,
    /// Run until stopped (control-cli stop, SIGINT or SIGTERM).
    #[arg(long)]
    pub forever: bool,
    /// Run exactly this many steps (benchmarks), instead of counting cycles.
    #[arg(long, conflicts_with_all = ["forever", "cycles"])]
    pub steps: Option<u64>,
    /// Start paused; a resume request starts stepping.
    #[arg(long)]
    pub paused: bool,
    /// Before the first step, wait until this many subscribers are attached to the states
    /// (so that a launched analysis sees the run from its first step).
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub wait_for_subscribers: usize,
    /// iceoryx2 prefix of the run (default: $GRANULAR_IOX2_PREFIX, else `granular_`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Write the run's report (steps, samples, throughput) as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
    /// Threads over spatial strips (worth it from about 10⁴ particles; results for a given
    /// thread count are reproducible, but differ in the last bits from one thread).
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub threads: u64,
    /// Write a checkpoint into DIR (atomically) at every K-th drive cycle boundary, DIR from
    /// --checkpoint-dir or --resume.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    pub checkpoint_every_cycles: Option<u64>,
    /// Folder of the checkpoints.
    #[arg(long, value_name = "DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue from the newest checkpoint in DIR (same scene, --set overrides and build): the state,
    /// the drive as changed at run time, the step, cycle and sample counts carry on, and
    /// the samples from the step after the checkpoint are those of the run never killed.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// With --resume: the checkpoint of this cycle rather than the newest (launch picks the
    /// last cycle that the simulation and the analysis both saved).
    #[arg(long, value_name = "C", requires = "resume")]
    pub resume_cycle: Option<u64>,
}

/// What a run did, for scripts and the bus benchmark.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimReport {
    pub scene_id: u64,
    pub particle_count: usize,
    pub steps: u64,
    pub samples_sent: u64,
    pub stride: u64,
    pub lossless: bool,
    /// Wall time spent stepping and publishing (not paused, not starting up), s.
    pub stepping_seconds: f64,
    pub steps_per_second: f64,
    pub particle_steps_per_second: f64,
    pub control_requests: u64,
    /// Why the run ended: `cycles`, `stop-request`, `signal`.
    pub ended_by: String,
    /// [`Simulation::state_checksum`] of the last state: equal in two runs that computed the
    /// same trajectory bit for bit (a resumed one and one never killed).
    pub state_checksum: u64,
}

/// Parses `std::env::args` and runs; what `main` calls.
pub fn main_from_env() -> anyhow::Result<()> {
    run(SimArgs::parse()).map(|_| ())
}

/// The exit code of a failed run: 4 when the scene is past the stability bound (a refusal,
/// as `control-cli` reports one), 1 for anything else (2, bad usage, is clap's).
pub fn exit_code(e: &anyhow::Error) -> u8 {
    let unstable = e.chain().any(|c| {
        matches!(
            c.downcast_ref::<crate::engine::EngineError>(),
            Some(crate::engine::EngineError::Unstable { .. })
        )
    });
    if unstable {
        4
    } else {
        1
    }
}

/// Wall time between two rounds of housekeeping.
const HOUSEKEEPING_EVERY: Duration = Duration::from_millis(1);

/// Runs the scene on the bus until its cycles are done, a stop request or a signal.
pub fn run(args: SimArgs) -> anyhow::Result<SimReport> {
    let scene = Scene::load(&args.scene, &args.set)?;
    let options = SimOptions {
        threads: args.threads as usize,
        ..SimOptions::default()
    };
    let checkpoint_dir = args.resume.clone().or_else(|| args.checkpoint_dir.clone());
    if args.checkpoint_every_cycles.is_some() && checkpoint_dir.is_none() {
        bail!("--checkpoint-every-cycles needs --checkpoint-dir DIR (or --resume DIR) for the checkpoints");
    }
    if let (Some(dir), Some(_)) = (&checkpoint_dir, args.checkpoint_every_cycles) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the checkpoint folder {}", dir.display()))?;
    }
    let (mut sim, resumed) = match &args.resume {
        Some(dir) => {
            let (sim, node) = checkpoint::load(dir, args.resume_cycle, &scene, options)?;
            (sim, Some(node))
        }
        None => {
            if let Some(dir) = &checkpoint_dir {
                msgs::checkpoint::remove_all(dir, "sim-node");
            }
            (Simulation::with_options(&scene, options)?, None)
        }
    };
    for w in sim.warnings() {
        if !args.quiet {
            eprintln!("sim-node: warning: {w}");
        }
    }
    let prefix = bus::resolve_prefix(args.prefix.as_deref());
    let mut node = SimNode::open(&scene, &sim, &prefix, args.lossless)?;
    if let Some(r) = resumed {
        node.sequence = r.sequence;
        if !args.quiet {
            eprintln!(
                "sim-node: resumed at step {} (cycle {}), next sample {}",
                sim.steps(),
                sim.plate().cycle(),
                r.sequence
            );
        }
    }
    node.checkpoints = checkpoint_dir
        .zip(args.checkpoint_every_cycles)
        .map(|(dir, every)| Checkpoints {
            dir,
            every,
            scene: scene.clone(),
        });
    node.resumed = resumed;
    let target_cycles = if args.forever || args.steps.is_some() {
        None
    } else {
        Some(
            args.cycles
                .unwrap_or(scene.run.relax_cycles + scene.run.measure_cycles),
        )
    };
    if !args.quiet {
        eprintln!(
            "sim-node: {} particles, dt = {:.3e} s, prefix `{prefix}`, {}, publishing every {} step(s)",
            sim.particle_count(),
            sim.time_step(),
            if args.lossless { "lossless" } else { "waits only for subscribers that ask to be lossless" },
            args.stride
        );
    }
    let report = node.run_loop(&mut sim, &args, target_cycles)?;
    if !args.quiet {
        eprintln!(
            "sim-node: {} steps, {} samples, {:.0} steps/s ({:.3e} particle-steps/s), ended by {}",
            report.steps,
            report.samples_sent,
            report.steps_per_second,
            report.particle_steps_per_second,
            report.ended_by
        );
    }
    if let Some(path) = &args.report {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write the report to {}", path.display()))?;
    }
    Ok(report)
}

/// The simulation's ports on the bus.
struct SimNode {
    bus: Bus,
    publisher: StatesPublisher,
    /// A scene with rotation publishes each step's ω and θ on their own service, so that
    /// every subscriber of the states goes on reading them as before (docs/architecture.md).
    rotation: Option<(bus::RotationService, bus::RotationPublisher)>,
    server: iceoryx2::port::server::Server<bus::Ipc, ControlRequest, (), ControlReply, ()>,
    notifier: iceoryx2::port::notifier::Notifier<bus::Ipc>,
    // A late subscriber gets the scene from this publisher's history, delivered when the
    // publisher updates its connections (it sends only once, so `serve` does it).
    scene_publisher: iceoryx2::port::publisher::Publisher<bus::Ipc, [u8], ()>,
    /// The same scene as JSON (see [`scene_json`]), delivered to late subscribers the same way.
    scene_json_publisher: iceoryx2::port::publisher::Publisher<bus::Ipc, [u8], ()>,
    /// Publishes the run's sample count at its end (lagging subscribers count tail losses).
    run_end: iceoryx2::port::publisher::Publisher<bus::Ipc, bus::RunEnd, ()>,
    _services: (
        bus::StatesService,
        bus::ControlService,
        bus::WakeService,
        bus::SceneService,
        bus::RunEndService,
        bus::SceneService,
    ),
    d0: f64,
    scene_id: u64,
    sequence: u64,
    /// A signal arrived while sending.
    signalled: bool,
    checkpoints: Option<Checkpoints>,
    /// The counters of the checkpoint this run resumed from.
    resumed: Option<checkpoint::NodeState>,
}

use msgs::bus::iceoryx2;

impl SimNode {
    fn open(
        scene: &Scene,
        sim: &Simulation,
        prefix: &str,
        lossless: bool,
    ) -> anyhow::Result<SimNode> {
        let bus = Bus::new("sim-node", prefix)?;
        // A simulation that died left its ports behind; take them away before serving.
        bus.cleanup_dead_nodes();
        let n = sim.particle_count();
        let control = bus.control()?;
        let server = control.server_builder().create().map_err(|e| {
            let text = format!("{e:?}");
            if text.contains("ExceedsMaxSupportedServers") {
                anyhow::anyhow!(
                    "another simulation already runs on the iceoryx2 prefix `{prefix}`; stop it \
                     (control-cli stop) or give this run its own prefix (--prefix or {})",
                    bus::PREFIX_ENV
                )
            } else {
                anyhow::anyhow!(bus.port_err(msgs::bus::names::CONTROL, text))
            }
        })?;
        let states = bus.states(n)?;
        let publisher = bus.states_publisher(&states, n, lossless)?;
        let rotation = match sim.rotation_states() {
            Some(_) => {
                let service = bus.rotation(n)?;
                let publisher = bus.rotation_publisher(&service, n, lossless)?;
                Some((service, publisher))
            }
            None => None,
        };
        // The end-of-run count's publisher exists before the scene is published: a
        // subscriber that has seen the scene connects to it on its next receive, and only a
        // connection made while this process lives still delivers the count after it exits
        // (created after the scene, a subscriber stalled through the whole run missed it).
        let run_end_service = bus.run_end()?;
        let run_end = run_end_service
            .publisher_builder()
            .create()
            .map_err(|e| bus.port_err(msgs::bus::names::RUN_END, e))?;
        let scene_service = bus.scene()?;
        let bytes = scene.to_bytes();
        let scene_publisher = scene_service
            .publisher_builder()
            .initial_max_slice_len(bytes.len())
            .allocation_strategy(iceoryx2::prelude::AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| bus.port_err(msgs::bus::names::SCENE, e))?;
        let sample = scene_publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| bus.port_err(msgs::bus::names::SCENE, e))?;
        sample
            .write_from_slice(&bytes)
            .send()
            .map_err(|e| bus.port_err(msgs::bus::names::SCENE, e))?;
        let scene_json_service = bus.scene_json()?;
        let scene_json_publisher = publish_bytes(
            &bus,
            &scene_json_service,
            msgs::bus::names::SCENE_JSON,
            &scene_json::scene_json(scene),
        )?;
        let wake = bus.wake()?;
        let notifier = wake
            .notifier_builder()
            .default_event_id(events::SAMPLES)
            .create()
            .map_err(|e| bus.port_err(msgs::bus::names::WAKE, e))?;
        Ok(SimNode {
            run_end,
            publisher,
            rotation,
            server,
            notifier,
            scene_publisher,
            scene_json_publisher,
            _services: (
                states,
                control,
                wake,
                scene_service,
                run_end_service,
                scene_json_service,
            ),
            d0: scene.d0(),
            scene_id: scene.id(),
            sequence: 0,
            signalled: false,
            checkpoints: None,
            resumed: None,
            bus,
        })
    }

    /// Loans a sample, writes the state into it and sends it; with rotation, the rotation
    /// sample of the same header goes first.
    fn publish(&mut self, sim: &Simulation) -> anyhow::Result<()> {
        let n = sim.particle_count();
        if !self.publish_rotation(sim)? {
            return Ok(());
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(n)
            .map_err(|e| self.bus.port_err(bus::names::STATES, e))?;
        let mut header = sim.header();
        header.sequence = self.sequence;
        *sample.user_header_mut() = header;
        sim.write_states(sample.payload_mut());
        // SAFETY: `write_states` wrote all N slots (it asserts the length).
        let sample = unsafe { sample.assume_init() };
        if let Err(e) = sample.send() {
            // A lossless send waiting for a stalled subscriber is cut short by a signal: that
            // is the end of the run, not a failure (the sample was delivered to nobody).
            if self.bus.termination_requested() {
                self.signalled = true;
                return Ok(());
            }
            bail!(self.bus.port_err(bus::names::STATES, e));
        }
        // The lossless handler gave this sample up for a stalled subscriber because a signal
        // arrived: the run ends here and the sample is not counted as sent, so the count in
        // `RunEnd` stays exact for that subscriber (it received every sample before).
        if self.bus.termination_pending() {
            self.signalled = true;
            return Ok(());
        }
        self.sequence += 1;
        Ok(())
    }

    /// Sends the rotation sample of this step if the scene rotates; false if a signal cut
    /// the send short (the run ends, and the states sample is not sent either).
    fn publish_rotation(&mut self, sim: &Simulation) -> anyhow::Result<bool> {
        let Some((_, publisher)) = self.rotation.as_ref() else {
            return Ok(true);
        };
        let mut sample = publisher
            .loan_slice_uninit(sim.particle_count())
            .map_err(|e| self.bus.port_err(bus::names::ROTATION, e))?;
        let mut header = sim.header();
        header.sequence = self.sequence;
        *sample.user_header_mut() = header;
        let wrote = sim.write_rotation_states(sample.payload_mut());
        anyhow::ensure!(
            wrote,
            "a rotation service for a scene whose disks do not rotate"
        );
        // SAFETY: `write_rotation_states` returned true, so it wrote slot `id` of every
        // particle; the ids are a permutation of 0..N and the slice was loaned with N slots.
        let sample = unsafe { sample.assume_init() };
        if let Err(e) = sample.send() {
            if self.bus.termination_requested() {
                self.signalled = true;
                return Ok(false);
            }
            bail!(self.bus.port_err(bus::names::ROTATION, e));
        }
        if self.bus.termination_pending() {
            self.signalled = true;
            return Ok(false);
        }
        Ok(true)
    }

    fn reply_base(&self, sim: &Simulation, state: RunState) -> ControlReply {
        let h = sim.header();
        ControlReply {
            effective_step: h.step,
            step: h.step,
            state: state as u32,
            frequency: h.frequency,
            amplitude: h.amplitude,
            modulation: h.modulation,
            drive_revision: h.drive_revision,
            particle_count: h.particle_count,
            time: h.time,
            phase: h.phase,
            d0: self.d0,
            time_step: h.time_step,
            scene_id: self.scene_id,
            samples_sent: self.sequence,
            ..ControlReply::default()
        }
    }

    /// Answers every waiting request and hands the scene to new subscribers; returns the new
    /// run state.
    fn serve(
        &mut self,
        sim: &mut Simulation,
        mut state: RunState,
        served: &mut u64,
    ) -> anyhow::Result<RunState> {
        {
            use iceoryx2::port::update_connections::UpdateConnections;
            let _ = self.scene_publisher.update_connections();
            let _ = self.scene_json_publisher.update_connections();
        }
        loop {
            let request = match self.server.receive() {
                Ok(Some(r)) => r,
                Ok(None) => return Ok(state),
                Err(e) => bail!(self.bus.port_err(bus::names::CONTROL, e)),
            };
            *served += 1;
            let asked = *request.payload();
            let outcome: Result<Option<DriveChange>, String> = match Command::from_code(asked.command) {
                None => Err(format!(
                    "unknown command code {} (this simulation speaks granular.ControlRequest.v1: codes 1-7)",
                    asked.command
                )),
                Some(Command::Status) => Ok(None),
                Some(Command::SetFrequency) => steps_per_cycle_admitted(sim, asked.value)
                    .and_then(|()| sim.set_frequency(asked.value).map(Some).map_err(drive_reason)),
                Some(Command::SetAmplitude) => sim.set_amplitude(asked.value).map(Some).map_err(drive_reason),
                Some(Command::SetModulation) => sim.set_modulation(asked.value).map(Some).map_err(drive_reason),
                Some(Command::Pause) => {
                    if state == RunState::Running {
                        state = RunState::Paused;
                    }
                    Ok(None)
                }
                Some(Command::Resume) => {
                    if state == RunState::Paused {
                        state = RunState::Running;
                    }
                    Ok(None)
                }
                Some(Command::Stop) => {
                    state = RunState::Stopping;
                    Ok(None)
                }
            };
            let mut reply = self.reply_base(sim, state);
            reply.command = asked.command;
            match outcome {
                Ok(Some(change)) => reply.effective_step = change.effective_step,
                Ok(None) => {}
                Err(reason) => {
                    reply.status = if Command::from_code(asked.command).is_none() {
                        ReplyStatus::UnknownCommand as u32
                    } else {
                        ReplyStatus::Refused as u32
                    };
                    reply.set_reason(&reason);
                }
            }
            // A client that gave up waiting is not our failure.
            let _ = request.send_copy(reply);
        }
    }

    fn run_loop(
        mut self,
        sim: &mut Simulation,
        args: &SimArgs,
        target_cycles: Option<u64>,
    ) -> anyhow::Result<SimReport> {
        let mut state = if args.paused {
            RunState::Paused
        } else {
            RunState::Running
        };
        let mut served = 0u64;
        let mut stepping = Duration::ZERO;
        let mut steps_run = 0u64;
        let mut last_housekeeping = Instant::now();
        let mut unannounced = 0u64;
        // The run is counted in cycles from the initial state, which is the first sample (as
        // in a headless run, so that both feed the analysis the same samples).
        // A resumed run counts from where the run it continues started.
        let first_cycle = self.resumed.map_or(sim.plate().cycle(), |r| r.first_cycle);
        let mut last_cycle = sim.plate().cycle();
        let ended_by;
        {
            use iceoryx2::prelude::PortFactory;
            while self._services.0.dynamic_config().number_of_subscribers()
                < args.wait_for_subscribers
            {
                state = self.serve(sim, state, &mut served)?;
                let ended_by = if state == RunState::Stopping {
                    "stop-request"
                } else if self.bus.node().wait(Duration::from_millis(1)).is_err() {
                    "signal"
                } else {
                    continue;
                };
                let _ = self
                    .notifier
                    .notify_with_custom_event_id(events::END_OF_RUN);
                return Ok(self.report(sim, args, Duration::ZERO, 0, served, ended_by));
            }
        }
        // A resumed run published its checkpoint's sample before it was killed.
        if self.resumed.is_none() && sim.steps().checked_rem(args.stride) == Some(0) {
            self.publish(sim)?;
            unannounced += 1;
        }
        'run: loop {
            // Paused: only serve and watch for signals.
            while state == RunState::Paused {
                state = self.serve(sim, state, &mut served)?;
                if self.bus.node().wait(Duration::from_millis(1)).is_err() {
                    ended_by = "signal";
                    break 'run;
                }
            }
            if state == RunState::Stopping {
                ended_by = "stop-request";
                break;
            }
            let started = Instant::now();
            // Step until the next housekeeping round.
            loop {
                if let Err(e) = sim.step() {
                    let _ = self
                        .notifier
                        .notify_with_custom_event_id(events::END_OF_RUN);
                    return Err(e.into());
                }
                steps_run += 1;
                if sim.steps().checked_rem(args.stride) == Some(0) {
                    self.publish(sim)?;
                    unannounced += 1;
                    if self.signalled {
                        stepping += started.elapsed();
                        ended_by = "signal";
                        break 'run;
                    }
                }
                let cycle = sim.plate().cycle();
                if cycle > last_cycle {
                    last_cycle = cycle;
                    if let Some(c) = self
                        .checkpoints
                        .as_ref()
                        .filter(|c| cycle.is_multiple_of(c.every))
                    {
                        let node = checkpoint::NodeState {
                            sequence: self.sequence,
                            first_cycle,
                        };
                        if let Err(e) = checkpoint::save(&c.dir, &c.scene, sim, node) {
                            let _ = self
                                .notifier
                                .notify_with_custom_event_id(events::END_OF_RUN);
                            return Err(e);
                        }
                    }
                }
                let first = first_cycle;
                if let Some(c) = target_cycles {
                    if cycle >= first + c {
                        stepping += started.elapsed();
                        ended_by = "cycles";
                        break 'run;
                    }
                }
                if args.steps.is_some_and(|n| steps_run >= n) {
                    stepping += started.elapsed();
                    ended_by = "steps";
                    break 'run;
                }
                if last_housekeeping.elapsed() >= HOUSEKEEPING_EVERY {
                    break;
                }
            }
            stepping += started.elapsed();
            last_housekeeping = Instant::now();
            if unannounced > 0 {
                let _ = self.notifier.notify();
                unannounced = 0;
            }
            state = self.serve(sim, state, &mut served)?;
            self.bus.cleanup_if_a_receiver_died();
            if self.bus.termination_requested() {
                ended_by = "signal";
                break;
            }
        }
        // Answer whoever asked in the last millisecond, then say the run is over (the sample
        // count first, so that it is there when a subscriber sees the event).
        let _ = self.serve(sim, RunState::Stopping, &mut served);
        let _ = self.run_end.send_copy(bus::RunEnd {
            scene_id: self.scene_id,
            samples_sent: self.sequence,
        });
        let _ = self
            .notifier
            .notify_with_custom_event_id(events::END_OF_RUN);
        Ok(self.report(sim, args, stepping, steps_run, served, ended_by))
    }

    fn report(
        &self,
        sim: &Simulation,
        args: &SimArgs,
        stepping: Duration,
        steps_run: u64,
        served: u64,
        ended_by: &str,
    ) -> SimReport {
        let seconds = stepping.as_secs_f64().max(1e-9);
        SimReport {
            scene_id: self.scene_id,
            particle_count: sim.particle_count(),
            steps: sim.steps(),
            samples_sent: self.sequence,
            stride: args.stride,
            lossless: args.lossless,
            stepping_seconds: stepping.as_secs_f64(),
            steps_per_second: steps_run as f64 / seconds,
            particle_steps_per_second: steps_run as f64 * sim.particle_count() as f64 / seconds,
            control_requests: served,
            ended_by: ended_by.to_string(),
            state_checksum: sim.state_checksum(),
        }
    }
}

/// A publisher on a byte-slice service (history 1) that has sent `bytes` once (the scene,
/// bincode or JSON, for subscribers that attach late; a replay publishes them the same way).
pub fn publish_bytes(
    bus: &Bus,
    service: &bus::SceneService,
    name: &str,
    bytes: &[u8],
) -> anyhow::Result<iceoryx2::port::publisher::Publisher<bus::Ipc, [u8], ()>> {
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(bytes.len())
        .allocation_strategy(iceoryx2::prelude::AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| bus.port_err(name, e))?;
    let sample = publisher
        .loan_slice_uninit(bytes.len())
        .map_err(|e| bus.port_err(name, e))?;
    sample
        .write_from_slice(bytes)
        .send()
        .map_err(|e| bus.port_err(name, e))?;
    Ok(publisher)
}

/// A frequency change keeps the run's dt, so it must leave as many steps per cycle as a
/// scene may have (`msgs::scene::STEPS_PER_CYCLE`): at f = 30 kHz a scene stepped 2000 times
/// per 50 Hz cycle gets 3.3 steps per cycle and the plate's sine is no longer followed. The
/// range and the contact stability bound (γ_s may follow f) are the engine's checks, after.
fn steps_per_cycle_admitted(sim: &Simulation, hz: f64) -> Result<(), String> {
    let dt = sim.time_step();
    let range = msgs::scene::STEPS_PER_CYCLE;
    if !(hz.is_finite() && hz > 0.0 && dt > 0.0) {
        // Out of range: the engine says so in its words.
        return Ok(());
    }
    let steps = 1.0 / (hz * dt);
    let (lo, hi) = (*range.start() as f64, *range.end() as f64);
    if steps >= lo * (1.0 - 1e-9) && steps <= hi * (1.0 + 1e-9) {
        return Ok(());
    }
    Err(format!(
        "f = {hz} would break the step's stability bound: at the run's dt = {dt:.3e} s it gives \
         {steps:.3} steps per cycle, and a scene needs {lo}-{hi} (run.steps_per_cycle); this run \
         admits f from {:.6} Hz to {:.6} Hz; for more, restart with more run.steps_per_cycle",
        1.0 / (hi * dt),
        1.0 / (lo * dt)
    ))
}

fn drive_reason(e: DriveError) -> String {
    e.to_string()
}
