#!/usr/bin/env python3
"""v1 and v2 of a running simulation, live, in numpy (docs/model.md §5).

    python3 python/examples/live_v1_v2.py [--prefix P] [--json FILE] [--relax-cycles K]

Attach it to a run (``control-cli launch SCENE --forever``, or ``sim-node SCENE``) and it
prints every closed drive cycle and, when the run ends (or on Ctrl-C), each epoch's v1, v2
and v1 - v2 in mm/s. It measures exactly as analysis-node does, so on a lossless run
(``sim-node --lossless``) the two agree to the printed digits:

- v1 is the Eulerian mean vertical velocity in the centre x ∈ [0.4L, 0.6L), v2 at the edges
  (x < 0.1L or x ≥ 0.9L for periodic scenes, within 2 d0 of a wall otherwise).
- A block is one drive cycle, ⌊φ/2π⌋ from the header: it pools every particle-sample of the
  cycle that lies in the region (Σ vy / count over all samples of the cycle, not a mean of
  per-sample means), and it is closed by the first sample of a later cycle. A cycle in which
  no particle visited a region has no value there and is skipped, not counted as zero.
- An epoch's v1 (v2) is the plain mean of its blocks' values; v1 - v2 the mean of the
  per-cycle differences. Blocks still open when the run ends are left out.
- Every epoch first relaxes: the cycle of its first sample and the next K - 1 are skipped
  (K = the scene's run.relax_cycles, or --relax-cycles for epochs after a drive change). A
  new epoch starts whenever the header's drive_revision changes (set f, A0 or B); an epoch
  that ended before its relaxation did is not reported.
- Nothing caps the measurement (the scene's measure_cycles is no limit here): an epoch
  averages every cycle it closed until the drive changes or the run ends.
"""

import argparse
import json
import math
import signal
import sys

import iceoryx2 as iox2
import numpy as np

import granular_bus as gb

TAU = 2.0 * math.pi
MM_PER_M = 1e3


class Epoch:
    """One drive setting: relaxation, then one block per drive cycle."""

    def __init__(self, index: int, relax_cycles: int):
        self.index = index
        self.relax_cycles = relax_cycles
        self.stage = "awaiting"
        self.measure_from = 0
        self.drive = None
        # The open block: its cycle and sums over its samples.
        self.cycle = None
        self.centre_vy = self.centre_count = self.edge_vy = self.edge_count = 0
        self.samples = 0
        # Closed blocks: (cycle, v1 or None, v2 or None), m/s.
        self.blocks = []

    def push(self, header, x: np.ndarray, vy: np.ndarray, regions: gb.Regions):
        """Takes one sample; returns the block it closed, if any. Raises ValueError if the
        cycle went back (the simulation restarted)."""
        cycle = header.cycle
        if self.stage == "awaiting":
            # The epoch's first sample: a cycle it joins in the middle still counts as one
            # cycle of relaxation; without relaxation that partial cycle is skipped.
            fraction = header.phase / TAU - cycle
            starts_its_cycle = fraction <= header.frequency * header.time_step * (1.0 + 1e-6)
            skip_partial = int(self.relax_cycles == 0 and not starts_its_cycle)
            self.measure_from = cycle + self.relax_cycles + skip_partial
            self.stage = "relaxing"
        if self.stage == "relaxing":
            if cycle < self.measure_from:
                return None
            self.stage = "measuring"
            self.drive = (header.frequency, header.amplitude, header.modulation)
            self._open(cycle)
            self._accumulate(x, vy, regions)
            return None
        if cycle < self.cycle:
            raise ValueError(f"cycle went back from {self.cycle} to {cycle} (step {header.step})")
        closed = None
        if cycle > self.cycle:
            closed = self._close()
            self._open(cycle)
        self._accumulate(x, vy, regions)
        return closed

    def _open(self, cycle: int):
        self.cycle = cycle
        self.centre_vy = self.edge_vy = 0.0
        self.centre_count = self.edge_count = 0
        self.samples = 0

    def _accumulate(self, x, vy, regions):
        centre = regions.in_centre(x)
        edge = regions.in_edge(x)
        self.centre_vy += float(vy[centre].sum())
        self.centre_count += int(np.count_nonzero(centre))
        self.edge_vy += float(vy[edge].sum())
        self.edge_count += int(np.count_nonzero(edge))
        self.samples += 1

    def _close(self):
        v1 = self.centre_vy / self.centre_count if self.centre_count else None
        v2 = self.edge_vy / self.edge_count if self.edge_count else None
        block = (self.cycle, v1, v2)
        self.blocks.append(block)
        return block

    def means(self) -> dict:
        """The epoch's result in mm/s (None where nothing was measured)."""

        def mean(values):
            values = [v for v in values if v is not None]
            return float(np.mean(values)) * MM_PER_M if values else None

        f, a0, b = self.drive if self.drive else (None, None, None)
        return {
            "epoch": self.index,
            "frequency_hz": f,
            "amplitude_m": a0,
            "modulation": b,
            "cycles_measured": len(self.blocks),
            "v1_mm_s": mean(v1 for _, v1, _ in self.blocks),
            "v2_mm_s": mean(v2 for _, _, v2 in self.blocks),
            "v1_minus_v2_mm_s": mean(
                v1 - v2 for _, v1, v2 in self.blocks if v1 is not None and v2 is not None
            ),
        }


def show(value) -> str:
    """mm/s with analysis-node's three decimals."""
    return "-" if value is None else f"{value:.3f}"


