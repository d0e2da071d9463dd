"""The MDP policy: the optimal action of the lattice state nearest the vehicle's estimate (with a
perfect sensor, its true position), or of Q* interpolated around it."""

from __future__ import annotations

import numpy as np

from icenav.guidance.base import Observation, PolicyLookup
from icenav.streams import VehicleStreams


class MDPController:
    """a*(s̃) of the lattice state s̃ nearest to the vehicle's position estimate (paper eq. 5 with
    the nearest-neighbour rule for states off the lattice); the paper's MDP policy flies it with a
    perfect sensor (``simulation.sensing.PerfectSensor``). With ``interpolate``, the action of
    best Q* interpolated over the vertices of the estimate's lattice cell instead
    (``PolicyStore.interpolated_action``), among those feasible at s̃.

    Attributes:
        policy: the solved policy (``planning.PolicyStore`` or anything with its lookups; with
            ``interpolate``, a ``PolicyStore``).
        interpolate: look Q* up around the estimate rather than at the nearest state.
    """

    name = "mdp"

    def __init__(self, policy: PolicyLookup, interpolate: bool = False):
        self.policy = policy
        self.interpolate = bool(interpolate)

    def reset(self, n: int, streams: VehicleStreams) -> None:
        """Stateless: nothing to reset."""

    def command(self, observation: Observation) -> np.ndarray:
        target = np.full(observation.n, np.nan)
        live = observation.live
        if live.any():
            x, y, z = observation.x[live], observation.y[live], observation.z[live]
            target[live] = (self.policy.levels[self.policy.interpolated_action(x, y, z)]
                            if self.interpolate else self.policy.target_depth(x, y, z))
        return target
