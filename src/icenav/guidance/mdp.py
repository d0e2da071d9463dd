"""The MDP policy: the optimal action of the nearest lattice state, with perfect position."""

from __future__ import annotations

import numpy as np

from icenav.guidance.base import PolicyLookup, VehicleStreams


class MDPController:
    """a*(s̃) of the lattice state s̃ nearest to the vehicle's true position (paper eq. 5 with
    the nearest-neighbour rule for states off the lattice).

    Attributes:
        policy: the solved policy (``planning.PolicyStore`` or anything with its lookups).
    """

    name = "mdp"

    def __init__(self, policy: PolicyLookup):
        self.policy = policy

    def reset(self, n: int, streams: VehicleStreams) -> None:
        """Stateless: nothing to reset."""

    def command(self, x, y, z, t) -> np.ndarray:
        x, y, z = (np.asarray(a, dtype=np.float64) for a in (x, y, z))
        target = np.full(x.shape, np.nan)
        live = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
        if live.any():
            target[live] = self.policy.target_depth(x[live], y[live], z[live])
        return target