def plain(value: float) -> str:
    """A number as analysis-node prints it (50 for 50.0, 0.5 for 0.5)."""
    return str(int(value)) if float(value).is_integer() else repr(value)


class Live:
    """Feeds every sample of the run to the current epoch, starting a new one at each drive
    change, and counts what was lost."""

    def __init__(self, scene: gb.Scene, relax_cycles: int, quiet: bool):
        self.scene = scene
        self.regions = gb.Regions.for_scene(scene)
        self.relax_cycles = relax_cycles
        self.quiet = quiet
        self.epochs = [Epoch(0, scene.relax_cycles)]
        self.revision = None
        self.received = 0
        self.lost = 0
        self.last_sequence = None

    def take(self, sample: gb.StatesSample):
        h = sample.header
        self.received += 1
        if self.last_sequence is not None and h.sequence > self.last_sequence + 1:
            self.lost += h.sequence - self.last_sequence - 1
        self.last_sequence = h.sequence
        if h.scene_id != self.scene.scene_id:
            return  # another scene on the prefix: not ours to average
        if self.revision is not None and h.drive_revision != self.revision:
            self.epochs.append(Epoch(len(self.epochs), self.relax_cycles))
        self.revision = h.drive_revision
        epoch = self.epochs[-1]
        p = sample.particles  # zero-copy view into shared memory
        try:
            closed = epoch.push(h, p["x"], p["vy"], self.regions)
        except ValueError as e:
            print(f"live_v1_v2: {e}; starting a new epoch", file=sys.stderr)
            self.epochs.append(Epoch(len(self.epochs), self.relax_cycles))
            return
        if closed is not None and not self.quiet:
            cycle, v1, v2 = closed
            m = epoch.means()
            print(
                f"epoch {epoch.index} cycle {cycle}: v1 = {show(v1 and v1 * MM_PER_M)}"
                f" v2 = {show(v2 and v2 * MM_PER_M)} mm/s; mean over {m['cycles_measured']}"
                f" cycles v1 - v2 = {show(m['v1_minus_v2_mm_s'])}, v1 = {show(m['v1_mm_s'])},"
                f" v2 = {show(m['v2_mm_s'])} mm/s",
                flush=True,
            )

    def report(self, samples_sent):
        results = [e.means() for e in self.epochs if e.drive is not None]
        tail = 0
        if samples_sent is not None and self.last_sequence is not None:
            tail = max(samples_sent - 1 - self.last_sequence, 0)
        print(
            f"live_v1_v2: `{self.scene.name}`: {self.received} samples received,"
            f" {self.lost + tail} lost"
        )
        if self.lost + tail:
            print(
                "live_v1_v2: lost samples bias the cycle averages; run the simulation with"
                " --lossless to measure every sample (as analysis-node does on that run)"
            )
        for m in results:
            print(
                f"  epoch {m['epoch']}: f = {plain(m['frequency_hz'])} Hz,"
                f" A0 = {m['amplitude_m'] / self.scene.d0:.3f} d0, B = {plain(m['modulation'])}:"
                f" {m['cycles_measured']} cycles, v1 - v2 = {show(m['v1_minus_v2_mm_s'])} mm/s,"
                f" v1 = {show(m['v1_mm_s'])} mm/s, v2 = {show(m['v2_mm_s'])} mm/s"
            )
        return {
            "scene_id": self.scene.scene_id,
            "samples_received": self.received,
            "samples_lost": self.lost + tail,
            "epochs": results,
        }


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main() -> int:
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, _interrupt)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--prefix", help=f"iceoryx2 prefix (default: ${gb.PREFIX_ENV}, else granular_)")
    parser.add_argument("--json", metavar="FILE", help="also write the epochs' results as JSON")
    parser.add_argument(
        "--relax-cycles",
        type=int,
        metavar="K",
        help="relaxation of epochs after a drive change (default: the scene's run.relax_cycles)",
    )
    parser.add_argument("--wait-for-sim", type=float, default=30.0, metavar="SECONDS")
    parser.add_argument("--quiet", action="store_true", help="print only the final results")
    args = parser.parse_args()
    if args.relax_cycles is not None and args.relax_cycles < 0:
        parser.error(f"--relax-cycles must be 0 or more, got {args.relax_cycles}")

    with gb.Bus(args.prefix, node_name="live_v1_v2") as bus:
        try:
            scene = bus.scene(timeout=args.wait_for_sim)
        except gb.BusError as e:
            print(f"live_v1_v2: {e}", file=sys.stderr)
            return 3
        relax = scene.relax_cycles if args.relax_cycles is None else args.relax_cycles
        wake = bus.wake_listener()
        run_end = bus.run_end()
        states = bus.states(scene.particle_count)
        if not args.quiet:
            print(f"live_v1_v2: {scene} on prefix `{bus.prefix}`", flush=True)
        live = Live(scene, relax, args.quiet)
        ended = False
        samples_sent = None
        try:
            while True:
                for sample in states.drain():
                    live.take(sample)
                if ended:
                    break
                activations = wake.timed_wait(iox2.Duration.from_millis(20))
                ids = {a.id.as_value for a in activations}
                if ids & {gb.events.END_OF_RUN, gb.events.PUBLISHER_DROPPED, gb.events.PUBLISHER_DEAD}:
                    ended = True  # drain once more: the last samples came before the event
        except KeyboardInterrupt:
            pass  # Ctrl-C or SIGTERM: report what was measured
        end = run_end.receive()
        if end is not None and end.scene_id == scene.scene_id:
            samples_sent = end.samples_sent
        result = live.report(samples_sent)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
