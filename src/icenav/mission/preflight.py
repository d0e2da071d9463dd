"""The pre-flight estimate of a mission: how large its lattice, flow statistics, MDP and rollouts
will be, and the memory they need, computed from the data's geometry before anything is built,
so that a mission this machine cannot hold stops at once with the keys to change, not after
hours of planning with a traceback.

The estimate is an upper bound of the peak of the largest stage, not a measurement: states are
the navigable volume over the lattice cell, every state is sampled at every sampled snapshot,
each sample keeps its four lattice neighbours, and each state a Q value per lattice level.
``$ICENAV_MEMORY_GB`` sets the memory a run may use (default: this machine's physical memory).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from icenav.config import Mission
from icenav.ocean.cavity import Cavity
from icenav.ocean.flow import sample_indices

#: Bytes per lattice box node (kind, region, value, policy), per state and flow sample (two
#: float32 velocities and four CSR neighbours of int64 index and float64 weight; with a risk
#: level below 1 also a kernel row of its own: state, band, pointer and mass), per state and
#: lattice level (a float64 Q value of each target depth), and per vehicle and decision (time,
#: x, y, z, target of the tracks, their working copies).
BOX_NODE_BYTES = 32
SAMPLE_BYTES = 8 + 4 * 16
SAMPLE_ROW_BYTES = 5 * 8
LEVEL_BYTES = 8
VEHICLE_DECISION_BYTES = 10 * 8


@dataclass(frozen=True)
class Estimate:
    """Sizes a mission will have, and the memory they need (bytes).

    Attributes:
        box_nodes: lattice nodes of the box over the navigable domain.
        states: lattice nodes in navigable water (estimated from the navigable volume).
        samples: flow samples per state (the sampled snapshots, times the pooling stencil).
        decisions: decisions per rollout (horizon / decision period), 0 when not flown.
        memory: bytes per part: ``lattice``, ``planning`` (flow statistics and MDP) and
            ``rollouts`` (of one policy).
    """

    box_nodes: float
    states: float
    samples: int
    decisions: float
    memory: dict[str, float]

    def text(self) -> str:
        """One line for the log."""
        parts = ", ".join(f"{name} {_bytes(size)}" for name, size in self.memory.items())
        return (f"pre-flight estimate: about {self.states:.3g} lattice states x {self.samples} "
                f"flow samples, {self.decisions:.3g} decisions per rollout; memory {parts}")


def _bytes(size: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if size >= scale:
            return f"{size / scale:.3g} {unit}"
    return f"{size / 1e3:.3g} kB"


def memory_limit_bytes() -> float:
    """The memory a run may use: ``$ICENAV_MEMORY_GB``, else the physical memory."""
    given = os.environ.get("ICENAV_MEMORY_GB")
    if given:
        try:
            value = float(given)
        except ValueError:
            value = float("nan")
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"ICENAV_MEMORY_GB = {given!r}: expected a positive number of GB")
        return value * 1e9
    return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def estimate(mission: Mission, model: Cavity, flown: bool) -> Estimate:
    """The pre-flight estimate of ``mission`` planned on ``model`` (and flown, when ``flown``)."""
    planner, vehicle, g, geo = mission.planner, mission.vehicle, model.grid, model.geometry
    extent_x = float(g.x_east - g.xg[0])
    extent_y = float(g.y_north - g.yg[0])
    depth = min(float(-geo.floor[geo.wet].min()), vehicle.depth_rating_m)
    levels = depth / planner.stride_z_m + 1
    box_nodes = (extent_x / planner.stride_xy_m + 1) * (extent_y / planner.stride_xy_m + 1) * levels
    areas = np.outer(np.diff(np.append(g.yg, g.y_north)), np.diff(np.append(g.xg, g.x_east)))
    volume = float((areas * np.minimum(geo.thickness, vehicle.depth_rating_m)).sum())
    states = min(box_nodes, volume / planner.stride_xy_m / planner.stride_xy_m
                 / planner.stride_z_m + float(np.count_nonzero(geo.wet)))
    samples = int(sample_indices(model.flow.times.size, planner.sample_fraction).size) * (
        2 * planner.pool_radius_strides + 1) ** 2
    sample_bytes = SAMPLE_BYTES + (SAMPLE_ROW_BYTES if planner.risk_level < 1 else 0)
    decisions = (mission.experiment.horizon_days * 86400.0 / planner.decision_period_s
                 if flown else 0.0)
    memory = {"lattice": box_nodes * BOX_NODE_BYTES,
              "planning": states * (samples * sample_bytes + levels * LEVEL_BYTES)}
    if flown:
        memory["rollouts"] = (mission.experiment.rollouts * (decisions + 1)
                              * VEHICLE_DECISION_BYTES)
    return Estimate(box_nodes, states, samples, decisions, memory)


_KEYS = {
    "lattice": "planner.stride_xy_m / stride_z_m",
    "planning": "planner.stride_xy_m / stride_z_m / sample_fraction / pool_radius_strides",
    "rollouts": "experiment.rollouts / experiment.horizon_days / planner.decision_period_s",
}


def preflight_problems(found: Estimate) -> list[str]:
    """The parts of ``found`` that exceed the memory limit, each naming the keys that set it."""
    limit = memory_limit_bytes()
    return [f"{_KEYS[part]}: the {part} would need about {_bytes(size)} of memory "
            f"({found.text().removeprefix('pre-flight estimate: ')}); this run may use "
            f"{_bytes(limit)} ($ICENAV_MEMORY_GB): coarsen or shorten it"
            for part, size in found.memory.items() if size > limit]
