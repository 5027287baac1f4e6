//! `control-cli topic echo|hz|info TOPIC` (and `topic list`, which lives in `commands.rs`):
//! the `ros2 topic` habits on the bus. Every command attaches as one more node of the prefix
//! and opens the services only through `msgs::bus`, with the settings every node uses.
//!
//! Topics are named as on the bus (`granular/states`) or by their last part (`states`,
//! `results`, `scene`, `control`, `wake`). The states service's queue length follows the
//! scene's N, so a states subscriber first reads the scene (history 1), as the analysis does.
//!
//! A subscriber to the states of a `--lossless` simulation paces it: `echo` printing every
//! sample of a fast run slows that run down to the terminal's speed (the default mode drops
//! samples for a slow subscriber instead, counted as `lost`).

use std::collections::VecDeque;
use std::io::Write;
use std::time::{Duration, Instant};

use clap::Subcommand;
use msgs::bus::{self, events, iceoryx2, Bus, StatesService, StatesSubscriber, WakeService};
use msgs::{ParticleState, Scene, StepHeader};

use crate::error::{CliError, EXIT_ERROR, EXIT_NO_SIMULATION};
use crate::options::BusOptions;

#[derive(Debug, Subcommand)]
pub enum TopicAction {
    /// Services on the bus: names, patterns, payload types, the nodes on each.
    List,
    /// Print the messages of a topic as they arrive (states: one line per sample).
    Echo {
        /// states, results, scene or wake (or the full name, e.g. granular/states).
        topic: String,
        /// Print one message and exit.
        #[arg(long)]
        once: bool,
        /// Print N messages and exit.
        #[arg(short = 'n', long = "count", value_name = "N")]
        count: Option<usize>,
        /// States: also print the first K particles of each sample (JSON: as arrays).
        #[arg(long, value_name = "K", default_value_t = 0)]
        particles: usize,
    },
    /// Message rate: average, min, max and standard deviation of the intervals over a window.
    ///
    /// Intervals are between arrivals as this process takes them (a backlog drained at once
    /// shows as ~1 µs intervals); for states the simulated time per wall second and the lost
    /// samples are printed too.
    Hz {
        /// states or results (or the full name).
        topic: String,
        /// Intervals the statistics cover (the newest ones).
        #[arg(long, default_value_t = 10_000)]
        window: usize,
        /// Seconds between two reports.
        #[arg(long, default_value_t = 1.0, value_parser = crate::args::seconds)]
        every: f64,
        /// Exit after this many reports.
        #[arg(long, value_name = "N")]
        reports: Option<usize>,
    },
    /// Publishers, subscribers, types and limits of one service.
    Info {
        /// states, results, scene, control or wake (or the full name).
        topic: String,
    },
}

/// The services of the bus, by their short and full names.
pub fn resolve_topic(name: &str) -> Result<&'static str, CliError> {
    let wanted = name.trim_start_matches('/');
    bus::names::ALL
        .into_iter()
        .find(|full| {
            *full == wanted
                || full.strip_prefix("granular/") == Some(wanted)
                || (wanted == "wake" && *full == bus::names::WAKE)
        })
        .ok_or_else(|| {
            CliError::new(
                EXIT_ERROR,
                format!(
                    "unknown topic `{name}`; the topics are {} (or their last part: states, scene, control, results, wake)",
                    bus::names::ALL.join(", ")
                ),
            )
        })
}

pub fn run(action: TopicAction, options: &BusOptions) -> Result<i32, CliError> {
    match action {
        TopicAction::List => unreachable!("`topic list` is served by commands.rs"),
        TopicAction::Echo {
            topic,
            once,
            count,
            particles,
        } => {
            let limit = if once { Some(1) } else { count };
            echo(resolve_topic(&topic)?, limit, particles, options)
        }
        TopicAction::Hz {
            topic,
            window,
            every,
            reports,
        } => hz(
            resolve_topic(&topic)?,
            window.max(2),
            every,
            reports,
            options,
        ),
        TopicAction::Info { topic } => info(resolve_topic(&topic)?, options),
    }
}

