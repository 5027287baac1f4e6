//! The bus: service names, settings and the one helper that opens every service.
//!
//! iceoryx2 checks at open time that the properties of a service (payload type and layout,
//! overflow behaviour, limits) agree with what the creator chose, so every process must ask
//! for the same ones. They live here, once; nodes never call `service_builder` themselves.
//!
//! Every run lives under an iceoryx2 `global.prefix` (flag `--prefix` or the environment
//! variable [`PREFIX_ENV`]), so that tests and simultaneous runs on one machine never see each
//! other's services.
//!
//! Safe overflow is off on the states service and the publisher picks the backpressure:
//! `DiscardData` by default (a full subscriber queue drops the new sample for that subscriber
//! only; the simulation never waits) or `RetryUntilDelivered` for a lossless recorder. Overflow
//! is a property of the service, so turning it on for one mode would make the two modes
//! incompatible on one service; backpressure is a property of the publisher.
//!
//! A subscriber can also ask for lossless delivery itself, by naming its port
//! [`LOSSLESS_SUBSCRIBER`] ([`Bus::states_subscriber_lossless`]): the default publisher then
//! retries for that subscriber alone and still discards for every other one, so the
//! analysis that `control-cli launch` starts sees every sample while a viewer, a recorder or
//! a Python subscriber attached on the side can never slow the simulation.

use std::fmt::Debug;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

pub use iceoryx2;
use iceoryx2::config::Config;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::control::{ControlReply, ControlRequest};
use crate::wire::{ParticleState, RotationState, StepHeader};

/// Environment variable holding the iceoryx2 prefix of a run; child processes inherit it.
pub const PREFIX_ENV: &str = "GRANULAR_IOX2_PREFIX";
/// Prefix when neither the flag nor the variable is given.
pub const DEFAULT_PREFIX: &str = "granular_";

/// Service names, in one place.
pub mod names {
    /// `[ParticleState]` with a `StepHeader` per sample: one sample per published step.
    pub const STATES: &str = "granular/states";
    /// The scene as bincode bytes, history 1, for nodes that attach late.
    pub const SCENE: &str = "granular/scene";
    /// The same scene as UTF-8 JSON, history 1, for subscribers that cannot read bincode
    /// (Python): the scene's keys plus the derived quantities an analysis needs (L, d0, dt).
    pub const SCENE_JSON: &str = "granular/scene/json";
    /// `ControlRequest` -> `ControlReply`, served by the simulation between steps.
    pub const CONTROL: &str = "granular/control";
    /// `CycleReport`s of the analysis nodes.
    pub const RESULTS: &str = "granular/results";
    /// `[RotationState]` with the `StepHeader` of the states sample of the same step, for a
    /// scene with rotation (docs/model.md §9) only: sent just before that states sample, so
    /// a subscriber that holds states sample `sequence` has its rotation queued already.
    pub const ROTATION: &str = "granular/states/rotation";
    /// Event: new samples on `STATES`, and publisher created / dropped / dead.
    pub const WAKE: &str = "granular/states/wake";

    /// `RunEnd` (history 1): how many samples the run sent, published once at its end, so
    /// that a subscriber that lagged until the end can count the samples it never saw.
    pub const RUN_END: &str = "granular/states/end";

    pub const ALL: [&str; 5] = [STATES, SCENE, CONTROL, RESULTS, WAKE];
}

/// Event ids on the [`names::WAKE`] service.
pub mod events {
    use iceoryx2::prelude::EventId;
    /// New samples are waiting (sent at most about once a millisecond, not per sample).
    pub const SAMPLES: EventId = EventId::new(1);
    /// The simulation attached its notifier: a publisher is (again) there.
    pub const PUBLISHER_CREATED: EventId = EventId::new(2);
    /// The simulation's notifier went away cleanly: the run ended.
    pub const PUBLISHER_DROPPED: EventId = EventId::new(3);
    /// The simulation died (seen once someone cleaned up its stale resources).
    pub const PUBLISHER_DEAD: EventId = EventId::new(4);
    /// The run ended; the last sample has been sent.
    pub const END_OF_RUN: EventId = EventId::new(5);
}

/// How many subscribers the states service admits (several analysis nodes, a viewer, ...).
pub const MAX_STATE_SUBSCRIBERS: usize = 8;
/// Nodes that may open one service at once.
pub const MAX_NODES: usize = 32;
/// Shared memory budget for one subscriber's queue of state samples, bytes.
pub const SUBSCRIBER_QUEUE_BYTES: usize = 16 << 20;

/// Queue length of a states subscriber for N particles: as many samples as fit in
/// [`SUBSCRIBER_QUEUE_BYTES`], between 4 and 1024. At N = 200 a step costs microseconds, so
/// a long queue absorbs the analysis node being descheduled for a few milliseconds; at
/// N = 100,000 a sample is 4.8 MB and a step takes long enough that 4 suffice.
pub fn state_queue_len(particle_count: usize) -> usize {
    let bytes = (particle_count.max(1) * std::mem::size_of::<ParticleState>()).max(1);
    (SUBSCRIBER_QUEUE_BYTES / bytes).clamp(4, 1024)
}

/// Whether a run of `scene` publishes [`names::ROTATION`]: a Coulomb law anywhere turns the
/// disks (docs/model.md §9; the Hertz law alone does not). A subscriber that wants ω and θ
/// decides from the scene before the first sample, as the engine does.
pub fn rotates(scene: &crate::Scene) -> bool {
    scene.tangential_rates().iter().any(|t| t.on())
}

/// One analysis node's report per closed measured cycle, published on [`names::RESULTS`].
pub use crate::wire::CycleReport;

