"""The interface every guidance policy implements, and what it is given: an observation.

A controller maps what a vehicle knows to a commanded depth, for many vehicles at once. The
simulator calls ``reset`` once per batch and ``command`` at every decision (every
``PlannerConfig.decision_period_s`` of elapsed time), always with the same ``n`` vehicles in the
same order. It never hands a controller the true state: a sensing model
(``icenav.simulation.sensing``) turns the truth into an :class:`Observation`, the vehicle's own
estimate; a vehicle whose rollout has ended is passed with NaN position (its command is ignored;
return NaN for it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from icenav.streams import VehicleStreams


@dataclass(frozen=True)
class Observation:
    """What a batch of vehicles knows at a decision: estimates, not ground truth.

    Attributes:
        time_s: (n,) model time of the decision, s (the vehicle's clock is exact).
        x, y: (n,) estimated horizontal position, local m; NaN for a vehicle no longer under way.
        z: (n,) estimated depth, m, negative downward; NaN likewise.
    """

    time_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.x.size)

    @property
    def live(self) -> np.ndarray:
        """(n,) whether each vehicle is still under way (has a finite estimate)."""
        return np.isfinite(self.x) & np.isfinite(self.y) & np.isfinite(self.z)


@runtime_checkable
class Controller(Protocol):
    """A guidance policy for a batch of vehicles.

    Attributes:
        name: the policy's name (one of ``icenav.config.POLICY_NAMES`` for the built-in ones).
    """

    name: str

    def reset(self, n: int, streams: VehicleStreams) -> None:
        """Start a batch of ``n`` vehicles with their random streams."""

    def command(self, observation: Observation) -> np.ndarray:
        """Commanded depth (n,) in m (z negative down) for the vehicles of ``observation``
        (what they know, not the truth); NaN means uncontrolled (neutrally buoyant)."""


@runtime_checkable
class PolicyLookup(Protocol):
    """What the MDP and QMDP controllers need from a solved policy (``planning.PolicyStore``).

    Attributes:
        levels: (n_levels,) z of the action levels, m (an action is the depth to move to).
    """

    levels: np.ndarray

    def target_depth(self, x, y, z) -> np.ndarray:
        """z (m) of a*(s̃) of the lattice state s̃ nearest each point."""

    def q_at(self, x, y, z) -> tuple[np.ndarray, np.ndarray]:
        """Q*(s̃, ·) of the nearest lattice state of each point, (n_points, n_levels), −inf
        where infeasible, and the mask of the actions feasible in that state."""