fn port_error(bus: &Bus, service: &str, e: impl std::fmt::Debug) -> CliError {
    CliError::new(EXIT_ERROR, bus.port_err(service, e).to_string())
}

/// A states subscriber attached to a running simulation (or replay).
pub struct Attached {
    // Ports first: they are dropped before their services.
    pub subscriber: StatesSubscriber,
    pub listener: iceoryx2::port::listener::Listener<bus::Ipc>,
    pub states: StatesService,
    pub _wake: WakeService,
    pub scene: Scene,
    /// The scene as published (bincode), for recordings.
    pub scene_bytes: Vec<u8>,
}

/// Waits for the scene (at most `wait`, `None`: until a signal), then subscribes to the
/// states. `Ok(None)`: a signal arrived first.
pub fn attach(bus: &Bus, wait: Option<Duration>) -> Result<Option<Attached>, CliError> {
    let scene_service = bus.scene()?;
    let scene_subscriber = scene_service
        .subscriber_builder()
        .create()
        .map_err(|e| port_error(bus, bus::names::SCENE, e))?;
    let wake = bus.wake()?;
    let listener = wake
        .listener_builder()
        .create()
        .map_err(|e| port_error(bus, bus::names::WAKE, e))?;
    let started = Instant::now();
    let (scene, scene_bytes) = loop {
        if let Some(sample) = scene_subscriber
            .receive()
            .map_err(|e| port_error(bus, bus::names::SCENE, e))?
        {
            let bytes = sample.payload().to_vec();
            match Scene::from_bytes(&bytes) {
                Ok(s) => break (s, bytes),
                Err(e) => eprintln!("ignoring a scene that does not decode: {e}"),
            }
        }
        if wait.is_some_and(|w| started.elapsed() > w) {
            return Err(CliError::new(
                EXIT_NO_SIMULATION,
                format!(
                    "no simulation publishes on the iceoryx2 prefix `{}` (no scene within {:.1} s); \
                     start one or pass its --prefix / set {}",
                    bus.prefix(),
                    wait.unwrap_or_default().as_secs_f64(),
                    bus::PREFIX_ENV
                ),
            ));
        }
        if bus.node().wait(Duration::from_millis(5)).is_err() {
            return Ok(None);
        }
    };
    let states = bus.states(scene.particles.count as usize)?;
    let subscriber = bus.states_subscriber(&states)?;
    Ok(Some(Attached {
        subscriber,
        listener,
        states,
        _wake: wake,
        scene,
        scene_bytes,
    }))
}

/// Why a receive loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The publisher announced the end, or went away.
    Publisher,
    /// SIGINT / SIGTERM.
    Signal,
    /// The caller had enough.
    Done,
}

/// Feeds every states sample to `take` until it returns false, the run ends or a signal.
/// Sleeps on the wake event when idle; every 100 ms idle it looks whether the publisher is
/// still there (and cleans up a dead one).
pub fn follow_states(
    bus: &Bus,
    a: &Attached,
    mut take: impl FnMut(&StepHeader, &[ParticleState]) -> Result<bool, CliError>,
) -> Result<End, CliError> {
    use iceoryx2::prelude::PortFactory;
    let mut saw_publisher = false;
    let mut announced = false;
    let mut last_check = Instant::now();
    let mut last_signal = Instant::now();
    loop {
        let mut got = 0u32;
        while let Some(sample) = a
            .subscriber
            .receive()
            .map_err(|e| port_error(bus, bus::names::STATES, e))?
        {
            got += 1;
            if !take(sample.user_header(), sample.payload())? {
                return Ok(End::Done);
            }
            if got.checked_rem(256) == Some(0) && last_signal.elapsed() > Duration::from_millis(5) {
                break;
            }
        }
        if last_signal.elapsed() > Duration::from_millis(2) {
            last_signal = Instant::now();
            if bus.termination_requested() {
                return Ok(End::Signal);
            }
        }
        if got > 0 {
            continue;
        }
        let _ = a.listener.timed_wait(
            |e| {
                if e.id == events::END_OF_RUN
                    || e.id == events::PUBLISHER_DROPPED
                    || e.id == events::PUBLISHER_DEAD
                {
                    announced = true;
                }
            },
            Duration::from_millis(10),
        );
        if announced || last_check.elapsed() > Duration::from_millis(100) {
            last_check = Instant::now();
            let cleaned = bus.cleanup_dead_nodes();
            let publishers = a.states.dynamic_config().number_of_publishers();
            if publishers > 0 && !announced {
                saw_publisher = true;
                continue;
            }
            if !saw_publisher && !announced && cleaned == 0 {
                continue;
            }
            if a.subscriber.has_samples().unwrap_or(false) {
                continue;
            }
            return Ok(End::Publisher);
        }
    }
}

