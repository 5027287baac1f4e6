"""Control requests to the running simulation: set f, A0, B; pause, resume, stop; status.

The simulation answers every request with a :class:`~granular_bus.wire.ControlReply`; a
:class:`Reply` wraps it with the sentence control-cli prints for it, so a Python script and
``control-cli param set`` report the same acknowledgement or refusal.
"""

import math
import time
from dataclasses import dataclass

from .bus import PREFIX_ENV, BusError
from .wire import Command, ControlReply, ControlRequest, ReplyStatus, RunState

__all__ = ["ControlClient", "Reply", "NoSimulation", "OutOfRange", "NoAnswer"]


class NoSimulation(BusError):
    """No simulation serves control requests on the prefix (control-cli exit code 3)."""


class OutOfRange(BusError):
    """A value outside the range the scene file accepts; nothing was sent (exit code 4)."""


class NoAnswer(BusError):
    """The simulation did not answer in time (exit code 5)."""


# Parameters as control-cli knows them (msgs::control::Param): symbol, unit, range check.
_PARAMS = {
    Command.SET_FREQUENCY: ("f", "Hz", lambda v: 0.0 < v <= 1e5, "(0, 100000] Hz"),
    Command.SET_AMPLITUDE: ("A0", "d0", lambda v: 0.0 <= v <= 1e3, "[0, 1000] d0"),
    Command.SET_MODULATION: ("B", "", lambda v: 0.0 <= v <= 1.0, "[0, 1]"),
}

_STATE_NAMES = {RunState.RUNNING: "running", RunState.PAUSED: "paused", RunState.STOPPING: "stopping"}


@dataclass
class Reply:
    """The simulation's answer to one request."""

    command: Command
    #: The reply as it travelled (drive in force, step, run state, d0 ...).
    raw: ControlReply
    #: What control-cli prints for this reply.
    message: str

    @property
    def accepted(self) -> bool:
        return self.raw.status == ReplyStatus.ACCEPTED

    @property
    def reason(self) -> str:
        """Why the simulation refused; empty when accepted."""
        return self.raw.reason_text()

    @property
    def effective_step(self) -> int:
        """First step integrated with a new value (its sample's header carries it)."""
        return self.raw.effective_step

    @property
    def state(self) -> str:
        """``running``, ``paused`` or ``stopping``."""
        try:
            return _STATE_NAMES[RunState(self.raw.state)]
        except ValueError:
            return f"state {self.raw.state}"

    def __str__(self) -> str:
        return self.message


class ControlClient:
    """A client of :attr:`~granular_bus.bus.names.CONTROL`, opened (never created) with the
    settings of ``msgs::bus::Bus::control``."""

    def __init__(self, bus, timeout: float = 5.0):
        self._bus = bus
        self.timeout = timeout
        bus.node.try_cleanup_dead_nodes()  # a dead simulation still looks like a server
        no_sim = NoSimulation(
            f"no simulation is running on the iceoryx2 prefix `{bus.prefix}` (start one with"
            f" `control-cli launch SCENE` or `sim-node SCENE`, or pass its prefix / set {PREFIX_ENV})"
        )
        try:
            service = bus.control_service()
        except BusError as e:
            if "DoesNotExist" in str(e):
                raise no_sim from None
            raise
        if service.dynamic_config.number_of_servers == 0:
            raise no_sim
        self._client = bus._port(service.client_builder().create())

    def request(self, command: Command, value: float = 0.0) -> ControlReply:
        """Sends one request and waits up to ``timeout`` s for its reply."""
        pending = self._client.send_copy(ControlRequest(command=int(command), reserved=0, value=value))
        deadline = time.monotonic() + self.timeout
        try:
            while True:
                response = pending.receive()
                if response is not None:
                    reply = ControlReply.from_buffer_copy(response.payload().contents)
                    response.delete()
                    return reply
                if time.monotonic() > deadline:
                    if pending.number_of_server_connections == 0:
                        raise NoSimulation(f"the simulation on prefix `{self._bus.prefix}` went away")
                    raise NoAnswer(
                        f"the simulation on prefix `{self._bus.prefix}` did not answer"
                        f" `{command.label}` within {self.timeout:.1f} s (raise the timeout; a"
                        " lossless run paced by a stalled subscriber answers late)"
                    )
                time.sleep(0.0005)
        finally:
            pending.delete()

    def status(self) -> Reply:
        reply = self.request(Command.STATUS)
        return Reply(Command.STATUS, reply, f"status: step {reply.step} ({_state(reply)})")

    def _simple(self, command: Command) -> Reply:
        reply = self.request(command)
        return Reply(command, reply, f"{command.label}: done at step {reply.effective_step} (now {_state(reply)})")

    def pause(self) -> Reply:
        return self._simple(Command.PAUSE)

    def resume(self) -> Reply:
        return self._simple(Command.RESUME)

    def stop(self) -> Reply:
        """Ends the run cleanly (as SIGTERM does)."""
        return self._simple(Command.STOP)

    def _set(self, command: Command, value: float) -> Reply:
        symbol, unit, in_range, allowed = _PARAMS[command]
        value = float(value)
        if not (math.isfinite(value) and in_range(value)):
            raise OutOfRange(f"{symbol} = {_num(value)} is out of range: allowed {allowed}; nothing was sent")
        si = value
        if command == Command.SET_AMPLITUDE:
            si = value * self.request(Command.STATUS).d0
        reply = self.request(command, si)
        if reply.status == ReplyStatus.ACCEPTED:
            message = (
                f"{symbol} = {_num(value)} {unit}: accepted, effective at step"
                f" {reply.effective_step} (now step {reply.step})"
            )
        else:
            message = f"{symbol} = {_num(value)} refused: {reply.reason_text()}"
        return Reply(command, reply, message)

    def set_frequency(self, hz: float) -> Reply:
        """f in Hz; phase continuous, applied at once."""
        return self._set(Command.SET_FREQUENCY, hz)

    def set_amplitude(self, a0_d0: float) -> Reply:
        """A0 in units of d0 (as in the scene); applied at the next zero of sin φ."""
        return self._set(Command.SET_AMPLITUDE, a0_d0)

    def set_modulation(self, b: float) -> Reply:
        """B, dimensionless; applied at the next zero of sin φ."""
        return self._set(Command.SET_MODULATION, b)


def _state(reply: ControlReply) -> str:
    try:
        return _STATE_NAMES[RunState(reply.state)]
    except ValueError:
        return f"state {reply.state}"


def _num(value: float) -> str:
    """A number as Rust's `{}` prints an f64 (60 for 60.0, 0.5 for 0.5)."""
    return str(int(value)) if value.is_integer() and abs(value) < 1e16 else repr(value)
