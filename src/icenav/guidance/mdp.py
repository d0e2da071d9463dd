"""The MDP policy: the optimal action of the lattice state nearest the vehicle's estimate (with a
perfect sensor, its true position)."""

from __future__ import annotations

import numpy as np

from icenav.guidance.base import Observation, PolicyLookup
from icenav.streams import VehicleStreams


class MDPController:
    """a*(s̃) of the lattice state s̃ nearest to the vehicle's position estimate (paper eq. 5 with
    the nearest-neighbour rule for states off the lattice); the paper's MDP policy flies it with a
    perfect sensor (``simulation.sensing.PerfectSensor``).

    Attributes:
        policy: the solved policy (``planning.PolicyStore`` or anything with its lookups).
    """

    name = "mdp"

    def __init__(self, policy: PolicyLookup):
        self.policy = policy

    def reset(self, n: int, streams: VehicleStreams) -> None:
        """Stateless: nothing to reset."""

    def command(self, observation: Observation) -> np.ndarray:
        target = np.full(observation.n, np.nan)
        live = observation.live
        if live.any():
            target[live] = self.policy.target_depth(observation.x[live], observation.y[live],
                                                    observation.z[live])
        return target
