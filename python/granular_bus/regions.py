"""The centre and edge regions whose mean vertical velocities are v1 and v2
(docs/model.md §5), with the bounds of ``analysis-node/src/regions.rs``.

v1 is measured in the centre x ∈ [0.4L, 0.6L); v2 at the edges x ∈ [0, 0.1L) ∪ [0.9L, L) of a
periodic box, or within 2 d0 of each wall of a box with walls. The bounds are computed with
the same floating-point operations as the Rust analysis, so membership agrees bit for bit.
"""

from dataclasses import dataclass

import numpy as np

CENTRE_FROM = 0.4
CENTRE_TO = 0.6
PERIODIC_EDGE = 0.1
WALL_STRIP_D0 = 2.0


@dataclass(frozen=True)
class Regions:
    """Bounds in m: centre ``centre_from <= x < centre_to``; edge ``x < edge_below`` or
    ``x >= edge_from``."""

    centre_from: float
    centre_to: float
    edge_below: float
    edge_from: float

    @staticmethod
    def new(width: float, d0: float, sides: str) -> "Regions":
        if sides == "periodic":
            edge_below, edge_from = PERIODIC_EDGE * width, (1.0 - PERIODIC_EDGE) * width
        elif sides == "walls":
            edge_below, edge_from = WALL_STRIP_D0 * d0, width - WALL_STRIP_D0 * d0
        else:
            raise ValueError(f"unknown container sides {sides!r}: expected 'periodic' or 'walls'")
        return Regions(CENTRE_FROM * width, CENTRE_TO * width, edge_below, edge_from)

    @staticmethod
    def for_scene(scene) -> "Regions":
        """The regions of a :class:`~granular_bus.bus.Scene`."""
        return Regions.new(scene.width, scene.d0, scene.sides)

    def in_centre(self, x: np.ndarray) -> np.ndarray:
        return (x >= self.centre_from) & (x < self.centre_to)

    def in_edge(self, x: np.ndarray) -> np.ndarray:
        return (x < self.edge_below) | (x >= self.edge_from)
