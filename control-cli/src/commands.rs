//! The bus subcommands: `launch`, `param get|set|list`, `node list`, `topic list`, `status`,
//! `pause`, `resume`, `stop`, `clean`.
//!
//! Exit codes a script can rely on:
//!
//! | code | meaning |
//! |---|---|
//! | 0 | done (a set was accepted; a launched run ended normally) |
//! | 1 | an error (message on stderr) |
//! | 2 | bad usage (clap) |
//! | 3 | no simulation is running on the prefix |
//! | 4 | refused: out of range (checked before sending) or by the simulation (stability) |
//! | 5 | the simulation did not answer in time |
//! | 130 | `launch` was interrupted (Ctrl-C / SIGTERM / SIGHUP) and stopped its children cleanly |
//! | 141 | stdout was closed (`\| head -1`): the command ended quietly |

use std::time::{Duration, Instant};

use clap::Subcommand;
use msgs::bus::{self, Bus, ControlService};
use msgs::control::{Command, ControlReply, ControlRequest, Param, ReplyStatus, RunState};

use crate::launch::{self, LaunchArgs};

pub use crate::error::{
    EXIT_BROKEN_PIPE, EXIT_ERROR, EXIT_INTERRUPTED, EXIT_NO_SIMULATION, EXIT_REFUSED, EXIT_TIMEOUT,
};
pub use crate::options::{BusOptions, Format, PrefixOption, ReaderOptions, SteerOptions};
use crate::topic::mm_with_error;

impl BusCommand {
    fn options_mut(&mut self) -> Option<&mut BusOptions> {
        match self {
            BusCommand::Launch(_) => None,
            BusCommand::Param { bus, .. }
            | BusCommand::Node { bus, .. }
            | BusCommand::Topic { bus, .. }
            | BusCommand::Status { bus }
            | BusCommand::Pause { bus }
            | BusCommand::Resume { bus }
            | BusCommand::Stop { bus }
            | BusCommand::Results { bus, .. } => Some(bus),
            BusCommand::Clean { .. } => None,
        }
    }
}

#[derive(Debug, Subcommand)]
pub enum BusCommand {
    /// Start sim-node and analysis-node for a scene, wait, print the results.
    Launch(LaunchArgs),
    /// Read or change the drive: f (Hz), A0 (d0), B.
    Param {
        #[command(subcommand)]
        action: ParamAction,
        #[command(flatten)]
        bus: BusOptions,
    },
    /// Nodes on the bus.
    Node {
        #[command(subcommand)]
        action: ListAction,
        #[command(flatten)]
        bus: BusOptions,
    },
    /// Services on the bus: list, echo, hz, info.
    Topic {
        #[command(subcommand)]
        action: crate::topic::TopicAction,
        #[command(flatten)]
        bus: BusOptions,
    },
    /// The running simulation's step, time, drive and state.
    Status {
        #[command(flatten)]
        bus: BusOptions,
    },
    /// Pause stepping (the simulation keeps serving requests).
    Pause {
        #[command(flatten)]
        bus: BusOptions,
    },
    /// Resume stepping.
    Resume {
        #[command(flatten)]
        bus: BusOptions,
    },
    /// End the run cleanly (the analysis writes its results).
    Stop {
        #[command(flatten)]
        bus: BusOptions,
    },
    /// Remove the shared-memory files of a prefix no process uses any more.
    Clean {
        #[command(flatten)]
        bus: PrefixOption,
    },
    /// Print the analysis nodes' running results, one line per measured cycle: v1 − v2 with
    /// its error and significance, v1, v2, ⟨E⟩ (the means so far of the epoch, with
    /// blocking error bars); `cycles` shows measured/needed, `*` until the result is ready.
    /// Reports of an earlier drive than the simulation's are skipped.
    Results {
        /// Exit after this many reports (default: until Ctrl-C).
        #[arg(long, value_name = "N")]
        count: Option<usize>,
        #[command(flatten)]
        bus: BusOptions,
    },
}