fn header_json(h: &StepHeader) -> serde_json::Value {
    serde_json::json!({
        "step": h.step, "time_s": h.time, "phase_rad": h.phase, "cycle": h.cycle,
        "frequency_hz": h.frequency, "amplitude_m": h.amplitude, "modulation": h.modulation,
        "sequence": h.sequence, "scene_id": h.scene_id, "drive_revision": h.drive_revision,
        "particle_count": h.particle_count, "time_step_s": h.time_step,
    })
}

pub fn report_json(r: &bus::CycleReport) -> serde_json::Value {
    serde_json::json!({
        "source": r.source, "epoch": r.epoch, "drive_revision": r.drive_revision,
        "cycle": r.cycle, "step": r.step, "samples": r.samples,
        "samples_lost": r.samples_lost, "relaxation_samples_lost": r.relaxation_samples_lost,
        "cycles_measured": r.cycles_measured, "measure_cycles": r.measure_cycles,
        "ready": r.ready != 0,
        "frequency_hz": r.frequency, "amplitude_m": r.amplitude, "modulation": r.modulation,
        "v1_minus_v2_m_s": r.v1_minus_v2_mean(), "v1_minus_v2_stderr_m_s": r.v1_minus_v2_stderr(),
        "v1_minus_v2_block_cycles": r.v1_minus_v2_block_cycles,
        "v1_mean_m_s": r.v1_mean(), "v1_stderr_m_s": r.v1_stderr(),
        "v2_mean_m_s": r.v2_mean(), "v2_stderr_m_s": r.v2_stderr(),
        "kinetic_energy_mean": r.energy_mean(), "kinetic_energy_stderr": r.energy_stderr(),
        // This cycle's own values.
        "v1_m_s": r.v1(), "v2_m_s": r.v2(), "kinetic_energy": r.energy_value(),
    })
}