/// The end of a run: published once on [`names::RUN_END`] before the end-of-run event.
/// Sequence gaps reveal samples lost *between* received ones; those dropped after a
/// subscriber's last received sample are revealed only by this count.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("granular.RunEnd.v1")]
pub struct RunEnd {
    pub scene_id: u64,
    /// Samples published (sequence numbers 0 .. samples_sent).
    pub samples_sent: u64,
}

pub type Ipc = ipc::Service;
pub type StatesService = publish_subscribe::PortFactory<Ipc, [ParticleState], StepHeader>;
pub type StatesPublisher = Publisher<Ipc, [ParticleState], StepHeader>;
pub type StatesSubscriber = Subscriber<Ipc, [ParticleState], StepHeader>;
pub type RotationService = publish_subscribe::PortFactory<Ipc, [RotationState], StepHeader>;
pub type RotationPublisher = Publisher<Ipc, [RotationState], StepHeader>;
pub type RotationSubscriber = Subscriber<Ipc, [RotationState], StepHeader>;
pub type SceneService = publish_subscribe::PortFactory<Ipc, [u8], ()>;
pub type ResultsService = publish_subscribe::PortFactory<Ipc, CycleReport, ()>;
pub type ControlService = request_response::PortFactory<Ipc, ControlRequest, (), ControlReply, ()>;
pub type WakeService = event::PortFactory<Ipc>;
pub type RunEndService = publish_subscribe::PortFactory<Ipc, RunEnd, ()>;

/// Something on the bus failed; the message says what and how to get on.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("the iceoryx2 prefix `{0}` is not a valid file name prefix (1 to {MAX_PREFIX_LEN} characters: letters, digits, `_`, `-`, `.`; set it with --prefix or {PREFIX_ENV})")]
    BadPrefix(String),
    #[error("cannot create the iceoryx2 node `{name}`: {detail}")]
    Node { name: String, detail: String },
    #[error("cannot open the service `{service}` (prefix `{prefix}`): {detail}")]
    Open {
        service: String,
        prefix: String,
        detail: String,
    },
    #[error("cannot create a port on `{service}` (prefix `{prefix}`): {detail}")]
    Port {
        service: String,
        prefix: String,
        detail: String,
    },
}

impl BusError {
    /// Whether iceoryx2 gave up because SIGINT or SIGTERM arrived while it waited (opening a
    /// service another process is still creating or removing): a request to stop, not a
    /// failure of the bus.
    pub fn is_interrupted(&self) -> bool {
        match self {
            BusError::Open { detail, .. } | BusError::Port { detail, .. } => {
                detail.starts_with("Interrupt")
                    || detail.contains("(Interrupt)")
                    || detail.contains("::Interrupt")
            }
            _ => false,
        }
    }
}

/// Iceoryx2 logs at `Error` unless `IOX2_LOG_LEVEL` says otherwise: the default level warns
/// in every process that no config file exists, which is noise for us.
pub fn quiet_logging() {
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error);
}

/// Makes SIGHUP (the terminal closed, an ssh connection dropped) end a node the way SIGTERM
/// does: cleanly, with its results written and its shared memory removed. The handler sends
/// SIGTERM to this process, which iceoryx2's own handler turns into a termination request
/// (by default SIGHUP kills at once and leaves every file of the run behind). Call it first
/// thing in `main`.
pub fn hangup_ends_the_run() {
    extern "C" fn on_hangup(_: libc::c_int) {
        // SAFETY: kill(2) and getpid(2) are async-signal-safe.
        unsafe {
            libc::kill(libc::getpid(), libc::SIGTERM);
        }
    }
    // SAFETY: installs a handler that only calls async-signal-safe functions.
    unsafe {
        libc::signal(
            libc::SIGHUP,
            on_hangup as extern "C" fn(libc::c_int) as libc::sighandler_t,
        );
    }
}

/// The prefix to use: the flag if given, else [`PREFIX_ENV`], else [`DEFAULT_PREFIX`].
pub fn resolve_prefix(flag: Option<&str>) -> String {
    match flag {
        Some(p) => p.to_string(),
        None => std::env::var(PREFIX_ENV).unwrap_or_else(|_| DEFAULT_PREFIX.to_string()),
    }
}

/// The longest prefix accepted. iceoryx2 puts the prefix in front of file names that carry a
/// hash and a suffix, and a name past 255 bytes fails deep inside it (from about 178
/// characters of prefix); 64 leaves room to spare.
pub const MAX_PREFIX_LEN: usize = 64;

/// Checks a prefix before iceoryx2 sees it: 1 to [`MAX_PREFIX_LEN`] characters, each a letter,
/// a digit, `_`, `-` or `.`, and not `.` or `..` (file names of their own).
pub fn validate_prefix(prefix: &str) -> Result<(), BusError> {
    let ok = !prefix.is_empty()
        && prefix.len() <= MAX_PREFIX_LEN
        && prefix != "."
        && prefix != ".."
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'));
    if ok {
        Ok(())
    } else {
        let shown: String = prefix.chars().take(80).collect();
        let shown = if shown.len() < prefix.len() {
            format!("{shown}… ({} bytes)", prefix.len())
        } else {
            shown
        };
        Err(BusError::BadPrefix(shown))
    }
}

/// The iceoryx2 configuration of a run: defaults plus our prefix.
pub fn config_for(prefix: &str) -> Result<Config, BusError> {
    validate_prefix(prefix)?;
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| BusError::BadPrefix(prefix.to_string()))?;
    Ok(config)
}

