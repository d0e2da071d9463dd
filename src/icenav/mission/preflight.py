"""The pre-flight estimate of a mission: how large its lattice, flow statistics, MDP and rollouts
will be, the memory they need and the time each stage takes, computed from the data's geometry
before anything is built, so that a mission this machine cannot hold stops at once with the
stride that would fit, not after hours of planning with a traceback.

Sizes are counted, not guessed: the lattice's navigable nodes column by column
(``planning.lattice.count_nodes``), the flow samples from the sampled snapshots and the pooling
stencil, the target depths from the lattice levels. Memory is the largest part (each sample
keeping two float32 velocities and four CSR neighbours, each state a Q value per level) on top
of what every run holds (``BASELINE_BYTES``). Times are the sizes times per-unit costs measured
on the reference machine (2 cores): a machine as fast gets about these times, a faster one
less. The rollouts' time assumes vehicles fly half the horizon on average (``FLOWN_FRACTION``).
With one plan per record (``plan.combine``), the solves, the Q tables held and the MDP builds
are counted per plan (``_plans``).
``benchmarks/bench_preflight.py`` measures the costs and compares the estimate with whole runs.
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
from icenav.planning.lattice import count_nodes
from icenav.planning.solve import EVALUATION_SWEEPS

#: Bytes per lattice box node (kind, region, value, policy), per state and flow sample (two
#: float32 velocities and four CSR neighbours of int64 index and float64 weight; with a risk
#: level below 1 also a kernel row of its own: state, band, pointer and mass; with the dwell
#: transition the policy system's room for the dwell target's entries, four of int32 index and
#: float64 weight), per state and lattice level (a float64 Q value of each target depth), and
#: per vehicle and decision (time, x, y, z, target of the tracks, their working copies).
BOX_NODE_BYTES = 32
SAMPLE_BYTES = 8 + 4 * 16
SAMPLE_ROW_BYTES = 5 * 8
SAMPLE_DWELL_BYTES = 4 * 12
LEVEL_BYTES = 8
VEHICLE_DECISION_BYTES = 10 * 8
#: Resident memory every run holds (the interpreter, icenav's libraries and compiled code, the
#: report's figures), bytes: the smallest measured runs peak at 0.68-0.8 GB.
BASELINE_BYTES = 0.6e9

#: Per-unit costs on the reference machine (2 cores), seconds, as
#: ``benchmarks/bench_preflight.py`` measured them on the built-in scenario, piglike and isomip
#: (500 rollouts each): start-up (imports, compiled code from numba's cache) and the report
#: (measured 9.4-13 s); the record scan, once and per byte of U, V and W; the flow statistics
#: per state and sampled snapshot (3.3e-7 to 9e-7) and per byte of the sampled snapshots; the
#: MDP's kernel per state and per state and flow sample; the solve per state and evaluation
#: sweep of modified policy iteration (5e-9 to 1.5e-8 since its evaluations sweep the policy's
#: own system on both cores, measured on a machine about 1.5x the reference's speed at
#: start-up; 2.8e-8 to 4.8e-8 before).
STARTUP_S = 10.5
SCAN_S = 0.4
SCAN_S_PER_BYTE = 1.0e-9
STATISTICS_S_PER_STATE_SNAPSHOT = 5.0e-7
READ_S_PER_BYTE = 2.0e-9
MDP_S_PER_STATE = 1.6e-6
MDP_S_PER_STATE_SAMPLE = 1.85e-7
SOLVE_S_PER_STATE_SWEEP = 1.2e-8
#: Evaluation sweeps per effective horizon 1/(1 - γ): measured 1.5 (piglike), 2.5 (built-in)
#: and 11 (isomip's closed basin, whose slow recirculations take longest to evaluate); the
#: solve's estimate is within a factor 3 of those.
SWEEPS_PER_HORIZON = 4.0
#: The rollouts per vehicle and decision flown, by policy (measured since the simulator's
#: steps are compiled, on the machine 1.5x the reference's speed: 9e-6 to 5.7e-5 for the
#: first three, 1.9e-5 to 4.1e-5 for QMDP, 1.1e-4 to 1.4e-4 for qmdp_pf and 1.5e-4 to 1.7e-4
#: for lookahead_pf, built-in, piglike and isomip; before: 6e-5 to 1.7e-4, 1.1e-4 to 1.3e-4,
#: 2.6e-4 to 5.9e-4 and 3.4e-4 to 6.4e-4), at the default belief sizes (QMDP: the quadrature
#: points cubed, 27; the particle policies: 300 particles) and assumed proportional to
#: the mission's; below ``VECTOR_VEHICLES`` vehicles a decision costs as much as for that many
#: (the per-step work is vectorised over vehicles). Vehicles fly ``FLOWN_FRACTION`` of the
#: horizon on average (measured 0.23-1.0: most land or fail sooner, isomip's time out).
ROLLOUT_S_PER_VEHICLE_DECISION = {"uncontrolled": 5e-5, "depth_fraction": 5e-5, "mdp": 4e-5,
                                  "qmdp": 6e-5, "qmdp_pf": 2e-4, "lookahead_pf": 2.5e-4}
DEFAULT_BELIEF_SIZE = {"qmdp": 27, "qmdp_pf": 300, "lookahead_pf": 300}
VECTOR_VEHICLES = 150
FLOWN_FRACTION = 0.5
#: The clairvoyant oracle (``experiment.oracle``): its backward pass per inner move (a state, a
#: slot, and a level passed on the way to each reachable target level, counted as L²/3 per
#: state of L levels within reach: built-in 2.4e10 counted, 9.1e9 done in 30 s), and its plan
#: flown, per vehicle and decision (5.3 s for 500 vehicles), as ``benchmarks/bench_oracle.py``
#: measured them; it keeps a float32 time per oracle state and slot.
ORACLE_S_PER_MOVE = 1.3e-9
ORACLE_FLIGHT_S_PER_VEHICLE_DECISION = 4e-5
ORACLE_BYTES_PER_STATE_SLOT = 4
#: Box columns and levels up to which the lattice's nodes are counted exactly; beyond, bounded
#: from the navigable volume (strides so fine that they are refused anyway).
EXACT_COLUMNS = 2e7
EXACT_LEVELS = 1e6


@dataclass(frozen=True)
class Estimate:
    """Sizes a mission will have, the memory they need (bytes) and the time they take (s).

    Attributes:
        stride_text: the lattice stride and how it was chosen.
        box_nodes: lattice nodes of the box over the navigable domain.
        states: navigable lattice nodes (the MDP's states and its end-region nodes).
        levels: lattice levels (the most target depths of a state).
        samples: flow samples per state (the sampled snapshots, times the pooling stencil).
        decisions: decisions per rollout (horizon / decision period), 0 when not flown.
        decision_period_s, horizon_days: the decision period (s) and the horizon (days).
        memory: bytes per part: ``lattice``, ``planning`` (flow statistics and MDP),
            ``rollouts`` (of one policy) and ``oracle`` (when computed); the run's peak is
            about the largest of them on top of ``BASELINE_BYTES``.
        seconds: time per stage on the reference machine: ``start-up and report``, ``record
            scan``, ``flow statistics``, ``MDP``, ``solve``, then ``rollouts <policy>`` when
            flown (vehicles flying ``FLOWN_FRACTION`` of the horizon), and ``oracle``.
    """

    stride_text: str
    box_nodes: float
    states: float
    levels: int
    samples: int
    decisions: float
    decision_period_s: float
    horizon_days: float
    memory: dict[str, float]
    seconds: dict[str, float]

    @property
    def peak_bytes(self) -> float:
        """The run's estimated peak resident memory."""
        return BASELINE_BYTES + max(self.memory.values())

    def text(self) -> str:
        """Lines for the log: sizes, memory, and the time of each stage."""
        parts = ", ".join(f"{name} {_bytes(size)}" for name, size in self.memory.items())
        stages = ", ".join(f"{name} {_seconds(s)}" for name, s in self.seconds.items())
        flown = (f"; a decision every {self.decision_period_s / 3600:.3g} h over the "
                 f"{self.horizon_days:g}-day horizon: {self.decisions:.4g} decisions per rollout"
                 if self.decisions else "")
        assumed = ("; the rollouts' if vehicles fly half the horizon on average"
                   if self.decisions else "")
        return (f"pre-flight estimate: {self.stride_text}: {self.states:,.0f} lattice states x "
                f"{self.levels} target depths x {self.samples} flow samples{flown}\n"
                f"  memory: peak about {_bytes(self.peak_bytes)} ({parts})\n"
                f"  time on a 2-core machine: about {_seconds(sum(self.seconds.values()))} "
                f"({stages}{assumed})")


def _bytes(size: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if size >= scale:
            return f"{size / scale:.3g} {unit}"
    return f"{size / 1e3:.3g} kB"


def _seconds(seconds: float) -> str:
    if seconds >= 5400:
        return f"{seconds / 3600:.3g} h"
    if seconds >= 90:
        return f"{seconds / 60:.3g} min"
    return f"{seconds:.2g} s"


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


def _nodes(mission: Mission, model: Cavity, stride_xy_m: float) -> tuple[float, float, int]:
    """(box nodes, navigable nodes, levels) of the lattice at ``stride_xy_m``."""
    planner, vehicle, g, geo = mission.planner, mission.vehicle, model.grid, model.geometry
    z_top = float(geo.ceiling[geo.wet].max())
    z_bottom = max(float(geo.floor[geo.wet].min()), -vehicle.depth_rating_m)
    levels = int(math.floor(max(z_top - z_bottom, 0.0) / planner.stride_z_m + 1e-9)) + 1
    columns = (float(g.xc[-1] - g.xc[0]) / stride_xy_m + 2) * (
        float(g.yc[-1] - g.yc[0]) / stride_xy_m + 2)
    if columns <= EXACT_COLUMNS and levels <= EXACT_LEVELS:
        box, navigable = count_nodes(geo, stride_xy_m, planner.stride_z_m,
                                     vehicle.depth_rating_m, planner.sea_margin_km * 1000.0)
        return float(box), float(navigable), levels
    areas = np.outer(g.cell_dy, g.cell_dx)
    volume = float((areas * np.minimum(geo.thickness, vehicle.depth_rating_m)).sum())
    return columns * levels, volume / stride_xy_m / stride_xy_m / planner.stride_z_m, levels


def estimate(mission: Mission, model: Cavity, flown: bool, stride_text: str = "") -> Estimate:
    """The pre-flight estimate of ``mission`` (its stride given, not ``"grid"``) planned on
    ``model`` (and flown, when ``flown``); ``stride_text`` says how the stride was chosen."""
    planner, experiment, localisation = mission.planner, mission.experiment, mission.localisation
    box_nodes, states, levels = _nodes(mission, model, planner.stride_xy_m)
    snapshots = int(sample_indices(model.flow.times.size, planner.sample_fraction).size)
    samples = snapshots * (2 * planner.pool_radius_strides + 1) ** 2
    sample_bytes = (SAMPLE_BYTES + (SAMPLE_ROW_BYTES if planner.risk_level < 1 else 0)
                    + (SAMPLE_DWELL_BYTES if planner.transition == "dwell" else 0))
    decisions = experiment.horizon_days * 86400.0 / planner.decision_period_s if flown else 0.0
    plans, tables, builds = _plans(mission)
    memory = {"lattice": box_nodes * BOX_NODE_BYTES,
              "planning": states * (samples * sample_bytes + tables * levels * LEVEL_BYTES)}
    record_bytes = float(sum(model.dataset[name].nbytes for name in ("U", "V", "W")
                             if name in model.dataset))
    snapshot_bytes = record_bytes / model.flow.times.size
    seconds = {
        "start-up and report": STARTUP_S,
        "record scan": SCAN_S + record_bytes * SCAN_S_PER_BYTE,
        "flow statistics": snapshots * (states * STATISTICS_S_PER_STATE_SNAPSHOT
                                        + snapshot_bytes * READ_S_PER_BYTE),
        "MDP": builds * states * (MDP_S_PER_STATE + samples * MDP_S_PER_STATE_SAMPLE),
        "solve": plans * states * SOLVE_S_PER_STATE_SWEEP * min(
            SWEEPS_PER_HORIZON / (1.0 - planner.discount),
            planner.max_iterations * EVALUATION_SWEEPS),
    }
    if flown:
        memory["rollouts"] = experiment.rollouts * (decisions + 1) * VEHICLE_DECISION_BYTES
        belief = {"qmdp": localisation.quadrature_points ** 3,
                  "qmdp_pf": localisation.particles, "lookahead_pf": localisation.particles}
        vehicles = max(experiment.rollouts, VECTOR_VEHICLES)
        for policy in experiment.policies:
            scale = belief.get(policy, 1) / DEFAULT_BELIEF_SIZE.get(policy, 1)
            seconds[f"rollouts {policy}"] = (FLOWN_FRACTION * vehicles * decisions * scale
                                             * ROLLOUT_S_PER_VEHICLE_DECISION[policy])
        if experiment.oracle:
            memory["oracle"], seconds["oracle"] = _oracle_cost(mission, model, states, levels,
                                                               decisions, vehicles)
    return Estimate(stride_text or f"lattice stride {planner.stride_xy_m:g} m", box_nodes,
                    states, levels, samples, decisions, planner.decision_period_s,
                    experiment.horizon_days, memory, seconds)


def _plans(mission: Mission) -> tuple[int, int, int]:
    """(solves, Q tables held, MDP builds over the samples) of the mission's planning: one of
    each pooled; with ``plan.combine = "worst"`` K plans (records × ``split_windows``, their
    samples those of the record), their Q and their worst case; with ``"switching"`` also the
    joint solve (counted as one more), each regime's Q in it and their mean, and every
    regime's model built again for it."""
    plan = mission.plan
    if plan.combine == "pool":
        return 1, 1, 1
    count = plan.pooled_records * plan.split_windows
    if plan.combine == "worst":
        return count, count + 1, 1
    return count + 1, 2 * count + 1, 2


def _oracle_cost(mission: Mission, model: Cavity, states: float, levels: int,
                 decisions: float, vehicles: int) -> tuple[float, float]:
    """(bytes, seconds) of the clairvoyant oracle: its lattice is the planner's at the oracle's
    vertical stride (counted on the planning model: the truth it runs in is alike), its slots
    span the release window and the horizon."""
    planner, vehicle, experiment = mission.planner, mission.vehicle, mission.experiment
    stride_z = experiment.oracle_stride_z_m or planner.stride_z_m
    states *= planner.stride_z_m / stride_z
    levels = max(1, round(levels * planner.stride_z_m / stride_z))
    flow = model.flow
    window = experiment.release_window_days
    if window is not None:
        spread = (window[1] - window[0]) * 86400.0
    elif flow.times.size == 1:
        spread = 0.0
    else:
        spread = flow.period if flow.cyclic else max(
            float(flow.times[-1] - flow.times[0]) - experiment.horizon_days * 86400.0, 0.0)
    slots = decisions + spread / planner.decision_period_s + 1
    reach = planner.decision_period_s * max(vehicle.ascent_rate_m_s, vehicle.descent_rate_m_s)
    within = min(levels, 2 * reach / stride_z + 1)
    moves = states * slots * within * within / 3
    return (states * slots * ORACLE_BYTES_PER_STATE_SLOT,
            moves * ORACLE_S_PER_MOVE + FLOWN_FRACTION * vehicles * decisions
            * ORACLE_FLIGHT_S_PER_VEHICLE_DECISION)


_KEYS = {
    "lattice": "planner.stride_xy_m / stride_z_m",
    "planning": "planner.stride_xy_m / stride_z_m / sample_fraction / pool_radius_strides / "
                "plan.combine / plan.split_windows",
    "rollouts": "experiment.rollouts / experiment.horizon_days / planner.decision_period_s",
    "oracle": "experiment.oracle / experiment.oracle_stride_z_m / planner.stride_xy_m / "
              "experiment.horizon_days",
}


def _fitting_stride(mission: Mission, model: Cavity, limit: float) -> float | None:
    """The finest two-digit horizontal stride, no finer than the mission's, whose lattice and
    planning fit in ``limit`` bytes (None: none up to the domain's size)."""
    planner, g = mission.planner, model.grid
    extent = float(min(g.xc[-1] - g.xc[0], g.yc[-1] - g.yc[0]))

    def need(stride: float) -> float:
        trial = mission.model_copy(update={"planner": planner.model_copy(
            update={"stride_xy_m": stride})})
        return BASELINE_BYTES + max(estimate(trial, model, flown=False).memory.values())

    stride = float(planner.stride_xy_m)
    # memory ~ 1/stride^2 above the baseline: start just below the stride that would fit
    over = (need(stride) - BASELINE_BYTES) / max(limit - BASELINE_BYTES, 1.0)
    stride = max(stride, 0.8 * stride * math.sqrt(max(over, 0.0)))
    while stride <= extent:
        stride = float(f"{stride * 1.1:.2g}")
        if need(stride) <= limit:
            return stride
    return None


def preflight_problems(found: Estimate, mission: Mission, model: Cavity) -> list[str]:
    """The parts of ``found`` (the estimate of ``mission`` on ``model``) that exceed the memory
    limit, each naming the keys that set it; for the lattice and planning also the
    ``--set planner.stride_xy_m=...`` that would fit."""
    limit = memory_limit_bytes()
    problems = []
    for part, size in found.memory.items():
        if BASELINE_BYTES + size <= limit:
            continue
        advice = "coarsen or shorten it"
        if part in ("lattice", "planning"):
            stride = _fitting_stride(mission, model, limit)
            if stride is not None:
                advice = f"--set planner.stride_xy_m={stride:g} would fit"
        sizes = found.text().splitlines()[0].removeprefix("pre-flight estimate: ")
        problems.append(f"{_KEYS[part]}: the {part} would need about {_bytes(size)} of memory "
                        f"({sizes}); this run may use {_bytes(limit)} ($ICENAV_MEMORY_GB; set "
                        f"higher, it forces the run): {advice}")
    return problems