fn echo(
    topic: &str,
    limit: Option<usize>,
    particles: usize,
    options: &BusOptions,
) -> Result<i32, CliError> {
    let prefix = bus::resolve_prefix(options.prefix.as_deref());
    let bus = Bus::new("control-cli-echo", &prefix)?;
    let wait = Some(crate::args::duration(options.timeout));
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut seen = 0usize;
    let io = |e: std::io::Error| {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            // `topic echo states | head -1`: the reader had enough; end quietly.
            CliError::new(crate::error::EXIT_BROKEN_PIPE, "")
        } else {
            CliError::new(EXIT_ERROR, format!("cannot write: {e}"))
        }
    };
    match topic {
        bus::names::STATES => {
            let Some(a) = attach(&bus, wait)? else {
                return Ok(0);
            };
            let end = follow_states(&bus, &a, |h, p| {
                if options.json {
                    let mut v = header_json(h);
                    if particles > 0 {
                        v["particles"] = p
                            .iter()
                            .take(particles)
                            .map(|s| {
                                serde_json::json!([s.x, s.y, s.vx, s.vy, s.x_unwrapped, s.diameter])
                            })
                            .collect();
                    }
                    writeln!(out, "{v}").map_err(io)?;
                } else {
                    writeln!(
                        out,
                        "seq {} step {} t {:.6} s cycle {} φ {:.4} f {} Hz A0 {:.4e} m B {} rev {} N {}",
                        h.sequence,
                        h.step,
                        h.time,
                        h.cycle,
                        h.phase,
                        h.frequency,
                        h.amplitude,
                        h.modulation,
                        h.drive_revision,
                        p.len()
                    )
                    .map_err(io)?;
                    for (i, s) in p.iter().take(particles).enumerate() {
                        writeln!(
                            out,
                            "  {i:>6} x {:.6e} y {:.6e} vx {:.6e} vy {:.6e} d {:.4e}",
                            s.x, s.y, s.vx, s.vy, s.diameter
                        )
                        .map_err(io)?;
                    }
                }
                seen += 1;
                // Flush per sample only when few are asked for; a pipe gets blocks.
                if limit.is_some_and(|l| l <= 100) {
                    out.flush().map_err(io)?;
                }
                Ok(limit.is_none_or(|l| seen < l))
            })?;
            out.flush().map_err(io)?;
            if end == End::Publisher {
                eprintln!("echo: the publisher on prefix `{prefix}` is gone");
            }
            Ok(0)
        }
        bus::names::SCENE => {
            let Some(a) = attach(&bus, wait)? else {
                return Ok(0);
            };
            if options.json {
                let v = serde_json::to_value(&a.scene)
                    .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?;
                writeln!(out, "{v}").map_err(io)?;
            } else {
                write!(out, "{}", a.scene.to_toml()).map_err(io)?;
            }
            out.flush().map_err(io)?;
            Ok(0)
        }
        bus::names::RESULTS => {
            let service = bus.results()?;
            let subscriber = service
                .subscriber_builder()
                .create()
                .map_err(|e| port_error(&bus, bus::names::RESULTS, e))?;
            loop {
                while let Some(sample) = subscriber
                    .receive()
                    .map_err(|e| port_error(&bus, bus::names::RESULTS, e))?
                {
                    let r = sample.payload();
                    if options.json {
                        writeln!(out, "{}", report_json(r)).map_err(io)?;
                    } else {
                        writeln!(
                            out,
                            "source {} epoch {} cycle {} step {} f {} Hz A0 {:.4e} m B {} {} lost {}",
                            r.source, r.epoch, r.cycle, r.step, r.frequency, r.amplitude,
                            r.modulation, report_means(r), r.samples_lost
                        )
                        .map_err(io)?;
                    }
                    out.flush().map_err(io)?;
                    seen += 1;
                    if limit.is_some_and(|l| seen >= l) {
                        return Ok(0);
                    }
                }
                if bus.node().wait(Duration::from_millis(10)).is_err() {
                    return Ok(0);
                }
            }
        }
        bus::names::WAKE => {
            let wake = bus.wake()?;
            let listener = wake
                .listener_builder()
                .create()
                .map_err(|e| port_error(&bus, bus::names::WAKE, e))?;
            loop {
                let mut ids = Vec::new();
                let _ = listener.timed_wait(|e| ids.push(e.id), Duration::from_millis(20));
                for id in ids {
                    let name = event_name(id);
                    if options.json {
                        writeln!(out, "{}", serde_json::json!({"event": name})).map_err(io)?;
                    } else {
                        writeln!(out, "{name}").map_err(io)?;
                    }
                    out.flush().map_err(io)?;
                    seen += 1;
                    if limit.is_some_and(|l| seen >= l) {
                        return Ok(0);
                    }
                }
                if bus.node().wait(Duration::ZERO).is_err() {
                    return Ok(0);
                }
            }
        }
        _ => Err(CliError::new(
            EXIT_ERROR,
            format!(
                "`{topic}` is request-response, not a stream: use `control-cli status`, `param get|set`, \
                 or `topic info {topic}`"
            ),
        )),
    }
}

fn event_name(id: iceoryx2::prelude::EventId) -> String {
    let known = [
        (events::SAMPLES, "samples"),
        (events::PUBLISHER_CREATED, "publisher-created"),
        (events::PUBLISHER_DROPPED, "publisher-dropped"),
        (events::PUBLISHER_DEAD, "publisher-dead"),
        (events::END_OF_RUN, "end-of-run"),
    ];
    known
        .iter()
        .find(|(k, _)| *k == id)
        .map(|(_, n)| n.to_string())
        .unwrap_or_else(|| format!("{id:?}"))
}