#[derive(Debug, Subcommand)]
pub enum ParamAction {
    /// Print f, A0 and B with their ranges.
    List,
    /// Print one parameter.
    Get {
        /// f (drive frequency, Hz), A0 (amplitude, in d0) or B (modulation of the amplitude
        /// along the plate, dimensionless).
        #[arg(value_name = "NAME")]
        name: String,
    },
    /// Change one parameter; prints the step at which it takes effect.
    Set {
        /// f (drive frequency, Hz; continues from the current phase), A0 (amplitude, in d0)
        /// or B (modulation, dimensionless; A0 and B take effect at the next zero of sin φ).
        #[arg(value_name = "NAME")]
        name: String,
        /// The new value, in the unit of NAME (Hz for f, d0 for A0).
        #[arg(allow_negative_numbers = true, value_name = "VALUE")]
        value: f64,
    },
}

#[derive(Debug, Subcommand)]
pub enum ListAction {
    List,
}

pub use crate::error::CliError;

/// Runs a bus subcommand; returns the exit code (`main` prints the error and exits).
pub fn run(mut command: BusCommand) -> Result<i32, CliError> {
    if let Some(options) = command.options_mut() {
        options.normalize();
    }
    dispatch(command)
}

fn dispatch(command: BusCommand) -> Result<i32, CliError> {
    match command {
        BusCommand::Launch(args) => launch::launch(args),
        BusCommand::Param { action, bus } => param(action, &bus).map(|_| 0),
        BusCommand::Node { bus, .. } => node_list(&bus).map(|_| 0),
        BusCommand::Topic { action, bus } => match action {
            crate::topic::TopicAction::List => topic_list(&bus).map(|_| 0),
            other => crate::topic::run(other, &bus),
        },
        BusCommand::Status { bus } => {
            let client = SimClient::connect(&bus)?;
            let reply = client.request(Command::Status, 0.0)?;
            print_status(&reply, bus.json);
            Ok(0)
        }
        BusCommand::Pause { bus } => simple(&bus, Command::Pause),
        BusCommand::Resume { bus } => simple(&bus, Command::Resume),
        BusCommand::Stop { bus } => simple(&bus, Command::Stop),
        BusCommand::Results { count, bus } => results(count, &bus).map(|_| 0),
        BusCommand::Clean { bus } => {
            let prefix = bus::resolve_prefix(bus.prefix.as_deref());
            // What dead nodes left is safe to take even beside live ones.
            let dead = bus::remove_dead_nodes(&prefix)?;
            let alive = bus::list_nodes(&prefix)?
                .into_iter()
                .filter(|n| n.state == "alive")
                .count();
            if alive > 0 {
                return Err(CliError::new(
                    EXIT_ERROR,
                    format!("{alive} node(s) still alive on prefix `{prefix}`; removed what {dead} dead node(s) left, \
                             the live run's files stay; stop it first (control-cli stop, control-cli node list)"),
                ));
            }
            let removed = bus::remove_prefix_files(&prefix)
                .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?;
            println!("removed {removed} file(s) of prefix `{prefix}`");
            Ok(0)
        }
    }
}

fn simple(options: &BusOptions, command: Command) -> Result<i32, CliError> {
    let client = SimClient::connect(options)?;
    let reply = client.request(command, 0.0)?;
    if options.json {
        print_status(&reply, true);
    } else {
        println!(
            "{}: done at step {} (now {})",
            command.name(),
            reply.effective_step,
            state_name(&reply)
        );
    }
    Ok(0)
}

/// A connection to the running simulation's control service.
pub struct SimClient {
    // Declared first so that the ports are dropped before the node.
    client: iceoryx2::port::client::Client<bus::Ipc, ControlRequest, (), ControlReply, ()>,
    _service: ControlService,
    bus: Bus,
    prefix: String,
    timeout: Duration,
}

use msgs::bus::iceoryx2;