/// Retries `f` while it fails with an error iceoryx2 documents as transient (another process
/// is creating, removing or cleaning up the same service). Other errors return at once.
pub fn retry_transient<T, E: Debug>(mut f: impl FnMut() -> Result<T, E>) -> Result<T, E> {
    const TRANSIENT: [&str; 7] = [
        "InternalFailure",
        "ServiceInCorruptedState",
        "HangsInCreation",
        "IsBeingCreatedByAnotherInstance",
        "SystemInFlux",
        "IsMarkedForDestruction",
        "AlreadyExists",
    ];
    let mut delay = Duration::from_millis(5);
    for _ in 0..12 {
        match f() {
            Ok(v) => return Ok(v),
            Err(e) => {
                let text = format!("{e:?}");
                if !TRANSIENT.iter().any(|t| text.contains(t)) {
                    return Err(e);
                }
            }
        }
        std::thread::sleep(delay);
        delay = (delay * 2).min(Duration::from_millis(200));
    }
    f()
}

/// In lossless mode a full subscriber queue makes `send` retry until it has room. A subscriber
/// that was killed never makes room, and its connection lasts until someone cleans up its
/// node. So after a queue has been full for [`DEAD_RECEIVER_CHECK_AFTER`], the handler looks
/// for dead nodes on the prefix (at most every 100 ms): if there is one, it cleans it up and
/// drops this sample for the stuck queue and raises a flag; the simulation then removes the
/// dead node between steps ([`Bus::cleanup_if_a_receiver_died`]), which disconnects it. A live
/// but slow subscriber keeps pacing the run.
pub const DEAD_RECEIVER_CHECK_AFTER: Duration = Duration::from_millis(200);

/// Port name of a states subscriber that asks for lossless delivery.
pub const LOSSLESS_SUBSCRIBER: &str = "lossless";

/// Which subscribers a full queue makes the publisher wait for.
enum Paced {
    /// Every subscriber (`sim-node --lossless`).
    All,
    /// Only those named [`LOSSLESS_SUBSCRIBER`]; `lookup` says whether a subscriber of the
    /// publisher's service is so named (`None`: not listed yet), and the answers are kept (a
    /// port keeps its name and its unique id for life).
    Named {
        lookup: Box<dyn Fn(u128) -> Option<bool> + Send>,
        known: std::sync::Mutex<std::collections::HashMap<u128, bool>>,
    },
}