/// Interval statistics over the newest `window` arrivals.
#[derive(Debug, Clone, Default)]
pub struct RateWindow {
    window: usize,
    last: Option<Instant>,
    intervals: VecDeque<f64>,
}

/// What `topic hz` prints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rate {
    /// Messages per second: intervals / their sum.
    pub rate: f64,
    pub min: f64,
    pub max: f64,
    pub std_dev: f64,
    pub window: usize,
}

impl RateWindow {
    pub fn new(window: usize) -> RateWindow {
        RateWindow {
            window: window.max(1),
            ..Default::default()
        }
    }

    pub fn arrival(&mut self, at: Instant) {
        if let Some(last) = self.last {
            if self.intervals.len() == self.window {
                self.intervals.pop_front();
            }
            self.intervals.push_back((at - last).as_secs_f64());
        }
        self.last = Some(at);
    }

    pub fn rate(&self) -> Option<Rate> {
        let n = self.intervals.len();
        if n == 0 {
            return None;
        }
        let sum: f64 = self.intervals.iter().sum();
        let mean = sum / n as f64;
        let var = self
            .intervals
            .iter()
            .map(|d| (d - mean) * (d - mean))
            .sum::<f64>()
            / n as f64;
        Some(Rate {
            rate: if sum > 0.0 {
                n as f64 / sum
            } else {
                f64::INFINITY
            },
            min: self.intervals.iter().copied().fold(f64::INFINITY, f64::min),
            max: self.intervals.iter().copied().fold(0.0, f64::max),
            std_dev: var.sqrt(),
            window: n,
        })
    }
}

fn hz(
    topic: &str,
    window: usize,
    every: f64,
    reports: Option<usize>,
    options: &BusOptions,
) -> Result<i32, CliError> {
    let prefix = bus::resolve_prefix(options.prefix.as_deref());
    let bus = Bus::new("control-cli-hz", &prefix)?;
    let wait = Some(crate::args::duration(options.timeout));
    let every = crate::args::duration(every.max(0.01));
    let mut stats = RateWindow::new(window);
    let mut last_report = Instant::now();
    let mut printed = 0usize;
    // States only: simulated time per wall second, and sequence gaps.
    let mut sim_clock: Option<(Instant, f64)> = None;
    let mut sim_speed = None;
    let mut expected: Option<u64> = None;
    let mut lost = 0u64;
    let mut print = |stats: &RateWindow, sim_speed: Option<f64>, lost: u64| -> bool {
        if let Some(r) = stats.rate() {
            if options.json {
                println!(
                    "{}",
                    serde_json::json!({"topic": topic, "rate_hz": r.rate, "min_s": r.min, "max_s": r.max,
                        "std_dev_s": r.std_dev, "window": r.window, "sim_seconds_per_second": sim_speed, "lost": lost})
                );
            } else {
                println!(
                    "average rate: {:.3}\n\tmin: {:.6}s max: {:.6}s std dev: {:.6}s window: {}",
                    r.rate, r.min, r.max, r.std_dev, r.window
                );
                if let Some(s) = sim_speed {
                    println!("\tsimulated time: {s:.4} s per s, lost samples: {lost}");
                }
            }
        } else if !options.json {
            println!("no new messages");
        }
        printed += 1;
        reports.is_none_or(|n| printed < n)
    };
    match topic {
        bus::names::STATES => {
            let Some(a) = attach(&bus, wait)? else {
                return Ok(0);
            };
            let mut more = true;
            last_report = Instant::now();
            let end = follow_states(&bus, &a, |h, _| {
                let now = Instant::now();
                stats.arrival(now);
                if let Some(e) = expected {
                    lost += h.sequence.saturating_sub(e);
                }
                expected = Some(h.sequence + 1);
                match sim_clock {
                    None => sim_clock = Some((now, h.time)),
                    Some((t0, s0)) => {
                        let wall = (now - t0).as_secs_f64();
                        if wall > 0.0 {
                            sim_speed = Some((h.time - s0) / wall);
                        }
                    }
                }
                if last_report.elapsed() >= every && stats.rate().is_some() {
                    last_report = Instant::now();
                    more = print(&stats, sim_speed, lost);
                }
                Ok(more)
            })?;
            if end == End::Publisher {
                eprintln!("hz: the publisher on prefix `{prefix}` is gone");
            }
            if more && stats.rate().is_some() {
                print(&stats, sim_speed, lost);
            }
            Ok(0)
        }
        bus::names::RESULTS => {
            let service = bus.results()?;
            let subscriber = service
                .subscriber_builder()
                .create()
                .map_err(|e| port_error(&bus, bus::names::RESULTS, e))?;
            // History: reports published before we came are not arrivals.
            while let Ok(Some(_)) = subscriber.receive() {}
            loop {
                while let Some(_sample) = subscriber
                    .receive()
                    .map_err(|e| port_error(&bus, bus::names::RESULTS, e))?
                {
                    stats.arrival(Instant::now());
                }
                if last_report.elapsed() >= every {
                    last_report = Instant::now();
                    if !print(&stats, None, 0) {
                        return Ok(0);
                    }
                }
                if bus.node().wait(Duration::from_millis(1)).is_err() {
                    return Ok(0);
                }
            }
        }
        _ => Err(CliError::new(
            EXIT_ERROR,
            format!(
                "`topic hz` measures publish-subscribe topics (states, results), not `{topic}`"
            ),
        )),
    }
}