impl SimClient {
    /// Fails with exit code 3 when no simulation serves on the prefix.
    pub fn connect(options: &BusOptions) -> Result<SimClient, CliError> {
        use iceoryx2::prelude::PortFactory;
        let prefix = bus::resolve_prefix(options.prefix.as_deref());
        let bus = Bus::new("control-cli", &prefix)?;
        let no_sim = || {
            CliError::new(
                EXIT_NO_SIMULATION,
                format!(
                    "no simulation is running on the iceoryx2 prefix `{prefix}` (start one with \
                     `control-cli launch SCENE` or `sim-node SCENE`, or pass its --prefix / set {})",
                    bus::PREFIX_ENV
                ),
            )
        };
        // A simulation that died still looks like a server until someone cleans up.
        bus.cleanup_dead_nodes();
        let service = bus.control_if_running()?.ok_or_else(no_sim)?;
        if service.dynamic_config().number_of_servers() == 0 {
            return Err(no_sim());
        }
        let client = service.client_builder().create().map_err(|e| {
            CliError::new(EXIT_ERROR, bus.port_err(bus::names::CONTROL, e).to_string())
        })?;
        Ok(SimClient {
            client,
            _service: service,
            bus,
            prefix,
            timeout: crate::args::duration(options.timeout),
        })
    }

    /// Sends one request and waits for its reply.
    pub fn request(&self, command: Command, value: f64) -> Result<ControlReply, CliError> {
        let pending = self
            .client
            .send_copy(ControlRequest::new(command, value))
            .map_err(|e| {
                CliError::new(
                    EXIT_ERROR,
                    format!("cannot send `{}`: {e:?}", command.name()),
                )
            })?;
        let started = Instant::now();
        loop {
            match pending.receive() {
                Ok(Some(reply)) => return Ok(*reply.payload()),
                Ok(None) => {}
                Err(e) => {
                    return Err(CliError::new(
                        EXIT_ERROR,
                        format!("cannot receive the reply: {e:?}"),
                    ))
                }
            }
            if started.elapsed() > self.timeout {
                let gone = pending.number_of_server_connections() == 0;
                return Err(if gone {
                    CliError::new(
                        EXIT_NO_SIMULATION,
                        format!("the simulation on prefix `{}` went away", self.prefix),
                    )
                } else {
                    CliError::new(
                        EXIT_TIMEOUT,
                        format!(
                            "the simulation on prefix `{}` did not answer `{}` within {:.1} s (raise --timeout; \
                             a lossless run paced by a stalled subscriber answers late)",
                            self.prefix,
                            command.name(),
                            self.timeout.as_secs_f64()
                        ),
                    )
                });
            }
            if self.bus.node().wait(Duration::from_micros(500)).is_err() {
                return Err(CliError::new(EXIT_INTERRUPTED, "interrupted"));
            }
        }
    }
}

fn state_name(reply: &ControlReply) -> &'static str {
    match reply.run_state() {
        Some(RunState::Running) => "running",
        Some(RunState::Paused) => "paused",
        Some(RunState::Stopping) => "stopping",
        None => "unknown",
    }
}

fn reply_json(reply: &ControlReply) -> serde_json::Value {
    serde_json::json!({
        "status": match reply.status() {
            Some(ReplyStatus::Accepted) => "accepted",
            Some(ReplyStatus::Refused) => "refused",
            Some(ReplyStatus::UnknownCommand) => "unknown-command",
            None => "invalid",
        },
        "reason": reply.reason(),
        "state": state_name(reply),
        "effective_step": reply.effective_step,
        "step": reply.step,
        "time_s": reply.time,
        "phase_rad": reply.phase,
        "frequency_hz": reply.frequency,
        "amplitude_m": reply.amplitude,
        "amplitude_d0": reply.amplitude / reply.d0,
        "modulation": reply.modulation,
        "drive_revision": reply.drive_revision,
        "particle_count": reply.particle_count,
        "time_step_s": reply.time_step,
        "scene_id": reply.scene_id,
        "samples_sent": reply.samples_sent,
    })
}

