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
class Readings:
    """Raw sensor readings of a batch of vehicles at a decision; NaN: no such reading.

    Attributes:
        fix_x, fix_y: (n,) horizontal position fix, local m.
        fix_sigma_m: (n,) its standard deviation per axis, m.
        depth_z: (n,) pressure depth, m (z negative downward).
        depth_sigma_m: (n,) its standard deviation, m.
        ranges_m: (n, k) ranges to the k acoustic sources, m.
        range_sigma_m: (n, k) their standard deviations, m.
        contact: (n,) int8: +1 held at the ice base, −1 at the sea bed, 0 neither.
    """

    fix_x: np.ndarray
    fix_y: np.ndarray
    fix_sigma_m: np.ndarray
    depth_z: np.ndarray
    depth_sigma_m: np.ndarray
    ranges_m: np.ndarray
    range_sigma_m: np.ndarray
    contact: np.ndarray

    def subset(self, rows: np.ndarray) -> Readings:
        """The readings of vehicles ``rows``."""
        return Readings(**{name: getattr(self, name)[rows]
                           for name in self.__dataclass_fields__})

    @classmethod
    def none(cls, n: int, n_sources: int = 0) -> Readings:
        """No reading at all for ``n`` vehicles (fill in the ones there are)."""
        nan = np.full(n, np.nan)
        return cls(fix_x=nan.copy(), fix_y=nan.copy(), fix_sigma_m=nan.copy(),
                   depth_z=nan.copy(), depth_sigma_m=nan.copy(),
                   ranges_m=np.full((n, n_sources), np.nan),
                   range_sigma_m=np.full((n, n_sources), np.nan),
                   contact=np.zeros(n, dtype=np.int8))


@dataclass(frozen=True)
class Observation:
    """What a batch of vehicles knows at a decision: estimates, not ground truth.

    Attributes:
        time_s: (n,) model time of the decision, s (the vehicle's clock is exact).
        x, y: (n,) estimated horizontal position, local m; NaN for a vehicle no longer under way
            (or, with ``running`` given, for one whose sensor gives no position estimate).
        z: (n,) estimated depth, m, negative downward; NaN likewise.
        readings: the raw sensor readings behind the estimate, for controllers that keep their
            own belief (``guidance.particles``); None for a sensor that gives only estimates.
        running: (n,) whether each vehicle is under way; None: those with a finite estimate.
    """

    time_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    readings: Readings | None = None
    running: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.x.size)

    @property
    def live(self) -> np.ndarray:
        """(n,) whether each vehicle is still under way."""
        if self.running is not None:
            return np.asarray(self.running, dtype=bool)
        return np.isfinite(self.x) & np.isfinite(self.y) & np.isfinite(self.z)


@runtime_checkable
class Controller(Protocol):
    """A guidance policy for a batch of vehicles.

    A controller that keeps its own belief may also offer ``position_estimate() -> (x, y)``
    (n,) arrays, local m, or None: the horizontal position its latest command was taken on
    (the simulator records it; without it, the observation handed over is what was steered by).
    One that commands NaN for every vehicle whatever it observes may declare
    ``uncontrolled = True``: the simulator then flies its vehicles through several decision
    periods per compiled call, still observing and commanding at every decision (a depth
    commanded after all is a RuntimeError).

    ``copy.copy(controller)`` must give a controller whose ``reset`` and ``command`` leave the
    original's batch untouched (the simulator flies interleaved release groups on copies):
    ``reset`` binds new per-batch state, and a controller holding another stateful object
    copies that in its ``__copy__``; read-only parts (the policy, geometry) are shared.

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