fn info(topic: &str, options: &BusOptions) -> Result<i32, CliError> {
    use iceoryx2::prelude::PortFactory;
    let prefix = bus::resolve_prefix(options.prefix.as_deref());
    // Only services that exist are opened: `open_or_create` would make an empty one.
    let listed = bus::list_services(&prefix)?;
    let Some(listing) = listed.into_iter().find(|s| s.name == topic) else {
        return Err(CliError::new(
            EXIT_NO_SIMULATION,
            format!("no service `{topic}` on the iceoryx2 prefix `{prefix}` (control-cli topic list shows what is there)"),
        ));
    };
    let bus = Bus::new("control-cli-info", &prefix)?;
    let mut v = serde_json::json!({
        "name": topic, "pattern": listing.pattern, "types": listing.types, "nodes": listing.ports,
    });
    match topic {
        bus::names::STATES => {
            // The queue length is a property derived from N: learn N from the scene.
            let a = attach(&bus, Some(crate::args::duration(options.timeout)))?;
            if let Some(a) = a {
                let s = a.states.static_config();
                let d = a.states.dynamic_config();
                v["publishers"] = d.number_of_publishers().into();
                // Not counting our own subscriber.
                v["subscribers"] = (d.number_of_subscribers().saturating_sub(1)).into();
                v["max_publishers"] = s.max_publishers().into();
                v["max_subscribers"] = s.max_subscribers().into();
                v["max_nodes"] = s.max_nodes().into();
                v["history_size"] = s.history_size().into();
                v["subscriber_max_buffer_size"] = s.subscriber_max_buffer_size().into();
                v["subscriber_max_borrowed_samples"] = s.subscriber_max_borrowed_samples().into();
                v["safe_overflow"] = s.has_safe_overflow().into();
                v["particle_count"] = a.scene.particles.count.into();
                v["sample_bytes"] = (a.scene.particles.count as usize
                    * std::mem::size_of::<ParticleState>()
                    + std::mem::size_of::<StepHeader>())
                .into();
            }
        }
        bus::names::SCENE | bus::names::RESULTS => {
            let (s, publishers, subscribers) = if topic == bus::names::SCENE {
                let f = bus.scene()?;
                let d = f.dynamic_config();
                let counts = (d.number_of_publishers(), d.number_of_subscribers());
                (*f.static_config(), counts.0, counts.1)
            } else {
                let f = bus.results()?;
                let d = f.dynamic_config();
                let counts = (d.number_of_publishers(), d.number_of_subscribers());
                (*f.static_config(), counts.0, counts.1)
            };
            v["publishers"] = publishers.into();
            v["subscribers"] = subscribers.into();
            v["max_publishers"] = s.max_publishers().into();
            v["max_subscribers"] = s.max_subscribers().into();
            v["max_nodes"] = s.max_nodes().into();
            v["history_size"] = s.history_size().into();
            v["subscriber_max_buffer_size"] = s.subscriber_max_buffer_size().into();
            v["safe_overflow"] = s.has_safe_overflow().into();
        }
        bus::names::CONTROL => {
            if let Some(f) = bus.control_if_running()? {
                let s = f.static_config();
                let d = f.dynamic_config();
                v["servers"] = d.number_of_servers().into();
                v["clients"] = d.number_of_clients().into();
                v["max_servers"] = s.max_servers().into();
                v["max_clients"] = s.max_clients().into();
                v["max_nodes"] = s.max_nodes().into();
                v["max_active_requests_per_client"] = s.max_active_requests_per_client().into();
            }
        }
        bus::names::WAKE => {
            let f = bus.wake()?;
            let s = f.static_config();
            let d = f.dynamic_config();
            v["notifiers"] = d.number_of_notifiers().into();
            // Not counting ours: we opened no listener.
            v["listeners"] = d.number_of_listeners().into();
            v["max_notifiers"] = s.max_notifiers().into();
            v["max_listeners"] = s.max_listeners().into();
            v["max_nodes"] = s.max_nodes().into();
            v["event_id_max_value"] = s.event_id_max_value().into();
        }
        _ => {}
    }
    if options.json {
        println!("{v}");
    } else if let Some(map) = v.as_object() {
        for (k, value) in map {
            let text = match value {
                serde_json::Value::String(s) => s.clone(),
                other => other.to_string(),
            };
            println!("{k:<32} {text}");
        }
    }
    Ok(0)
}

