"""The wire types of the bus as ctypes structures, mirroring ``msgs/src/wire.rs``,
``msgs/src/control.rs`` and ``msgs/src/bus.rs`` field for field.

Every type carries the iceoryx2 type name of its Rust twin (``type_name()``): iceoryx2 compares
name, size and alignment when a service is opened, so a layout that drifted is refused at open
instead of being misread. ``tests/tests/python.rs`` compares these definitions with the Rust
layout (sizes, alignments, field offsets, type names).
"""

import ctypes
import enum

import numpy as np

__all__ = [
    "ParticleState",
    "RotationState",
    "StepHeader",
    "CycleReport",
    "ReportValid",
    "RunEnd",
    "ControlRequest",
    "ControlReply",
    "Command",
    "ReplyStatus",
    "RunState",
    "PARTICLE_DTYPE",
    "ROTATION_DTYPE",
    "REASON_LEN",
    "WIRE_TYPES",
]

_u32 = ctypes.c_uint32
_u64 = ctypes.c_uint64
_f64 = ctypes.c_double


class ParticleState(ctypes.Structure):
    """One disk at the end of a step, SI units (m, m/s); ``x`` wrapped into [0, L)."""

    _fields_ = [
        ("x", _f64),
        ("y", _f64),
        ("vx", _f64),
        ("vy", _f64),
        ("x_unwrapped", _f64),
        ("diameter", _f64),
    ]

    @staticmethod
    def type_name() -> str:
        return "granular.ParticleState.v1"


class RotationState(ctypes.Structure):
    """The rotation of one disk at the end of a step (docs/model.md §9), beside its
    :class:`ParticleState` of the same id; on ``granular/states/rotation`` with the
    :class:`StepHeader` of the states sample of that step, for a scene with rotation only."""

    _fields_ = [
        # ω, rad/s, counter-clockwise positive.
        ("omega", _f64),
        # θ turned since the start, rad (not wrapped).
        ("angle", _f64),
    ]

    @staticmethod
    def type_name() -> str:
        return "granular.RotationState.v1"


class StepHeader(ctypes.Structure):
    """The user header of every states sample: where in the run and in the drive it is."""

    _fields_ = [
        ("step", _u64),
        ("time", _f64),
        ("phase", _f64),
        ("frequency", _f64),
        ("amplitude", _f64),
        ("modulation", _f64),
        ("cycle", _u64),
        ("sequence", _u64),
        ("scene_id", _u64),
        ("drive_revision", _u64),
        ("particle_count", _u64),
        ("time_step", _f64),
    ]

    @staticmethod
    def type_name() -> str:
        return "granular.StepHeader.v1"


class CycleReport(ctypes.Structure):
    """One analysis node's report at the close of a measured cycle (``granular/results``).

    The cycle's own v1, v2 and ⟨E⟩ and the epoch's running means with their blocking error
    bars (docs/model.md §5). A value is present only when its bit in ``valid`` is set
    (:class:`ReportValid`); use :meth:`value` rather than the raw field.
    """

    _fields_ = [
        ("source", _u64),
        ("epoch", _u64),
        ("drive_revision", _u64),
        ("cycle", _u64),
        ("step", _u64),
        ("samples", _u64),
        ("samples_lost", _u64),
        ("relaxation_samples_lost", _u64),
        ("cycles_measured", _u64),
        ("measure_cycles", _u64),
        ("v1_minus_v2_block_cycles", _u64),
        ("valid", _u32),
        ("ready", _u32),
        ("frequency", _f64),
        ("amplitude", _f64),
        ("modulation", _f64),
        ("v1", _f64),
        ("v2", _f64),
        ("energy", _f64),
        ("v1_minus_v2_mean", _f64),
        ("v1_minus_v2_stderr", _f64),
        ("v1_mean", _f64),
        ("v1_stderr", _f64),
        ("v2_mean", _f64),
        ("v2_stderr", _f64),
        ("energy_mean", _f64),
        ("energy_stderr", _f64),
    ]

    @staticmethod
    def type_name() -> str:
        return "granular.CycleReport.v2"

    def value(self, name: str):
        """The field `name` if its validity bit is set, else None."""
        bit = ReportValid.BITS[name]
        return getattr(self, name) if self.valid & bit else None


