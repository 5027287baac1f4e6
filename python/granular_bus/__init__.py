"""Python subscribers and control client for the granular bed simulation's iceoryx2 bus.

>>> import granular_bus as gb
>>> with gb.Bus() as bus:                      # prefix: $GRANULAR_IOX2_PREFIX or granular_
...     scene = bus.scene()                    # L, d0, dt and the scene's keys, from JSON
...     states = bus.states(scene.particle_count)
...     for sample in states.drain():          # zero-copy numpy views, released as you go
...         vy = sample.particles["vy"]
...     print(bus.control().set_frequency(60))  # the same acknowledgement as control-cli

See README.md next to this package and examples/live_v1_v2.py.
"""

from .bus import (
    DEFAULT_PREFIX,
    MAX_NODES,
    MAX_STATE_SUBSCRIBERS,
    PREFIX_ENV,
    SUBSCRIBER_QUEUE_BYTES,
    Bus,
    BusError,
    CopySubscriber,
    RotationSample,
    RotationSubscriber,
    Scene,
    StatesSample,
    StatesSubscriber,
    events,
    names,
    resolve_prefix,
    state_queue_len,
)
from .control import ControlClient, NoAnswer, NoSimulation, OutOfRange, Reply
from .regions import Regions
from .wire import (
    PARTICLE_DTYPE,
    ROTATION_DTYPE,
    Command,
    ControlReply,
    ControlRequest,
    CycleReport,
    ReportValid,
    ParticleState,
    ReplyStatus,
    RotationState,
    RunEnd,
    RunState,
    StepHeader,
)

__version__ = "0.1.0"