fn print_status(reply: &ControlReply, json: bool) {
    if json {
        println!("{}", reply_json(reply));
        return;
    }
    println!("state          {}", state_name(reply));
    println!("step           {}", reply.step);
    println!("time           {:.6} s", reply.time);
    println!(
        "cycle          {}",
        (reply.phase / std::f64::consts::TAU).floor()
    );
    println!("f              {} Hz", reply.frequency);
    println!(
        "A0             {} d0 ({:.4e} m)",
        reply.amplitude / reply.d0,
        reply.amplitude
    );
    println!("B              {}", reply.modulation);
    println!("drive revision {}", reply.drive_revision);
    println!("particles      {}", reply.particle_count);
    println!("dt             {:.3e} s", reply.time_step);
    println!("samples sent   {}", reply.samples_sent);
}

fn parse_param(name: &str) -> Result<Param, CliError> {
    Param::parse(name).ok_or_else(|| {
        CliError::new(
            EXIT_ERROR,
            format!("unknown parameter `{name}`; the parameters are f (Hz), A0 (d0) and B"),
        )
    })
}

fn param(action: ParamAction, options: &BusOptions) -> Result<(), CliError> {
    match action {
        ParamAction::List => {
            let client = SimClient::connect(options)?;
            let reply = client.request(Command::Status, 0.0)?;
            if options.json {
                let list: Vec<_> = Param::ALL
                    .iter()
                    .map(|p| serde_json::json!({"name": p.symbol(), "value": p.read(&reply), "unit": p.unit(), "range": p.range().2}))
                    .collect();
                println!("{}", serde_json::Value::Array(list));
            } else {
                for p in Param::ALL {
                    println!(
                        "{:<3} = {:<12} {:<3} allowed {}",
                        p.symbol(),
                        p.read(&reply),
                        p.unit(),
                        p.range().2
                    );
                }
            }
            Ok(())
        }
        ParamAction::Get { name } => {
            let p = parse_param(&name)?;
            let client = SimClient::connect(options)?;
            let reply = client.request(Command::Status, 0.0)?;
            if options.json {
                println!(
                    "{}",
                    serde_json::json!({"name": p.symbol(), "value": p.read(&reply), "unit": p.unit()})
                );
            } else {
                println!("{}", p.read(&reply));
            }
            Ok(())
        }
        ParamAction::Set { name, value } => {
            let p = parse_param(&name)?;
            p.check(value)
                .map_err(|m| CliError::new(EXIT_REFUSED, format!("{m}; nothing was sent")))?;
            let client = SimClient::connect(options)?;
            let d0 = if p == Param::Amplitude {
                client.request(Command::Status, 0.0)?.d0
            } else {
                1.0
            };
            let reply = client.request(p.command(), p.to_si(value, d0))?;
            if options.json {
                println!("{}", reply_json(&reply));
            }
            if reply.accepted() {
                if !options.json {
                    println!(
                        "{} = {value} {}: accepted, effective at step {} (now step {})",
                        p.symbol(),
                        p.unit(),
                        reply.effective_step,
                        reply.step
                    );
                }
                Ok(())
            } else {
                Err(CliError::new(
                    EXIT_REFUSED,
                    format!("{} = {value} refused: {}", p.symbol(), reply.reason()),
                ))
            }
        }
    }
}

fn node_list(options: &BusOptions) -> Result<(), CliError> {
    let prefix = bus::resolve_prefix(options.prefix.as_deref());
    // Nodes of processes that exited or were killed are of no use to anyone: remove them, so
    // that the list shows what runs.
    let removed = bus::remove_dead_nodes(&prefix)?;
    if removed > 0 && !options.json {
        eprintln!("removed {removed} dead node(s) of exited processes");
    }
    let nodes = bus::list_nodes(&prefix)?;
    if options.json {
        let list: Vec<_> = nodes
            .iter()
            .map(|n| serde_json::json!({"name": n.name, "pid": n.pid, "state": n.state, "executable": n.executable}))
            .collect();
        println!("{}", serde_json::Value::Array(list));
        return Ok(());
    }
    if nodes.is_empty() {
        println!("no nodes on prefix `{prefix}`");
    }
    for n in nodes {
        println!(
            "{:<16} pid {:<8} {:<6} {}",
            n.name, n.pid, n.state, n.executable
        );
    }
    Ok(())
}