class ReportValid:
    """Validity bits of :class:`CycleReport` (``msgs::wire::report_valid``)."""

    BITS = {
        "v1": 1 << 0,
        "v2": 1 << 1,
        "v1_minus_v2_mean": 1 << 2,
        "v1_minus_v2_stderr": 1 << 3,
        "v1_mean": 1 << 4,
        "v1_stderr": 1 << 5,
        "v2_mean": 1 << 6,
        "v2_stderr": 1 << 7,
        "energy_mean": 1 << 8,
        "energy_stderr": 1 << 9,
        "energy": 1 << 10,
    }


class RunEnd(ctypes.Structure):
    """Published once at the end of a run: how many samples it sent."""

    _fields_ = [("scene_id", _u64), ("samples_sent", _u64)]

    @staticmethod
    def type_name() -> str:
        return "granular.RunEnd.v1"


class ControlRequest(ctypes.Structure):
    """A request on ``granular/control``: a :class:`Command` code and an SI value."""

    _fields_ = [("command", _u32), ("reserved", _u32), ("value", _f64)]

    @staticmethod
    def type_name() -> str:
        return "granular.ControlRequest.v1"


REASON_LEN = 240


class ControlReply(ctypes.Structure):
    """The answer to every request: the outcome and a snapshot of the run after it."""

    _fields_ = [
        ("status", _u32),
        ("command", _u32),
        ("effective_step", _u64),
        ("step", _u64),
        ("state", _u32),
        ("reserved", _u32),
        ("frequency", _f64),
        ("amplitude", _f64),
        ("modulation", _f64),
        ("drive_revision", _u64),
        ("particle_count", _u64),
        ("time", _f64),
        ("phase", _f64),
        ("d0", _f64),
        ("time_step", _f64),
        ("scene_id", _u64),
        ("samples_sent", _u64),
        ("reason", ctypes.c_uint8 * REASON_LEN),
    ]

    @staticmethod
    def type_name() -> str:
        return "granular.ControlReply.v1"

    def reason_text(self) -> str:
        """The refusal reason (UTF-8, zero padded); empty when accepted."""
        raw = bytes(self.reason)
        return raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")


class Command(enum.IntEnum):
    """``msgs::control::Command`` codes."""

    STATUS = 1
    SET_FREQUENCY = 2
    SET_AMPLITUDE = 3
    SET_MODULATION = 4
    PAUSE = 5
    RESUME = 6
    STOP = 7

    @property
    def label(self) -> str:
        """The name control-cli prints (``set f``, ``pause`` ...)."""
        return {
            Command.STATUS: "status",
            Command.SET_FREQUENCY: "set f",
            Command.SET_AMPLITUDE: "set A0",
            Command.SET_MODULATION: "set B",
            Command.PAUSE: "pause",
            Command.RESUME: "resume",
            Command.STOP: "stop",
        }[self]


class ReplyStatus(enum.IntEnum):
    ACCEPTED = 0
    REFUSED = 1
    UNKNOWN_COMMAND = 2


class RunState(enum.IntEnum):
    RUNNING = 0
    PAUSED = 1
    STOPPING = 2


def _dtype_of(structure) -> np.dtype:
    """The numpy dtype with the fields, offsets and size of a ctypes structure."""
    names = [name for name, _ in structure._fields_]
    return np.dtype(
        {
            "names": names,
            "formats": [np.dtype(ctype) for _, ctype in structure._fields_],
            "offsets": [getattr(structure, name).offset for name in names],
            "itemsize": ctypes.sizeof(structure),
        }
    )


#: numpy view of one :class:`ParticleState`: ``particles["vy"]`` is a float64 column.
PARTICLE_DTYPE = _dtype_of(ParticleState)
ROTATION_DTYPE = _dtype_of(RotationState)

#: Every structure that travels on the bus, for the layout check.
WIRE_TYPES = (
    ParticleState,
    RotationState,
    StepHeader,
    CycleReport,
    RunEnd,
    ControlRequest,
    ControlReply,
)
