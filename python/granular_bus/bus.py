"""The bus as the Rust nodes see it: service names, settings and the ports a Python process
needs, mirroring ``msgs/src/bus.rs``.

iceoryx2 checks at open time that every process asks for the same service properties
(payload type name, size and alignment, overflow behaviour, limits), whoever created the
service. Every service is therefore opened here, once, with the values of ``msgs/src/bus.rs``;
``tests/tests/python.rs`` compares them with the Rust constants.
"""

import ctypes
import json
import os
import time
from typing import Iterator, List, Optional

import iceoryx2 as iox2
import numpy as np

from .wire import (
    PARTICLE_DTYPE,
    ROTATION_DTYPE,
    ControlReply,
    ControlRequest,
    CycleReport,
    ParticleState,
    RotationState,
    RunEnd,
    StepHeader,
)

__all__ = [
    "PREFIX_ENV",
    "DEFAULT_PREFIX",
    "names",
    "events",
    "MAX_STATE_SUBSCRIBERS",
    "MAX_NODES",
    "SUBSCRIBER_QUEUE_BYTES",
    "SCENE_JSON_FORMAT",
    "state_queue_len",
    "resolve_prefix",
    "BusError",
    "Bus",
    "Scene",
    "StatesSample",
    "StatesSubscriber",
    "RotationSample",
    "RotationSubscriber",
    "CopySubscriber",
]

#: Environment variable holding the iceoryx2 prefix of a run (as for the Rust nodes).
PREFIX_ENV = "GRANULAR_IOX2_PREFIX"
DEFAULT_PREFIX = "granular_"

#: Format tag of the JSON scene document (``sim-node/src/node/scene_json.rs``).
SCENE_JSON_FORMAT = "granular.SceneJson.v1"


class names:
    """Service names (``msgs::bus::names``)."""

    STATES = "granular/states"
    #: ``[RotationState]`` with the states' :class:`StepHeader`, sent just before the states
    #: sample of the same sequence number; only a scene with rotation publishes it
    #: (:attr:`Scene.rotates`).
    ROTATION = "granular/states/rotation"
    SCENE = "granular/scene"
    SCENE_JSON = "granular/scene/json"
    CONTROL = "granular/control"
    RESULTS = "granular/results"
    WAKE = "granular/states/wake"
    RUN_END = "granular/states/end"


class events:
    """Event ids on :attr:`names.WAKE` (``msgs::bus::events``)."""

    SAMPLES = 1
    PUBLISHER_CREATED = 2
    PUBLISHER_DROPPED = 3
    PUBLISHER_DEAD = 4
    END_OF_RUN = 5


MAX_STATE_SUBSCRIBERS = 8
MAX_NODES = 32
SUBSCRIBER_QUEUE_BYTES = 16 << 20