/// `mean ± stderr` in mm/s from a report's m/s values.
pub fn mm_with_error(mean: Option<f64>, stderr: Option<f64>) -> String {
    analysis_node::node::with_error(mean.map(|v| v * 1e3), stderr.map(|e| e * 1e3))
}

/// A report's running means, v1 − v2 first with its significance.
pub fn report_means(r: &bus::CycleReport) -> String {
    let sig = r
        .v1_minus_v2_mean()
        .and_then(|d| analysis_node::stats::Significance::of(d, r.v1_minus_v2_stderr()))
        .map(|s| format!(" {s}"))
        .unwrap_or_default();
    format!(
        "v1-v2 {} mm/s{sig} v1 {} mm/s v2 {} mm/s <E> {}",
        mm_with_error(r.v1_minus_v2_mean(), r.v1_minus_v2_stderr()),
        mm_with_error(r.v1_mean(), r.v1_stderr()),
        mm_with_error(r.v2_mean(), r.v2_stderr()),
        analysis_node::node::with_error(r.energy_mean(), r.energy_stderr()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_resolve_by_short_and_full_name() {
        assert_eq!(resolve_topic("states").unwrap(), bus::names::STATES);
        assert_eq!(
            resolve_topic("granular/results").unwrap(),
            bus::names::RESULTS
        );
        assert_eq!(resolve_topic("/granular/scene").unwrap(), bus::names::SCENE);
        assert_eq!(resolve_topic("wake").unwrap(), bus::names::WAKE);
        assert_eq!(resolve_topic("states/wake").unwrap(), bus::names::WAKE);
        assert!(resolve_topic("nope").is_err());
    }

    #[test]
    fn rate_window_statistics() {
        let mut w = RateWindow::new(3);
        let t0 = Instant::now();
        for ms in [0u64, 10, 20, 40, 50] {
            w.arrival(t0 + Duration::from_millis(ms));
        }
        // The newest 3 intervals: 10, 20, 10 ms.
        let r = w.rate().unwrap();
        assert_eq!(r.window, 3);
        assert!((r.rate - 3.0 / 0.040).abs() < 1e-6, "{r:?}");
        assert!((r.min - 0.010).abs() < 1e-9 && (r.max - 0.020).abs() < 1e-9);
        let mean = 0.040 / 3.0;
        let sd = (((0.01f64 - mean).powi(2) * 2.0 + (0.02 - mean).powi(2)) / 3.0).sqrt();
        assert!((r.std_dev - sd).abs() < 1e-9);
    }
}
