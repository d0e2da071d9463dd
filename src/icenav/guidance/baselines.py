"""The two reference policies of the paper: uncontrolled drift and constant depth fraction."""

from __future__ import annotations

import numpy as np

from icenav.guidance.base import Observation
from icenav.ocean.geometry import Geometry
from icenav.streams import VehicleStreams


class Drift:
    """Uncontrolled: the vehicle stays neutrally buoyant and moves with the water (w included)."""

    name = "uncontrolled"
    uncontrolled = True

    def reset(self, n: int, streams: VehicleStreams) -> None:
        """Stateless: nothing to reset."""

    def command(self, observation: Observation) -> np.ndarray:
        return np.full(observation.n, np.nan)


class DepthFraction:
    """Hold a fixed fraction of the local water column, measured down from the ceiling.

    The commanded depth is ``ceiling − fraction · (ceiling − floor)`` at the vehicle's position
    estimate, with the ceiling and floor of the model geometry. Flown with a perfect sensor (as
    in the paper) the vehicle knows its position and the cavity exactly, so this is an upper
    bound on the policy (the 2019 Dotson EM-APEX floats used 0.75). Outside navigable columns the
    vehicle is uncontrolled.

    Attributes:
        fraction: 0 at the ceiling, 1 on the floor.
    """

    name = "depth_fraction"

    def __init__(self, geometry: Geometry, fraction: float = 0.75):
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"depth fraction must lie in [0, 1], got {fraction!r}")
        self.geometry = geometry
        self.fraction = float(fraction)

    def reset(self, n: int, streams: VehicleStreams) -> None:
        """Stateless: nothing to reset."""

    def command(self, observation: Observation) -> np.ndarray:
        ok, ceiling, floor = self.geometry.bounds_at(observation.x, observation.y)
        return np.where(ok, ceiling - self.fraction * (ceiling - floor), np.nan)