fn topic_list(options: &BusOptions) -> Result<(), CliError> {
    let prefix = bus::resolve_prefix(options.prefix.as_deref());
    let services = bus::list_services(&prefix)?;
    if options.json {
        let list: Vec<_> = services
            .iter()
            .map(|s| serde_json::json!({"name": s.name, "pattern": s.pattern, "types": s.types, "nodes": s.ports}))
            .collect();
        println!("{}", serde_json::Value::Array(list));
        return Ok(());
    }
    if services.is_empty() {
        println!("no services on prefix `{prefix}`");
    }
    for s in services {
        println!(
            "{:<22} {:<17} {:<64} [{}]",
            s.name, s.pattern, s.types, s.ports
        );
    }
    Ok(())
}

/// One report as `results --json` prints it: mm/s, absent values as null.
fn results_json(r: &bus::CycleReport) -> serde_json::Value {
    let mm = |v: Option<f64>| v.map(|v| v * 1e3);
    let sig = r
        .v1_minus_v2_mean()
        .and_then(|d| analysis_node::stats::Significance::of(d, r.v1_minus_v2_stderr()))
        .filter(|s| s.sigmas.is_finite());
    serde_json::json!({
        "source": r.source, "epoch": r.epoch, "drive_revision": r.drive_revision,
        "cycle": r.cycle, "step": r.step, "samples": r.samples,
        "samples_lost": r.samples_lost, "relaxation_samples_lost": r.relaxation_samples_lost,
        "cycles_measured": r.cycles_measured, "measure_cycles": r.measure_cycles,
        "ready": r.ready != 0,
        "frequency_hz": r.frequency, "amplitude_m": r.amplitude, "modulation": r.modulation,
        "v1_minus_v2_mm_s": mm(r.v1_minus_v2_mean()),
        "v1_minus_v2_stderr_mm_s": mm(r.v1_minus_v2_stderr()),
        "v1_minus_v2_block_cycles": r.v1_minus_v2_block_cycles,
        "v1_minus_v2_sigmas": sig.map(|s| s.sigmas),
        "v1_minus_v2_significant": sig.map(|s| s.significant),
        "v1_mean_mm_s": mm(r.v1_mean()), "v1_stderr_mm_s": mm(r.v1_stderr()),
        "v2_mean_mm_s": mm(r.v2_mean()), "v2_stderr_mm_s": mm(r.v2_stderr()),
        "kinetic_energy_mean": r.energy_mean(), "kinetic_energy_stderr": r.energy_stderr(),
        // This cycle's own values.
        "v1_mm_s": mm(r.v1()), "v2_mm_s": mm(r.v2()), "kinetic_energy": r.energy_value(),
    })
}

/// The drive revision in force, if a simulation answers on the prefix: reports of an
/// earlier drive (the results service keeps a short history for late subscribers) are
/// then not printed as if they were current.
fn current_drive_revision(options: &BusOptions) -> Option<u64> {
    let client = SimClient::connect(options).ok()?;
    client
        .request(Command::Status, 0.0)
        .ok()
        .map(|r| r.drive_revision)
}