def state_queue_len(particle_count: int) -> int:
    """Queue length of a states subscriber for N particles (``msgs::bus::state_queue_len``);
    part of the states service's properties, so every opener must use the same N."""
    sample_bytes = max(max(particle_count, 1) * ctypes.sizeof(ParticleState), 1)
    return min(max(SUBSCRIBER_QUEUE_BYTES // sample_bytes, 4), 1024)


def resolve_prefix(prefix: Optional[str] = None) -> str:
    """The prefix given, else ``$GRANULAR_IOX2_PREFIX``, else ``granular_``."""
    if prefix is not None:
        return prefix
    return os.environ.get(PREFIX_ENV, DEFAULT_PREFIX)


class BusError(RuntimeError):
    """Something on the bus failed; the message says what and how to get on."""


# Failures iceoryx2 documents as transient: another process is creating, removing or
# cleaning up the same service (``msgs::bus::retry_transient``).
_TRANSIENT = (
    "InternalFailure",
    "ServiceInCorruptedState",
    "HangsInCreation",
    "IsBeingCreatedByAnotherInstance",
    "SystemInFlux",
    "IsMarkedForDestruction",
    "AlreadyExists",
)


def _retry_transient(open_service, service: str, prefix: str):
    delay = 0.005
    for attempt in range(13):
        try:
            return open_service()
        except Exception as e:  # the bindings raise one class per error enum
            text = f"{type(e).__name__}: {e}"
            if attempt == 12 or not any(t in text for t in _TRANSIENT):
                hint = ""
                if "Incompatible" in text:
                    hint = (
                        " — a process built with other message types or settings holds this"
                        " service (another version?); use another prefix or update granular_bus"
                    )
                raise BusError(
                    f"cannot open the service `{service}` (prefix `{prefix}`): {text}{hint}"
                ) from e
        time.sleep(delay)
        delay = min(delay * 2, 0.2)
    raise AssertionError("unreachable")


def _service_name(name: str):
    return iox2.ServiceName.new(name)


class Scene:
    """The scene of the run as published on :attr:`names.SCENE_JSON`.

    ``keys`` holds the scene file's sections after ``--set`` overrides (``keys["run"]
    ["relax_cycles"]``); the attributes are the derived values the simulation itself uses.
    """

    def __init__(self, document: dict):
        if document.get("format") != SCENE_JSON_FORMAT:
            raise BusError(
                f"the scene document has format {document.get('format')!r}, this package reads"
                f" {SCENE_JSON_FORMAT!r}; update granular_bus to match the simulation"
            )
        self.document = document
        self.keys: dict = document["scene"]
        d = document["derived"]
        self.scene_id: int = d["scene_id"]
        self.particle_count: int = d["particle_count"]
        #: d0 and the box width L, m.
        self.d0: float = d["d0_m"]
        self.width: float = d["width_m"]
        #: A0, m.
        self.amplitude: float = d["amplitude_m"]
        self.time_step: float = d["time_step_s"]
        self.gravity: float = d["gravity_m_s2"]
        #: ``"periodic"`` or ``"walls"``.
        self.sides: str = d["sides"]
        self.relax_cycles: int = d["relax_cycles"]
        self.measure_cycles: int = d["measure_cycles"]
        #: Whether the disks rotate (a Coulomb law, docs/model.md §9): the run then
        #: publishes :attr:`names.ROTATION` (read it with :meth:`Bus.rotation`).
        self.rotates: bool = d.get("rotates", False)

    @property
    def name(self) -> str:
        return self.keys.get("scene", {}).get("name", "")

    def __repr__(self) -> str:
        return (
            f"Scene({self.name!r}, N={self.particle_count}, L={self.width} m,"
            f" d0={self.d0} m, {self.sides})"
        )


def _slice_view(sample, header: StepHeader, dtype: np.dtype, what: str) -> np.ndarray:
    """A read-only numpy view of a sample's slice of one element per particle."""
    n = int(header.particle_count)
    # The bindings' `payload().len()` counts bytes (9600 for 200 particles), not
    # particles: the count is the header's, checked against iceoryx2's own element count.
    elements = sample.header.number_of_elements
    if n != elements or n * dtype.itemsize > sample.payload().len():
        raise BusError(
            f"a {what} sample claims {n} particles but carries {elements};"
            " the publisher speaks another layout"
        )
    buffer = (ctypes.c_uint8 * (n * dtype.itemsize)).from_address(sample.payload_ptr)
    view = np.frombuffer(buffer, dtype=dtype, count=n)
    view.flags.writeable = False
    return view


class _SliceSample:
    """A received sample of one record per particle: a copy of its :class:`StepHeader` and a
    zero-copy numpy view (the attribute ``_field``) of its records in shared memory, valid
    until :meth:`release` (or the end of a ``with`` block)."""

    __slots__ = ("header", "_sample")
    _field = ""
    _dtype = None
    _what = ""

    def __init__(self, sample):
        self._sample = sample
        # A copy: the header is small and often kept after the sample is released.
        self.header: StepHeader = StepHeader.from_buffer_copy(sample.user_header().contents)
        setattr(self, self._field, _slice_view(sample, self.header, self._dtype, self._what))

    def release(self) -> None:
        """Hands the sample back to the publisher; the view must not be used afterwards."""
        if self._sample is not None:
            setattr(self, self._field, None)
            self._sample.delete()
            self._sample = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.release()


class StatesSample(_SliceSample):
    """One received states sample: a copy of its :class:`StepHeader` and a zero-copy numpy
    view of its particles in shared memory.

    The view is valid until :meth:`release` (or the end of a ``with`` block); keep data
    beyond that with ``particles.copy()``. A subscriber may hold at most two samples at
    once (``subscriber_max_borrowed_samples``), so release each one promptly.
    """

    __slots__ = ("particles",)
    _field = "particles"
    _dtype = PARTICLE_DTYPE
    _what = "states"


class RotationSample(_SliceSample):
    """One received rotation sample: a copy of its :class:`StepHeader` (the same as the
    states sample of that step, ``sequence`` included) and a zero-copy numpy view of every
    disk's ω (``rotations["omega"]``, rad/s) and θ (``rotations["angle"]``, rad) in id
    order. Valid until :meth:`release`, as a :class:`StatesSample`."""

    __slots__ = ("rotations",)
    _field = "rotations"
    _dtype = ROTATION_DTYPE
    _what = "rotation"


class StatesSubscriber:
    """A subscriber to :attr:`names.STATES`; :meth:`receive` returns a :class:`StatesSample`."""

    _sample_type = StatesSample

    def __init__(self, port):
        self._port = port

    def receive(self):
        sample = self._port.receive()
        return None if sample is None else self._sample_type(sample)

    def drain(self) -> Iterator[StatesSample]:
        """Every sample waiting now, each released when the loop moves on."""
        while True:
            sample = self.receive()
            if sample is None:
                return
            try:
                yield sample
            finally:
                sample.release()

    def close(self) -> None:
        self._port.delete()


class RotationSubscriber(StatesSubscriber):
    """A subscriber to :attr:`names.ROTATION`; :meth:`receive` returns a
    :class:`RotationSample`. Match it to the states by ``header.sequence``: a rotation
    sample is sent just before the states sample of the same sequence."""

    _sample_type = RotationSample


class CopySubscriber:
    """A subscriber to a service of small fixed-size messages; :meth:`receive` returns a
    copy of the next one, or ``None``."""

    def __init__(self, port, structure):
        self._port = port
        self._structure = structure

    def receive(self):
        sample = self._port.receive()
        if sample is None:
            return None
        value = self._structure.from_buffer_copy(sample.payload().contents)
        sample.delete()
        return value

    def drain(self) -> list:
        """Every message waiting now."""
        out = []
        while True:
            value = self.receive()
            if value is None:
                return out
            out.append(value)

    def close(self) -> None:
        self._port.delete()


class Bus:
    """A Python process's node on the bus of one prefix.

    >>> with Bus() as bus:
    ...     scene = bus.scene()
    ...     states = bus.states(scene.particle_count)
    """

    def __init__(
        self,
        prefix: Optional[str] = None,
        node_name: str = "python",
        iceoryx2_signal_handling: bool = False,
    ):
        """``prefix``: the run's iceoryx2 prefix (default ``$GRANULAR_IOX2_PREFIX``, else
        ``granular_``). By default Ctrl-C raises ``KeyboardInterrupt`` as usual; with
        ``iceoryx2_signal_handling`` iceoryx2 catches SIGINT/SIGTERM instead and
        :meth:`wait` reports them."""
        iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
        self.prefix = resolve_prefix(prefix)
        try:
            config = iox2.config.default()
            config.global_cfg.prefix = iox2.FileName.new(self.prefix)
        except Exception as e:
            raise BusError(
                f"the iceoryx2 prefix `{self.prefix}` is not a valid file name prefix (use"
                f" letters, digits, `_`, `-`, `.`; pass prefix= or set {PREFIX_ENV}): {e}"
            ) from e
        try:
            mode = (
                iox2.SignalHandlingMode.HandleTerminationRequests
                if iceoryx2_signal_handling
                else iox2.SignalHandlingMode.Disabled
            )
            self.node = (
                iox2.NodeBuilder.new()
                .name(iox2.NodeName.new(node_name))
                .signal_handling_mode(mode)
                .config(config)
                .create(iox2.ServiceType.Ipc)
            )
        except Exception as e:
            raise BusError(f"cannot create the iceoryx2 node `{node_name}`: {e}") from e
        self._ports: List = []
        self._services: List = []

    # -- services, with the settings of msgs/src/bus.rs -------------------------------------

    def _keep(self, service):
        self._services.append(service)
        return service

    def _port(self, port):
        self._ports.append(port)
        return port

    def _bytes_service(self, name: str):
        return self._keep(
            _retry_transient(
                lambda: self.node.service_builder(_service_name(name))
                .publish_subscribe(iox2.Slice[ctypes.c_uint8])
                .enable_safe_overflow(True)
                .history_size(1)
                .subscriber_max_buffer_size(1)
                .max_publishers(1)
                .max_subscribers(16)
                .max_nodes(MAX_NODES)
                .open_or_create(),
                name,
                self.prefix,
            )
        )

    def states_service(self, particle_count: int):
        return self._keep(
            _retry_transient(
                lambda: self.node.service_builder(_service_name(names.STATES))
                .publish_subscribe(iox2.Slice[ParticleState])
                .user_header(StepHeader)
                .enable_safe_overflow(False)
                .history_size(0)
                .subscriber_max_buffer_size(state_queue_len(particle_count))
                .subscriber_max_borrowed_samples(2)
                .max_publishers(1)
                .max_subscribers(MAX_STATE_SUBSCRIBERS)
                .max_nodes(MAX_NODES)
                .open_or_create(),
                names.STATES,
                self.prefix,
            )
        )

    def rotation_service(self, particle_count: int):
        """The rotation service: the states service's settings (``msgs::bus::Bus::rotation``)."""
        return self._keep(
            _retry_transient(
                lambda: self.node.service_builder(_service_name(names.ROTATION))
                .publish_subscribe(iox2.Slice[RotationState])
                .user_header(StepHeader)
                .enable_safe_overflow(False)
                .history_size(0)
                .subscriber_max_buffer_size(state_queue_len(particle_count))
                .subscriber_max_borrowed_samples(2)
                .max_publishers(1)
                .max_subscribers(MAX_STATE_SUBSCRIBERS)
                .max_nodes(MAX_NODES)
                .open_or_create(),
                names.ROTATION,
                self.prefix,
            )
        )

    def results_service(self):
        return self._keep(
            _retry_transient(
                lambda: self.node.service_builder(_service_name(names.RESULTS))
                .publish_subscribe(CycleReport)
                .enable_safe_overflow(True)
                .history_size(16)
                .subscriber_max_buffer_size(256)
                .max_publishers(8)
                .max_subscribers(16)
                .max_nodes(MAX_NODES)
                .open_or_create(),
                names.RESULTS,
                self.prefix,
            )
        )

    def run_end_service(self):
        return self._keep(
            _retry_transient(
                lambda: self.node.service_builder(_service_name(names.RUN_END))
                .publish_subscribe(RunEnd)
                .enable_safe_overflow(True)
                .history_size(1)
                .subscriber_max_buffer_size(1)
                .max_publishers(2)
                .max_subscribers(16)
                .max_nodes(MAX_NODES)
                .open_or_create(),
                names.RUN_END,
                self.prefix,
            )
        )

    def wake_service(self):
        return self._keep(
            _retry_transient(
                lambda: self.node.service_builder(_service_name(names.WAKE))
                .event()
                .max_notifiers(4)
                .max_listeners(16)
                .max_nodes(MAX_NODES)
                .event_id_max_value(16)
                .notifier_created_event(iox2.EventId.new(events.PUBLISHER_CREATED))
                .notifier_dropped_event(iox2.EventId.new(events.PUBLISHER_DROPPED))
                .notifier_dead_event(iox2.EventId.new(events.PUBLISHER_DEAD))
                .open_or_create(),
                names.WAKE,
                self.prefix,
            )
        )

    def control_service(self, create: bool = False):
        """The control service; opened only (clients), or also created (``create=True``)."""

        def build():
            builder = (
                self.node.service_builder(_service_name(names.CONTROL))
                .request_response(ControlRequest, ControlReply)
                .max_servers(1)
                .max_clients(16)
                .max_nodes(MAX_NODES)
            )
            return builder.open_or_create() if create else builder.open()

        return self._keep(_retry_transient(build, names.CONTROL, self.prefix))

    def open_every_service(self, particle_count: int) -> list:
        """Opens (or creates) every service of the bus with this package's settings; the
        layout test uses it to show that Python and Rust agree on all of them."""
        self._bytes_service(names.SCENE)
        self._bytes_service(names.SCENE_JSON)
        self.states_service(particle_count)
        self.rotation_service(particle_count)
        self.results_service()
        self.run_end_service()
        self.wake_service()
        self.control_service(create=True)
        return [
            names.SCENE,
            names.SCENE_JSON,
            names.STATES,
            names.ROTATION,
            names.RESULTS,
            names.RUN_END,
            names.WAKE,
            names.CONTROL,
        ]

    # -- ports ---------------------------------------------------------------------------------

    def scene(self, timeout: float = 10.0) -> Scene:
        """The running simulation's scene; waits up to ``timeout`` s for one to appear."""
        subscriber = self._bytes_service(names.SCENE_JSON).subscriber_builder().create()
        try:
            deadline = time.monotonic() + timeout
            while True:
                sample = subscriber.receive()
                if sample is not None:
                    n = sample.payload().len()
                    text = ctypes.string_at(sample.payload_ptr, n)
                    sample.delete()
                    return Scene(json.loads(text.decode("utf-8")))
                if time.monotonic() > deadline:
                    raise BusError(
                        f"no simulation published a scene on prefix `{self.prefix}` within"
                        f" {timeout} s (start one with `control-cli launch SCENE` or"
                        f" `sim-node SCENE`, or pass its prefix / set {PREFIX_ENV})"
                    )
                time.sleep(0.005)
        finally:
            subscriber.delete()

    def states(self, particle_count: int) -> StatesSubscriber:
        """A subscriber to the particle states of an N-particle run (N from :meth:`scene`)."""
        port = self.states_service(particle_count).subscriber_builder().create()
        return StatesSubscriber(self._port(port))

    def rotation(self, particle_count: int) -> RotationSubscriber:
        """A subscriber to the disks' ω and θ of an N-particle run that rotates
        (:attr:`Scene.rotates`). Create it before :meth:`states`: a states sample then never
        arrives without its rotation having been sent to this subscriber first."""
        port = self.rotation_service(particle_count).subscriber_builder().create()
        return RotationSubscriber(self._port(port))

    def results(self) -> "CopySubscriber":
        """A subscriber to the analysis nodes' per-cycle :class:`CycleReport` s (the newest
        16 arrive at once: the service keeps them as history)."""
        port = self.results_service().subscriber_builder().create()
        return CopySubscriber(self._port(port), CycleReport)

    def run_end(self) -> "CopySubscriber":
        """A subscriber to :class:`RunEnd`, published once when a run ends."""
        port = self.run_end_service().subscriber_builder().create()
        return CopySubscriber(self._port(port), RunEnd)

    def wake_listener(self):
        """A listener on :attr:`names.WAKE`: sleep in ``timed_wait`` until samples arrive or
        the publisher comes, goes or dies (ids in :class:`events`)."""
        return self._port(self.wake_service().listener_builder().create())

    def control(self, timeout: float = 5.0):
        """A client of the simulation's control service; see :class:`ControlClient`."""
        from .control import ControlClient

        return ControlClient(self, timeout)

    def wait(self, seconds: float) -> bool:
        """Sleeps; ``False`` once SIGINT or SIGTERM arrived (only with
        ``iceoryx2_signal_handling``; otherwise Python's own handlers see them)."""
        try:
            self.node.wait(iox2.Duration.from_secs_f64(seconds))
            return True
        except iox2.NodeWaitFailure:
            return False

    def close(self) -> None:
        """Releases ports, then services, then the node, so that nothing is left behind."""
        for port in reversed(self._ports):
            try:
                port.delete()
            except Exception:
                pass
        self._ports.clear()
        self._services.clear()
        self.node = None

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