/// [`Paced::Named`]'s lookup among the subscribers of `service`.
fn lossless_lookup<T: Debug + ZeroCopySend + Send + 'static>(
    service: publish_subscribe::PortFactory<Ipc, [T], StepHeader>,
) -> Box<dyn Fn(u128) -> Option<bool> + Send> {
    Box::new(move |receiver_port_id| {
        let mut lossless = None;
        service.dynamic_config().list_subscribers(|d| {
            if d.subscriber_id.value() == receiver_port_id {
                lossless = Some(d.subscriber_name.as_str() == LOSSLESS_SUBSCRIBER);
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        lossless
    })
}

impl Paced {
    fn waits_for(&self, receiver_port_id: u128) -> bool {
        match self {
            Paced::All => true,
            Paced::Named { lookup, known } => {
                let mut known = known.lock().unwrap_or_else(|e| e.into_inner());
                if let Some(lossless) = known.get(&receiver_port_id) {
                    return *lossless;
                }
                let lossless = lookup(receiver_port_id);
                // A receiver not (yet) listed is asked again next time.
                if let Some(l) = lossless {
                    known.insert(receiver_port_id, l);
                }
                lossless.unwrap_or(false)
            }
        }
    }
}

fn lossless_handler(
    config: Config,
    dead_receiver: Arc<AtomicBool>,
    terminate: Arc<AtomicBool>,
    paced: Paced,
) -> impl Fn(&iceoryx2::port::BackpressureInfo) -> iceoryx2::port::BackpressureAction + Send {
    use iceoryx2::port::BackpressureAction;
    let last_check = std::sync::Mutex::new(std::time::Instant::now());
    move |info| {
        if !paced.waits_for(info.receiver_port_id) {
            return BackpressureAction::DiscardData;
        }
        // SIGINT/SIGTERM while a live subscriber stalls the run: give up this sample so the
        // simulation can end cleanly (the flag is consumed here, so keep it for the node).
        if terminate.load(Ordering::Relaxed)
            || iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
        {
            terminate.store(true, Ordering::Relaxed);
            return BackpressureAction::DiscardData;
        }
        if info.elapsed_time < DEAD_RECEIVER_CHECK_AFTER {
            std::thread::yield_now();
            return BackpressureAction::Retry;
        }
        {
            let mut last = last_check.lock().unwrap_or_else(|e| e.into_inner());
            if last.elapsed() < Duration::from_millis(100) {
                std::thread::sleep(Duration::from_micros(200));
                return BackpressureAction::Retry;
            }
            *last = std::time::Instant::now();
        }
        let mut dead = false;
        let _ = Node::<Ipc>::list(&config, |n| {
            dead |= matches!(n, NodeState::Dead(_));
            CallbackProgression::Continue
        });
        if dead {
            dead_receiver.store(true, Ordering::Relaxed);
            BackpressureAction::DiscardData
        } else {
            BackpressureAction::Retry
        }
    }
}

/// One process's view of the bus: its iceoryx2 node under the run's prefix.
pub struct Bus {
    node: Node<Ipc>,
    prefix: String,
    /// Raised by the lossless backpressure handler when a stuck queue belongs to a dead node.
    dead_receiver: Arc<AtomicBool>,
    /// A termination request the lossless backpressure handler consumed.
    terminate: Arc<AtomicBool>,
}

impl Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("node", self.node.name())
            .field("prefix", &self.prefix)
            .finish()
    }
}

impl Bus {
    /// Creates the node `name` under `prefix`. Signals: the node catches SIGINT/SIGTERM so that
    /// [`Bus::termination_requested`] can end loops cleanly.
    pub fn new(name: &str, prefix: &str) -> Result<Bus, BusError> {
        quiet_logging();
        let config = config_for(prefix)?;
        let node_name = NodeName::new(name).map_err(|e| BusError::Node {
            name: name.into(),
            detail: format!("{e:?}"),
        })?;
        let node = retry_transient(|| {
            NodeBuilder::new()
                .name(&node_name)
                .config(&config)
                .create::<Ipc>()
        })
        .map_err(|e| BusError::Node {
            name: name.into(),
            detail: format!("{e:?}"),
        })?;
        let bus = Bus {
            node,
            prefix: prefix.to_string(),
            dead_receiver: Arc::new(AtomicBool::new(false)),
            terminate: Arc::new(AtomicBool::new(false)),
        };
        // Installs the signal handlers now rather than at the first wait.
        let _ = bus.node.wait(Duration::ZERO);
        Ok(bus)
    }

    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    pub fn config(&self) -> &Config {
        self.node.config()
    }

    /// True once after SIGINT or SIGTERM arrived (the flag is consumed). Costs a mutex and a
    /// `nanosleep(0)`: call it between steps at most every millisecond or so.
    pub fn termination_requested(&self) -> bool {
        self.terminate.swap(false, Ordering::Relaxed) || self.node.wait(Duration::ZERO).is_err()
    }

    /// Whether the lossless backpressure handler gave up a sample because SIGINT/SIGTERM
    /// arrived (without consuming the request, unlike [`Bus::termination_requested`]).
    pub fn termination_pending(&self) -> bool {
        self.terminate.load(Ordering::Relaxed)
    }

    fn open_err(&self, service: &str, e: impl Debug) -> BusError {
        let text = format!("{e:?}");
        // Publish-subscribe says `IncompatibleTypes`, request-response
        // `IncompatibleRequestOrResponseType`.
        let hint = if text.contains("IncompatibleTypes")
            || text.contains("IncompatibleRequestOrResponseType")
        {
            " — a process built with other message types (another version?) holds this service; \
             run it under another prefix or rebuild it"
        } else if text.contains("DoesNotSupport") || text.contains("IncompatibleOverflowBehavior") {
            " — the service was created with other settings (another version, or a scene with \
             another particle count still attached); stop the processes on this prefix or use \
             another prefix"
        } else {
            ""
        };
        BusError::Open {
            service: service.into(),
            prefix: self.prefix.clone(),
            detail: format!("{text}{hint}"),
        }
    }

    pub fn port_err(&self, service: &str, e: impl Debug) -> BusError {
        BusError::Port {
            service: service.into(),
            prefix: self.prefix.clone(),
            detail: format!("{e:?}"),
        }
    }

    fn name(service: &str) -> ServiceName {
        ServiceName::new(service).expect("service names in `names` are valid")
    }

    /// The states service for N particles (every process passes the N of the scene).
    pub fn states(&self, particle_count: usize) -> Result<StatesService, BusError> {
        self.particle_stream(names::STATES, particle_count)
    }

    /// The publisher of the states service: lossless paces the simulation by its slowest
    /// subscriber; otherwise a full queue drops the new sample for its subscriber, unless
    /// that one asked for lossless delivery ([`Bus::states_subscriber_lossless`]).
    pub fn states_publisher(
        &self,
        service: &StatesService,
        particle_count: usize,
        lossless: bool,
    ) -> Result<StatesPublisher, BusError> {
        self.particle_publisher(names::STATES, service, particle_count, lossless)
    }

    /// A subscriber with the longest queue the service allows.
    pub fn states_subscriber(&self, service: &StatesService) -> Result<StatesSubscriber, BusError> {
        self.particle_subscriber(names::STATES, service, false)
    }

    /// A subscriber for which even the default publisher waits when its queue is full: it
    /// sees every sample and paces the simulation (the analysis of `control-cli launch`).
    pub fn states_subscriber_lossless(
        &self,
        service: &StatesService,
    ) -> Result<StatesSubscriber, BusError> {
        self.particle_subscriber(names::STATES, service, true)
    }

    /// The rotation service of a scene with rotation, for N particles: the settings of the
    /// states service, so that a lossless subscriber of both is paced the same on both
    /// (its rotation queue is as long as its states queue and emptied as fast, so a
    /// publisher waiting on one never waits for the other).
    pub fn rotation(&self, particle_count: usize) -> Result<RotationService, BusError> {
        self.particle_stream(names::ROTATION, particle_count)
    }

    /// The publisher of the rotation service, with the backpressure of
    /// [`Bus::states_publisher`] (`lossless` the same as there).
    pub fn rotation_publisher(
        &self,
        service: &RotationService,
        particle_count: usize,
        lossless: bool,
    ) -> Result<RotationPublisher, BusError> {
        self.particle_publisher(names::ROTATION, service, particle_count, lossless)
    }

    /// A subscriber of the rotation service; `lossless` as [`Bus::states_subscriber_lossless`]
    /// (a node that follows both services losslessly subscribes to this one first, so
    /// that every states sample it receives has its rotation sent to it too).
    pub fn rotation_subscriber(
        &self,
        service: &RotationService,
        lossless: bool,
    ) -> Result<RotationSubscriber, BusError> {
        self.particle_subscriber(names::ROTATION, service, lossless)
    }

    /// A service of one `T` per particle with the step's header (states, rotation): one
    /// publisher, no history, no safe overflow, the queue of [`state_queue_len`].
    fn particle_stream<T: Debug + ZeroCopySend + Send + 'static>(
        &self,
        service: &str,
        particle_count: usize,
    ) -> Result<publish_subscribe::PortFactory<Ipc, [T], StepHeader>, BusError> {
        let name = Self::name(service);
        retry_transient(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<[T]>()
                .user_header::<StepHeader>()
                .enable_safe_overflow(false)
                .history_size(0)
                .subscriber_max_buffer_size(state_queue_len(particle_count))
                .subscriber_max_borrowed_samples(2)
                .max_publishers(1)
                .max_subscribers(MAX_STATE_SUBSCRIBERS)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
        .map_err(|e| self.open_err(service, e))
    }

    /// The publisher of a [`Bus::particle_stream`]: lossless waits for every subscriber;
    /// otherwise only for those whose port is named [`LOSSLESS_SUBSCRIBER`].
    fn particle_publisher<T: Debug + ZeroCopySend + Send + 'static>(
        &self,
        service_name: &str,
        service: &publish_subscribe::PortFactory<Ipc, [T], StepHeader>,
        particle_count: usize,
        lossless: bool,
    ) -> Result<Publisher<Ipc, [T], StepHeader>, BusError> {
        let (strategy, paced) = if lossless {
            (BackpressureStrategy::RetryUntilDelivered, Paced::All)
        } else {
            (
                BackpressureStrategy::DiscardData,
                Paced::Named {
                    lookup: lossless_lookup(
                        self.particle_stream::<T>(service_name, particle_count)?,
                    ),
                    known: Default::default(),
                },
            )
        };
        service
            .publisher_builder()
            .initial_max_slice_len(particle_count.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .backpressure_strategy(strategy)
            .set_backpressure_handler(lossless_handler(
                self.config().clone(),
                self.dead_receiver.clone(),
                self.terminate.clone(),
                paced,
            ))
            .create()
            .map_err(|e| {
                let text = format!("{e:?}");
                let hint = if text.contains("ExceedsMaxSupportedPublishers") {
                    format!("{text}: another simulation already publishes on this prefix; stop it or give this run its own prefix (--prefix or {PREFIX_ENV})")
                } else {
                    text
                };
                self.port_err(service_name, hint)
            })
    }

    /// A subscriber of a [`Bus::particle_stream`] with the longest queue the service
    /// allows; `lossless` names its port so that every publisher waits for it.
    fn particle_subscriber<T: Debug + ZeroCopySend + Send + 'static>(
        &self,
        service_name: &str,
        service: &publish_subscribe::PortFactory<Ipc, [T], StepHeader>,
        lossless: bool,
    ) -> Result<Subscriber<Ipc, [T], StepHeader>, BusError> {
        let builder = service.subscriber_builder();
        let created = if lossless {
            let name = iceoryx2::prelude::PortName::new(LOSSLESS_SUBSCRIBER)
                .expect("LOSSLESS_SUBSCRIBER is a valid port name");
            builder.name(&name).create()
        } else {
            builder.create()
        };
        created.map_err(|e| self.port_err(service_name, e))
    }

    pub fn scene(&self) -> Result<SceneService, BusError> {
        self.scene_bytes(names::SCENE)
    }

    /// The JSON twin of [`Bus::scene`], with the same settings (a byte slice, newest only).
    pub fn scene_json(&self) -> Result<SceneService, BusError> {
        self.scene_bytes(names::SCENE_JSON)
    }

    /// A byte-slice service that keeps only its newest sample for late subscribers.
    fn scene_bytes(&self, service: &str) -> Result<SceneService, BusError> {
        let name = Self::name(service);
        retry_transient(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<[u8]>()
                .enable_safe_overflow(true)
                .history_size(1)
                .subscriber_max_buffer_size(1)
                .max_publishers(1)
                .max_subscribers(16)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
        .map_err(|e| self.open_err(service, e))
    }

    pub fn results(&self) -> Result<ResultsService, BusError> {
        let name = Self::name(names::RESULTS);
        retry_transient(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<CycleReport>()
                .enable_safe_overflow(true)
                .history_size(16)
                .subscriber_max_buffer_size(256)
                .max_publishers(8)
                .max_subscribers(16)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
        .map_err(|e| self.open_err(names::RESULTS, e))
    }

    /// See [`RunEnd`]: newest only, never blocks the simulation.
    pub fn run_end(&self) -> Result<RunEndService, BusError> {
        let name = Self::name(names::RUN_END);
        retry_transient(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<RunEnd>()
                .enable_safe_overflow(true)
                .history_size(1)
                .subscriber_max_buffer_size(1)
                .max_publishers(2)
                .max_subscribers(16)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
        .map_err(|e| self.open_err(names::RUN_END, e))
    }

    /// The control service; one server (the simulation) at most, so a second simulation on
    /// the same prefix is refused when it tries to serve.
    pub fn control(&self) -> Result<ControlService, BusError> {
        let name = Self::name(names::CONTROL);
        retry_transient(|| {
            self.node
                .service_builder(&name)
                .request_response::<ControlRequest, ControlReply>()
                .max_servers(1)
                .max_clients(16)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
        .map_err(|e| self.open_err(names::CONTROL, e))
    }

    /// Opens the control service only if a simulation created it (clients use this, so that
    /// asking for status does not leave an empty service behind).
    pub fn control_if_running(&self) -> Result<Option<ControlService>, BusError> {
        let name = Self::name(names::CONTROL);
        match retry_transient(|| {
            self.node
                .service_builder(&name)
                .request_response::<ControlRequest, ControlReply>()
                .max_servers(1)
                .max_clients(16)
                .max_nodes(MAX_NODES)
                .open()
        }) {
            Ok(s) => Ok(Some(s)),
            Err(e) if format!("{e:?}").contains("DoesNotExist") => Ok(None),
            Err(e) => Err(self.open_err(names::CONTROL, e)),
        }
    }

    pub fn wake(&self) -> Result<WakeService, BusError> {
        let name = Self::name(names::WAKE);
        retry_transient(|| {
            self.node
                .service_builder(&name)
                .event()
                .max_notifiers(4)
                .max_listeners(16)
                .max_nodes(MAX_NODES)
                .event_id_max_value(16)
                .notifier_created_event(events::PUBLISHER_CREATED)
                .notifier_dropped_event(events::PUBLISHER_DROPPED)
                .notifier_dead_event(events::PUBLISHER_DEAD)
                .open_or_create()
        })
        .map_err(|e| self.open_err(names::WAKE, e))
    }

    /// Cleans up dead nodes if the lossless publisher found a queue of a dead one stuck.
    pub fn cleanup_if_a_receiver_died(&self) -> u64 {
        if self.dead_receiver.swap(false, Ordering::Relaxed) {
            self.cleanup_dead_nodes()
        } else {
            0
        }
    }

    /// Removes the stale resources of dead nodes under this prefix; returns how many.
    /// (iceoryx2 does it on node creation too, but a long-lived node must ask.)
    pub fn cleanup_dead_nodes(&self) -> u64 {
        let cleaned = self.node.try_cleanup_dead_nodes().cleanups;
        cleaned + remove_dead_nodes_without_details(self.config()) as u64
    }
}

/// Whether iceoryx2 made the file `name` for exactly `prefix`, not for a longer prefix that
/// starts with it (`h3_` must not take the files of a live `h3_live_` run). iceoryx2 puts
/// one of three things right after the prefix: a 40-digit hex hash (services, segments,
/// the global management), a long decimal id (nodes, ports) or `node.` (a node's details).
fn belongs_to_prefix(name: &str, prefix: &str) -> bool {
    let Some(rest) = name.strip_prefix(prefix) else {
        return false;
    };
    let ends_a_field = |tail: &str| tail.is_empty() || tail.starts_with(['_', '.']);
    let hex = rest
        .bytes()
        .take_while(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(b))
        .count();
    let digits = rest.bytes().take_while(u8::is_ascii_digit).count();
    (hex == 40 && ends_a_field(&rest[40..]))
        || (digits >= 16 && ends_a_field(&rest[digits..]))
        || rest.starts_with("node.")
}

/// Removes every file of `prefix` from shared memory and from iceoryx2's root directory
/// (`/tmp/iceoryx2`), e.g. the global management segment a node leaves behind; the files of
/// other prefixes, also of longer ones that start with this one, stay. Only for a
/// prefix no live process uses (tests, `control-cli clean`): deleting the files of a live
/// service corrupts it. Returns how many entries were removed.
pub fn remove_prefix_files(prefix: &str) -> std::io::Result<usize> {
    if prefix.is_empty() {
        return Ok(0);
    }
    let config = config_for(prefix).map_err(|e| std::io::Error::other(e.to_string()))?;
    let root = std::path::PathBuf::from(config.global.root_path().to_string());
    let mut removed = 0;
    fn walk(
        dir: &std::path::Path,
        prefix: &str,
        depth: usize,
        removed: &mut usize,
    ) -> std::io::Result<()> {
        let entries = match std::fs::read_dir(dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(e),
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let matches = belongs_to_prefix(&entry.file_name().to_string_lossy(), prefix);
            let is_dir = entry.file_type().map(|t| t.is_dir()).unwrap_or(false);
            if matches {
                let r = if is_dir {
                    std::fs::remove_dir_all(&path)
                } else {
                    std::fs::remove_file(&path)
                };
                if r.is_ok() {
                    *removed += 1;
                }
            } else if is_dir {
                let before = *removed;
                walk(&path, prefix, depth + 1, removed)?;
                // A node's folder (named by its id, not the prefix) emptied by us goes too;
                // iceoryx2's own folders (`nodes`, `services`) stay.
                if *removed > before && depth >= 1 {
                    let _ = std::fs::remove_dir(&path);
                }
            }
        }
        Ok(())
    }
    walk(std::path::Path::new("/dev/shm"), prefix, 0, &mut removed)?;
    walk(&root, prefix, 0, &mut removed)?;
    Ok(removed)
}

/// Removes what the dead nodes of `prefix` left behind (their ports, their place in the
/// services, their monitor files), so that `node list` no longer shows them and a new run
/// starts clean. Live nodes are not touched. Returns how many dead nodes were removed.
pub fn remove_dead_nodes(prefix: &str) -> Result<usize, BusError> {
    quiet_logging();
    let config = config_for(prefix)?;
    let mut dead = Vec::new();
    Node::<Ipc>::list(&config, |n| {
        if let NodeState::Dead(view) = n {
            dead.push(view);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Open {
        service: "<node list>".into(),
        prefix: prefix.into(),
        detail: format!("{e:?}"),
    })?;
    let mut removed = 0;
    for view in dead {
        use iceoryx2::node::NodeView;
        if view.details().is_some() && view.try_remove_stale_resources().is_ok() {
            removed += 1;
        }
    }
    Ok(removed + remove_dead_nodes_without_details(&config))
}

/// A process killed while its node was being created leaves a monitor without details (the
/// `pid 0 dead` rows of `node list`). iceoryx2 cleans such a node up under its *global*
/// configuration, whose prefix is not ours, so it never goes away by itself. It cannot have
/// opened a service yet (that needs a finished node), so its files are only the monitor and
/// its details folder: remove them here.
fn remove_dead_nodes_without_details(config: &Config) -> usize {
    use iceoryx2::node::NodeView;
    let mut orphans = Vec::new();
    let _ = Node::<Ipc>::list(config, |n| {
        if let NodeState::Dead(view) = &n {
            if view.details().is_none() {
                orphans.push(view.id().value());
            }
        }
        CallbackProgression::Continue
    });
    if orphans.is_empty() {
        return 0;
    }
    let prefix = config.global.prefix.to_string();
    let nodes = std::path::PathBuf::from(config.global.node_dir().to_string());
    let mut removed = 0;
    for id in orphans {
        let id = id.to_string();
        let mut any = false;
        for suffix in [
            "node_monitor",
            "node_monitor_context",
            "node_monitor_owner_lock",
        ] {
            any |= std::fs::remove_file(nodes.join(format!("{prefix}{id}.{suffix}"))).is_ok();
        }
        let dir = nodes.join(&id);
        if let Ok(entries) = std::fs::read_dir(&dir) {
            for e in entries.flatten() {
                if belongs_to_prefix(&e.file_name().to_string_lossy(), &prefix) {
                    any |= std::fs::remove_file(e.path()).is_ok();
                }
            }
            let _ = std::fs::remove_dir(&dir);
        }
        removed += usize::from(any);
    }
    removed
}

/// A node seen on the bus.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeInfo {
    pub name: String,
    pub pid: i32,
    pub executable: String,
    /// `alive`, `dead`, `inaccessible` or `undefined`.
    pub state: &'static str,
}

/// Every node under `prefix`, alive or dead.
pub fn list_nodes(prefix: &str) -> Result<Vec<NodeInfo>, BusError> {
    use iceoryx2::node::NodeView;
    quiet_logging();
    let config = config_for(prefix)?;
    let mut out = Vec::new();
    let describe = |view: &dyn NodeView, state: &'static str| match view.details() {
        Some(d) => NodeInfo {
            name: d.name().to_string(),
            pid: d.process_id().value(),
            executable: d.executable().to_string(),
            state,
        },
        None => NodeInfo {
            name: String::new(),
            pid: 0,
            executable: String::new(),
            state,
        },
    };
    Node::<Ipc>::list(&config, |n| {
        out.push(match &n {
            NodeState::Alive(v) => describe(v, "alive"),
            NodeState::Dead(v) => describe(v, "dead"),
            NodeState::Inaccessible(_) => NodeInfo {
                name: String::new(),
                pid: 0,
                executable: String::new(),
                state: "inaccessible",
            },
            NodeState::Undefined(_) => NodeInfo {
                name: String::new(),
                pid: 0,
                executable: String::new(),
                state: "undefined",
            },
        });
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Open {
        service: "<node list>".into(),
        prefix: prefix.into(),
        detail: format!("{e:?}"),
    })?;
    Ok(out)
}

/// A service seen on the bus.
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceInfo {
    pub name: String,
    /// `publish_subscribe`, `request_response`, `event`, `blackboard`.
    pub pattern: String,
    /// Payload (and header) type names, e.g. `granular.ParticleState.v1`.
    pub types: String,
    /// The nodes that have the service open, e.g. `sim-node, analysis-node`.
    pub ports: String,
}

/// Every service under `prefix`.
pub fn list_services(prefix: &str) -> Result<Vec<ServiceInfo>, BusError> {
    use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as Mp;
    quiet_logging();
    let config = config_for(prefix)?;
    let mut out = Vec::new();
    Ipc::list(&config, |s| {
        let st = &s.static_details;
        let (pattern, types) = match st.messaging_pattern() {
            Mp::PublishSubscribe(p) => {
                let d = p.message_type_details();
                (
                    "publish_subscribe",
                    format!(
                        "{} + header {}",
                        d.payload.type_name(),
                        d.user_header.type_name()
                    ),
                )
            }
            Mp::RequestResponse(p) => (
                "request_response",
                format!(
                    "{} -> {}",
                    p.request_message_type_details().payload.type_name(),
                    p.response_message_type_details().payload.type_name()
                ),
            ),
            Mp::Event(_) => ("event", String::new()),
            Mp::Blackboard(_) => ("blackboard", String::new()),
            _ => ("other", String::new()),
        };
        let ports = match &s.dynamic_details {
            Some(d) => {
                use iceoryx2::node::NodeView;
                let names: Vec<String> = d
                    .nodes
                    .iter()
                    .map(|n| match n {
                        NodeState::Alive(v) => v.details().as_ref().map(|d| d.name().to_string()),
                        NodeState::Dead(v) => {
                            v.details().as_ref().map(|d| format!("{} (dead)", d.name()))
                        }
                        _ => None,
                    })
                    .map(|n| n.unwrap_or_else(|| "?".into()))
                    .collect();
                names.join(", ")
            }
            None => String::new(),
        };
        out.push(ServiceInfo {
            name: st.name().to_string(),
            pattern: pattern.to_string(),
            types,
            ports,
        });
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Open {
        service: "<service list>".into(),
        prefix: prefix.into(),
        detail: format!("{e:?}"),
    })?;
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The analysis node stops cleanly when iceoryx2 reports an interrupted open (a clean-clone
    /// CI run once failed the signals test on exactly this detail).
    #[test]
    fn an_interrupted_open_is_a_stop_request() {
        let open = |detail: &str| BusError::Open {
            service: "granular/states".into(),
            prefix: "p_".into(),
            detail: detail.into(),
        };
        assert!(open("PublishSubscribeOpenError(Interrupt)").is_interrupted());
        assert!(open("PublishSubscribeOpenError::Interrupt").is_interrupted());
        assert!(!open("PublishSubscribeOpenError(DoesNotExist)").is_interrupted());
        assert!(!open("PublishSubscribeOpenError(IncompatibleTypes) — a process built with other message types").is_interrupted());
        assert!(!BusError::BadPrefix("a b".into()).is_interrupted());
    }

    #[test]
    fn a_prefix_owns_only_its_own_files() {
        let hash = "0354a209029e7d094a819e2d4030ea331e6caaf0";
        let p = "h3_";
        assert!(belongs_to_prefix(
            &format!("{p}{hash}_158456684721626498035120865826.data"),
            p
        ));
        assert!(belongs_to_prefix(&format!("{p}{hash}.service"), p));
        assert!(belongs_to_prefix(
            &format!("{p}{hash}_node.0_10_0.global_mgmt"),
            p
        ));
        assert!(belongs_to_prefix(
            &format!("{p}359697313113763343237665.node_monitor"),
            p
        ));
        assert!(belongs_to_prefix(&format!("{p}node.details"), p));
        assert!(!belongs_to_prefix(&format!("{p}live_{hash}.service"), p));
        assert!(!belongs_to_prefix(&format!("{p}live_node.details"), p));
        assert!(!belongs_to_prefix(&format!("{p}0_tag_{hash}.service"), p));
        assert!(!belongs_to_prefix(&format!("x{p}{hash}.service"), p));
    }

    #[test]
    fn prefixes_are_checked_before_iceoryx2_sees_them() {
        for good in ["granular_", "a", "run-1.b_", &"p".repeat(MAX_PREFIX_LEN)] {
            assert!(validate_prefix(good).is_ok(), "{good}");
        }
        let long = "p".repeat(200);
        for bad in ["", "a b", "a/b", "é_", ".", "..", "x\0", &long, "tab\t"] {
            assert!(validate_prefix(bad).is_err(), "{bad:?}");
            assert!(config_for(bad).is_err(), "{bad:?}");
        }
        assert!(remove_prefix_files(&long).is_err());
    }

    fn prefix(tag: &str) -> String {
        format!("granular_unit_{}_{tag}_", std::process::id())
    }

    /// Removes the prefix's files when the test ends, after its nodes are gone.
    struct Clean(String);
    impl Drop for Clean {
        fn drop(&mut self) {
            let _ = remove_prefix_files(&self.0);
        }
    }

    #[test]
    fn queue_length_follows_the_sample_size() {
        assert_eq!(state_queue_len(200), 1024);
        assert_eq!(state_queue_len(100_000), 4);
        assert!(state_queue_len(10_000) > 16);
    }

    /// The 0.10 API as we use it: a slice with a user header, growing past the first length.
    #[test]
    fn states_round_trip_and_grow() {
        let _clean = Clean(prefix("states"));
        let bus = Bus::new("unit", &prefix("states")).unwrap();
        let service = bus.states(3).unwrap();
        let publisher = bus.states_publisher(&service, 3, false).unwrap();
        let subscriber = bus.states_subscriber(&service).unwrap();
        for n in [3usize, 5000] {
            let mut sample = publisher.loan_slice_uninit(n).unwrap();
            sample.user_header_mut().step = n as u64;
            let sample = sample.write_from_fn(|i| ParticleState {
                x: i as f64,
                ..Default::default()
            });
            sample.send().unwrap();
            let got = subscriber.receive().unwrap().expect("a sample");
            assert_eq!(got.user_header().step, n as u64);
            assert_eq!(got.payload().len(), n);
            assert_eq!(got.payload()[n - 1].x, (n - 1) as f64);
        }
    }

    /// Another layout on the same name is refused at open, with a message that says so.
    #[test]
    fn another_layout_is_refused_at_open() {
        let _clean = Clean(prefix("layout"));
        let bus = Bus::new("unit", &prefix("layout")).unwrap();
        let _states = bus.states(10).unwrap();
        let other = bus
            .node()
            .service_builder(&ServiceName::new(names::STATES).unwrap())
            .publish_subscribe::<[u64]>()
            .open_or_create();
        assert!(format!("{:?}", other.err()).contains("IncompatibleTypes"));
        let err = bus.open_err(
            names::STATES,
            "PublishSubscribeOpenError(IncompatibleTypes)",
        );
        assert!(err.to_string().contains("another version"), "{err}");
    }

    #[test]
    fn control_round_trip() {
        use crate::control::Command;
        let _clean = Clean(prefix("control"));
        let bus = Bus::new("unit", &prefix("control")).unwrap();
        assert!(bus.control_if_running().unwrap().is_none());
        let service = bus.control().unwrap();
        let server = service.server_builder().create().unwrap();
        let client = service.client_builder().create().unwrap();
        let pending = client
            .send_copy(ControlRequest::new(Command::SetFrequency, 60.0))
            .unwrap();
        let request = loop {
            if let Some(r) = server.receive().unwrap() {
                break r;
            }
        };
        assert_eq!(request.payload().value, 60.0);
        let mut reply = ControlReply {
            effective_step: 42,
            ..Default::default()
        };
        reply.set_reason("fine");
        request.send_copy(reply).unwrap();
        let got = loop {
            if let Some(r) = pending.receive().unwrap() {
                break *r.payload();
            }
        };
        assert_eq!(got.effective_step, 42);
        assert_eq!(got.reason(), "fine");
        let names: Vec<String> = list_services(bus.prefix())
            .unwrap()
            .into_iter()
            .map(|s| s.name)
            .collect();
        assert!(names.contains(&names::CONTROL.to_string()), "{names:?}");
        assert!(list_nodes(bus.prefix())
            .unwrap()
            .iter()
            .any(|n| n.name == "unit" && n.state == "alive"));
    }
}