fn results(count: Option<usize>, options: &BusOptions) -> Result<(), CliError> {
    let prefix = bus::resolve_prefix(options.prefix.as_deref());
    let bus = Bus::new("control-cli", &prefix)?;
    let service = match bus.results() {
        Ok(service) => service,
        // SIGINT/SIGTERM while iceoryx2 waited in the open: a stop, as in the loop below.
        Err(e) if e.is_interrupted() => return Ok(()),
        Err(e) => return Err(e.into()),
    };
    let subscriber = service
        .subscriber_builder()
        .create()
        .map_err(|e| CliError::new(EXIT_ERROR, bus.port_err(bus::names::RESULTS, e).to_string()))?;
    if !wait_for_a_run(&bus, &service, options.timeout)? {
        return Ok(());
    }
    let current = current_drive_revision(options);
    if !options.json {
        println!(
            "{:<5} {:<4} {:<7} {:<9} {:<8} {:<8} {:<5} {:<20} {:<26} {:<18} {:<18} {:<22} lost",
            "epoch",
            "rev",
            "cycle",
            "cycles",
            "f/Hz",
            "A0/mm",
            "B",
            "v1-v2/(mm/s)",
            "",
            "v1/(mm/s)",
            "v2/(mm/s)",
            "<E>/(m0 m²/s²)"
        );
    }
    let mut seen = 0usize;
    loop {
        while let Some(sample) = subscriber
            .receive()
            .map_err(|e| CliError::new(EXIT_ERROR, format!("cannot receive results: {e:?}")))?
        {
            let r = *sample.payload();
            if current.is_some_and(|c| r.drive_revision < c) {
                continue;
            }
            if options.json {
                println!("{}", results_json(&r));
            } else {
                let sig = r
                    .v1_minus_v2_mean()
                    .and_then(|d| analysis_node::stats::Significance::of(d, r.v1_minus_v2_stderr()))
                    .map(|s| s.to_string())
                    .unwrap_or_default();
                let cycles = format!(
                    "{}/{}{}",
                    r.cycles_measured,
                    r.measure_cycles,
                    if r.ready != 0 { "" } else { "*" }
                );
                println!(
                    "{:<5} {:<4} {:<7} {:<9} {:<8} {:<8.4} {:<5} {:<20} {:<26} {:<18} {:<18} {:<22} {}",
                    r.epoch,
                    r.drive_revision,
                    r.cycle,
                    cycles,
                    r.frequency,
                    r.amplitude * 1e3,
                    r.modulation,
                    mm_with_error(r.v1_minus_v2_mean(), r.v1_minus_v2_stderr()),
                    sig,
                    mm_with_error(r.v1_mean(), r.v1_stderr()),
                    mm_with_error(r.v2_mean(), r.v2_stderr()),
                    analysis_node::node::with_error(r.energy_mean(), r.energy_stderr()),
                    r.samples_lost
                );
            }
            seen += 1;
            if count.is_some_and(|c| seen >= c) {
                return Ok(());
            }
        }
        if bus.node().wait(Duration::from_millis(20)).is_err() {
            return Ok(());
        }
    }
}

/// Waits up to `timeout` seconds for something to report on: a simulation serving on the
/// prefix, or a publisher of results (an analysis of a replay). Exit code 3 after that, as
/// `view` and `topic hz`; `Ok(false)` on a signal.
fn wait_for_a_run(
    bus: &Bus,
    results: &bus::ResultsService,
    timeout: f64,
) -> Result<bool, CliError> {
    use iceoryx2::prelude::PortFactory;
    let started = Instant::now();
    let deadline = crate::args::duration(timeout);
    let mut last_check = None::<Instant>;
    loop {
        if results.dynamic_config().number_of_publishers() > 0 {
            return Ok(true);
        }
        if last_check.is_none_or(|t| t.elapsed() > Duration::from_millis(100)) {
            last_check = Some(Instant::now());
            bus.cleanup_dead_nodes();
            let serving = bus
                .control_if_running()?
                .is_some_and(|c| c.dynamic_config().number_of_servers() > 0);
            if serving {
                return Ok(true);
            }
        }
        if started.elapsed() > deadline {
            return Err(CliError::new(
                EXIT_NO_SIMULATION,
                format!(
                    "no simulation or analysis reports on the iceoryx2 prefix `{}` (none within \
                     {timeout:.1} s; raise --timeout to wait longer); start one or pass its \
                     --prefix / set {}",
                    bus.prefix(),
                    bus::PREFIX_ENV
                ),
            ));
        }
        if bus.node().wait(Duration::from_millis(10)).is_err() {
            return Ok(false);
        }
    }
}
