"""The clairvoyant oracle: the earliest arrival a depth-only vehicle could make if it knew the
truth's whole future flow, per vehicle of an experiment (same release place and time).

Method: backward minimum-time dynamic programming in the *truth*, on a regular lattice laid on
the truth's geometry (``planning.lattice``, the planner's horizontal stride and
``ExperimentConfig.oracle_stride_z_m``, default the planner's vertical stride), over decision
slots t_k = s₀ + k·δ that cover every vehicle's flight (δ: the decision period); one backward
pass serves every release time. T_k(s), the least time from lattice state s at t_k to an end
region, is

    T_k(s) = min_a [ δ + T̃_{k+1}(x + Δx(s, a, t_k), y + Δy(s, a, t_k), z_a) ],

over the same feasible target levels a as the MDP (``planning.mdp.action_sets``). The
displacement follows the vehicle down or up its own column: Δx = ∫₀^δ u(x, y, z(τ), t_k + δ/2)
dτ, with z(τ) the vehicle's depth-keeping law (``simulation.vehicle``: ask (z_a − z)/τ_c,
rate-limited) in still water (the vertical current is held off by the vehicle), integrated
through the velocities of every level it passes (``dwell_fractions``), where the MDP's
transition takes the velocity of the starting depth alone. A move whose midpoint or destination lies
nearest to a lattice node at level a that is no water (``NodeKind.OUTSIDE``: rock, ice, beyond
the depth rating or over the sea) is failure (never arrives), which keeps the oracle's moves
about half a stride inside the water. Otherwise T̃ is the bilinear interpolation of T_{k+1}
over the four vertices of the destination's lattice cell at level a, over the vertices that can
arrive (an end-region vertex is worth 0; vertices that are no water or cannot arrive before the
last slot are left out, the weights renormalised; none left: failure); a destination whose
nearest vertex is an end-region node has arrived. Leaving out the vertices that cannot arrive
errs towards the oracle: next to a state that cannot arrive in time, a destination takes the
time of its neighbours that can. A decision from any point at any time (the release,
or a follower's, below) integrates the truth's own flow along the vehicle's depth path and its
drift (``decision_steps``) and takes T̃ interpolated linearly in time between the slots around
t + δ.

The pass keeps every slot's times (``OraclePlan``), so a decision can be taken from any point
at any time (``OraclePlan.best_step``), and the plan is flown in the simulator like a policy
(``ClairvoyantFollower``, from the true position): what a vehicle following the oracle really
achieves, in the full dynamics, next to what the oracle estimates.

What it is: the optimum of the depth-command problem the policies solve (one target per
decision period), with perfect knowledge of the future, at the lattice's resolution. What it is
not: a strict bound. Its resolution is the lattice (the strides), one decision period in the
arrival time (an arrival counts at the end of the decision period in which it happens, so a
policy can arrive up to δ sooner), the column-held velocity within a period (no horizontal
shear over the ≲ u·δ travelled) and the check of the water at two points of a move (a path
that grazes a wall between them is not seen); the flown plan shows what these cost. Memory:
one float32 per state and slot. ``regret`` counts the vehicles a policy delivers
sooner than the oracle by more than δ, or where the oracle finds no way at all: those measure
where the oracle falls short of its resolution.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit, prange
from tqdm import tqdm

from icenav.config import ExperimentConfig, PlannerConfig, VehicleConfig
from icenav.planning.lattice import Lattice, NodeKind
from icenav.planning.mdp import action_sets
from icenav.simulation.montecarlo import SECONDS_PER_DAY, simulate
from icenav.simulation.outcomes import Outcome, Rollouts

#: Version of the oracle's method, part of its stage-cache key (a changed method computes anew).
ORACLE_METHOD = "icenav-oracle-2"
#: Sub-steps of a decision period when integrating the depth path of the dwell fractions.
PATH_SUBSTEPS = 480
#: Flow samples along the depth path of a decision taken from an arbitrary point
#: (``decision_steps``: the release, and every decision of the follower).
STEP_SUBSTEPS = 16


@dataclass(frozen=True)
class OracleArrivals:
    """The oracle's result for the vehicles of one experiment.

    Attributes:
        arrival_time_s: (n,) least time from release to an end region, s; NaN where no
            depth-command sequence arrives within the horizon.
        flown_arrival_time_s: (n,) arrival time of the oracle's plan flown in the simulator
            (``ClairvoyantFollower``), s; NaN where it did not arrive.
        resolution: the lattice strides (m), the decision period (s), the numbers of states and
            of time slots: what the oracle resolves.
        seconds: compute time, s.
    """

    arrival_time_s: np.ndarray
    flown_arrival_time_s: np.ndarray
    resolution: dict
    seconds: float

    @property
    def reached(self) -> np.ndarray:
        """(n,) whether the oracle finds a way to arrive within the horizon."""
        return np.isfinite(self.arrival_time_s)


def depth_path(offset_m: np.ndarray, period_s: float, vehicle: VehicleConfig,
               substeps: int) -> np.ndarray:
    """(substeps, n) depth relative to the start at each sub-step's midpoint, m, of vehicles
    commanded to a target ``offset_m`` (n,) metres above (positive) or below the start, in still
    water, with the depth-keeping law of ``simulation.vehicle``: the exponential approach exact
    within a sub-step, the rate-limited ramp at the rate and never past the target."""
    target = np.asarray(offset_m, dtype=np.float64)
    tau = vehicle.depth_time_constant_s
    h = period_s / substeps
    z = np.zeros_like(target)
    mid = np.empty((substeps, target.size))
    for j in range(substeps):  # over sub-steps only, vectorised over the vehicles
        mid[j] = _advance_depth(z, target, 0.5 * h, tau, vehicle)
        z = _advance_depth(z, target, h, tau, vehicle)
    return mid


def _advance_depth(z, target, h, tau, vehicle):
    """Depth after ``h`` s of the depth-keeping law from ``z`` towards ``target`` (m)."""
    gap = target - z
    speed = gap / tau
    limited = (speed > vehicle.ascent_rate_m_s) | (speed < -vehicle.descent_rate_m_s)
    rate = np.clip(speed, -vehicle.descent_rate_m_s, vehicle.ascent_rate_m_s)
    exponential = target - gap * math.exp(-h / tau)
    # rate-limited until within rate·τ of the target, then exponential (approximated by the
    # rate over this short sub-step, never overshooting)
    ramp = np.where(gap > 0, np.minimum(z + rate * h, target), np.maximum(z + rate * h, target))
    return np.where(limited, ramp, exponential)


def dwell_fractions(n_levels: int, stride_z_m: float, period_s: float,
                    vehicle: VehicleConfig) -> np.ndarray:
    """(2L − 1, 2L − 1) fraction of a decision period spent at each level offset, per target
    offset: row d + L − 1 is a command d levels deeper (d < 0: shallower), column m + L − 1
    level offset m from the start; the time at a depth between two levels is shared between
    them linearly. Each row sums to 1."""
    size = 2 * n_levels - 1
    offsets = np.arange(-(n_levels - 1), n_levels)
    path = depth_path(-offsets * stride_z_m, period_s, vehicle, PATH_SUBSTEPS)
    level = np.clip(-path / stride_z_m, np.minimum(offsets, 0), np.maximum(offsets, 0))
    low = np.floor(level)
    upper = level - low
    rows = np.broadcast_to(np.arange(size), level.shape)
    dwell = np.zeros((size, size))
    np.add.at(dwell, (rows, (low + n_levels - 1).astype(np.int64)), (1 - upper) / PATH_SUBSTEPS)
    beyond = np.minimum(low + 1, n_levels - 1) + n_levels - 1
    np.add.at(dwell, (rows, beyond.astype(np.int64)), upper / PATH_SUBSTEPS)
    return dwell


#: Node codes of the compiled kernels (``OraclePlan.grid``): a state's own index, or these.
NO_WATER, END_NODE = -1, -2


@njit(cache=True, inline="always")
def _nearest_code(code, level, fx, fy):
    """The code of the node nearest the lattice coordinates (fx, fy) on ``level``."""
    nz, ny, nx = code.shape
    if not (fx >= 0.0 and fy >= 0.0 and fx <= nx - 1 and fy <= ny - 1):
        return NO_WATER
    return code[level, int(fy + 0.5), int(fx + 0.5)]


@njit(cache=True, inline="always")
def _time_at(values, grid, level, x, y, x_from, y_from):
    """T̃ at (x, y) on ``level``, reached in a straight line from (x_from, y_from), from the
    states' times ``values`` (see the module docstring; inf: never arrives). ``grid``: (node
    codes, x0, y0, stride) of the lattice."""
    code, x0, y0, stride = grid
    nz, ny, nx = code.shape
    fx = (x - x0) / stride
    fy = (y - y0) / stride
    # the move's midpoint and its end must be nearest to water
    if _nearest_code(code, level, 0.5 * (fx + (x_from - x0) / stride),
                     0.5 * (fy + (y_from - y0) / stride)) == NO_WATER:
        return np.inf
    nearest = _nearest_code(code, level, fx, fy)
    if nearest == NO_WATER:
        return np.inf
    if nearest == END_NODE:
        return 0.0
    i0 = min(int(fx), nx - 2)
    j0 = min(int(fy), ny - 2)
    tx = fx - i0
    ty = fy - j0
    total = 0.0
    weights = 0.0
    for dj in range(2):
        wy = ty if dj else 1.0 - ty
        for di in range(2):
            w = (tx if di else 1.0 - tx) * wy
            node = code[level, j0 + dj, i0 + di]
            if w == 0.0 or node == NO_WATER:
                continue
            value = 0.0 if node == END_NODE else values[node]
            if value < np.inf:
                total += w * value
                weights += w
    return total / weights if weights > 0.0 else np.inf


@njit(cache=True)
def _times_at(values, slot, grid, levels, x, y, x_from, y_from):
    """T̃ at points (``levels``, ``x``, ``y``) reached from (``x_from``, ``y_from``), each
    from row ``slot`` of ``values``."""
    out = np.empty(x.size)
    for p in range(x.size):
        out[p] = _time_at(values[slot[p]], grid, levels[p], x[p], y[p], x_from[p], y_from[p])
    return out


@njit(parallel=True, cache=True)
def _backup_slot(state_column, state_level, feasible, column_x, column_y, u, v, dwell, period,
                 next_values, grid, out):
    """T_k of every state (``out``) from T_{k+1} (``next_values``); ``u``, ``v``: (n_columns,
    nz) node rates at the slot's mid time, m/s (a column's levels contiguous)."""
    n_levels = feasible.shape[1]
    for s in prange(state_column.size):
        c = state_column[s]
        i = state_level[s]
        best = np.inf
        for a in range(n_levels):
            if not feasible[s, a]:
                continue
            d = a - i
            row = d + n_levels - 1
            dx = 0.0
            dy = 0.0
            for m in range(min(0, d), max(0, d) + 1):
                w = dwell[row, m + n_levels - 1]
                dx += w * u[c, i + m]
                dy += w * v[c, i + m]
            value = _time_at(next_values, grid, a, column_x[c] + period * dx,
                             column_y[c] + period * dy, column_x[c], column_y[c])
            if period + value < best:
                best = period + value
        out[s] = best


@dataclass(frozen=True)
class OraclePlan:
    """The oracle's times to go, T_k(s), of every lattice state at every slot, and what it needs
    to take a decision from any point: its lattice, its first slot time and decision period.

    Attributes:
        lattice: the oracle's lattice (on the truth).
        slot0_s: model time of slot 0, s.
        period_s: decision period δ, s (slot k is at slot0_s + k·δ).
        times_to_go: (n_slots + 1, n_states) float32 T_k, s (inf: cannot arrive by the last
            slot); the last row is the final slot (nothing arrives after it).
    """

    lattice: Lattice
    slot0_s: float
    period_s: float
    times_to_go: np.ndarray

    @cached_property
    def grid(self) -> tuple:
        """What the compiled kernels need of the lattice: (node codes (nz, ny, nx): a state's
        index, ``END_NODE`` or ``NO_WATER``; x0, y0, stride)."""
        lattice = self.lattice
        code = np.where(lattice.kind == NodeKind.OUTSIDE, NO_WATER,
                        np.where(lattice.kind == NodeKind.END, END_NODE, lattice.state_index))
        return (code.astype(np.int32), float(lattice.x[0]), float(lattice.y[0]),
                lattice.stride_xy)

    def best_step(self, cavity, vehicle: VehicleConfig, xyz: np.ndarray, t: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """For vehicles at ``xyz`` (n, 3) at times ``t`` (n,) s: (least time to arrive, s, inf
        where no way is found; the target depth of the decision that achieves it, m, NaN
        there). The decision is taken on the flow at the vehicle's own column
        (``decision_steps``), the time after it interpolated linearly between slots."""
        n = t.size
        lattice = self.lattice
        rows, levels, dest_x, dest_y = decision_steps(cavity, lattice, xyz, t, self.period_s,
                                                      vehicle)
        last = self.times_to_go.shape[0] - 1
        position = np.clip((t[rows] + self.period_s - self.slot0_s) / self.period_s, 0, last)
        slot = np.minimum(np.floor(position).astype(np.int64), max(last - 1, 0))
        share = position - slot
        arguments = (self.grid, levels, dest_x, dest_y, xyz[rows, 0], xyz[rows, 1])
        before = _times_at(self.times_to_go, slot, *arguments)
        after = _times_at(self.times_to_go, np.minimum(slot + 1, last), *arguments)
        with np.errstate(invalid="ignore"):  # 0 · inf: a slot that takes no share
            to_go = (np.where(share > 0, share * after, 0.0)
                     + np.where(share < 1, (1 - share) * before, 0.0))
        total = self.period_s + to_go
        best = np.full(n, np.inf)
        np.minimum.at(best, rows, total)
        target = np.full(n, np.nan)
        winner = np.isfinite(total) & (total == best[rows])
        target[rows[winner]] = lattice.z[levels[winner]]
        return best, target


def decision_steps(cavity, lattice: Lattice, xyz: np.ndarray, t: np.ndarray, period: float,
                   vehicle: VehicleConfig):
    """One decision of vehicles at ``xyz`` (n, 3) at times ``t`` (n,), to every lattice level
    they can reach: (vehicle, target level, destination x, destination y) of each feasible
    pair. The displacement integrates the truth's flow along the vehicle's depth path and its
    horizontal drift (``STEP_SUBSTEPS`` forward steps through ``FlowField.rates``)."""
    ok, ceiling, floor = cavity.geometry.bounds_at(xyz[:, 0], xyz[:, 1])
    rise = lattice.z[None, :] - xyz[:, 2:3]
    feasible = (ok[:, None] & (lattice.z[None, :] <= ceiling[:, None])
                & (lattice.z[None, :] >= floor[:, None])
                & (lattice.z[None, :] >= -vehicle.depth_rating_m)
                & (rise >= -period * vehicle.descent_rate_m_s)
                & (rise < period * vehicle.ascent_rate_m_s))
    rows, levels = np.nonzero(feasible)
    path = xyz[rows, 2] + depth_path(rise[rows, levels], period, vehicle, STEP_SUBSTEPS)
    h = period / STEP_SUBSTEPS
    x, y = xyz[rows, 0].copy(), xyz[rows, 1].copy()
    for j in range(STEP_SUBSTEPS):  # over sub-steps only, vectorised over the moves
        t_mid = np.minimum(t[rows] + (j + 0.5) * h, cavity.flow.t_end)
        u, v, _ = cavity.flow.rates(x, y, path[j], t_mid)
        x += h * np.nan_to_num(u)
        y += h * np.nan_to_num(v)
    return rows, levels, x, y


def plan_oracle(cavity, regions: Sequence, first_s: float, last_s: float, *,
                planner: PlannerConfig, vehicle: VehicleConfig, stride_z_m: float,
                progress: bool = True) -> OraclePlan:
    """The oracle's backward pass in ``cavity``'s flow (the truth) for decisions from
    ``first_s`` to arrivals by ``last_s`` (model times, s): slots from first_s + δ to the first
    slot at or after last_s; see the module docstring."""
    lattice = Lattice.for_planner(cavity.geometry, regions,
                                  planner.model_copy(update={"stride_z_m": stride_z_m}), vehicle)
    period = planner.decision_period_s
    slot0 = first_s + period
    n_slots = max(1, math.ceil((last_s - slot0) / period * (1 - 1e-12)))
    nz, ny, nx = lattice.shape
    kk, jj, ii = np.nonzero(lattice.kind != NodeKind.OUTSIDE)
    node_x, node_y, node_z = lattice.x[ii], lattice.y[jj], lattice.z[kk]
    node_column = jj * nx + ii
    column_x = np.tile(lattice.x, ny)
    column_y = np.repeat(lattice.y, nx)
    feasible = action_sets(lattice, period, vehicle.ascent_rate_m_s, vehicle.descent_rate_m_s)
    dwell = dwell_fractions(nz, stride_z_m, period, vehicle)
    u = np.zeros((ny * nx, nz))
    v = np.zeros((ny * nx, nz))
    times_to_go = np.empty((n_slots + 1, lattice.n_states), dtype=np.float32)
    times_to_go[n_slots] = np.inf
    values = np.full(lattice.n_states, np.inf)
    scratch = np.empty_like(values)
    plan = OraclePlan(lattice, slot0, period, times_to_go)
    grid = plan.grid
    for k in tqdm(range(n_slots - 1, -1, -1), desc="oracle", unit="slot", disable=not progress,
                  leave=False):
        t_mid = min(slot0 + (k + 0.5) * period, cavity.flow.t_end)
        node_u, node_v, _ = cavity.flow.rates(node_x, node_y, node_z, np.full(node_x.size,
                                                                               t_mid))
        u[node_column, kk] = np.nan_to_num(node_u)
        v[node_column, kk] = np.nan_to_num(node_v)
        _backup_slot(lattice.state_column, lattice.state_level, feasible, column_x, column_y, u,
                     v, dwell, period, values, grid, scratch)
        values, scratch = scratch, values
        times_to_go[k] = values
    return plan


def clairvoyant_arrivals(cavity, regions: Sequence, start_xyz, start_times: np.ndarray, *,
                         planner: PlannerConfig, vehicle: VehicleConfig,
                         experiment: ExperimentConfig, progress: bool = True) -> OracleArrivals:
    """The oracle's least arrival time of each vehicle released at ``start_xyz`` (one point, or
    (n, 3), local m of ``cavity``) at model times ``start_times`` (n,) s, in ``cavity``'s flow
    (the truth), with end ``regions`` (see the module docstring), and the arrivals of its plan
    flown in the simulator from the same releases (``ClairvoyantFollower``)."""
    clock = time.perf_counter()
    t0 = np.asarray(start_times, dtype=np.float64).reshape(-1)
    n = t0.size
    start = np.ascontiguousarray(np.broadcast_to(np.asarray(start_xyz, dtype=np.float64),
                                                 (n, 3)))
    horizon = experiment.horizon_days * SECONDS_PER_DAY
    stride_z = experiment.oracle_stride_z_m or planner.stride_z_m
    plan = plan_oracle(cavity, regions, float(t0.min()), float(t0.max()) + horizon,
                       planner=planner, vehicle=vehicle, stride_z_m=stride_z, progress=progress)
    best, _ = plan.best_step(cavity, vehicle, start, t0)
    at_start = np.zeros(n, dtype=bool)
    for region in regions:
        at_start |= region.contains(cavity.geometry, start[:, 0], start[:, 1], start[:, 2])
    arrival = np.where(at_start, 0.0, np.where(best <= horizon, best, np.nan))
    flown = simulate(cavity, ClairvoyantFollower(cavity, plan, vehicle), start_xyz=start, n=n,
                     regions=regions, vehicle=vehicle, planner=planner, experiment=experiment,
                     start_times=t0, progress=progress)
    resolution = {"stride_xy_m": plan.lattice.stride_xy, "stride_z_m": stride_z,
                  "decision_period_s": plan.period_s, "states": plan.lattice.n_states,
                  "time_slots": int(plan.times_to_go.shape[0])}
    return OracleArrivals(arrival, np.where(flown.status == Outcome.REACHED,
                                            flown.arrival_time_s, np.nan),
                          resolution, time.perf_counter() - clock)


class ClairvoyantFollower:
    """The oracle's plan flown as a policy: at each decision, from the vehicle's true position
    (a perfect sensor) and time, the target depth with the least time to arrive
    (``OraclePlan.best_step``, in the truth's own flow); where the plan finds no way, the
    vehicle holds its depth. Flown in the simulator it shows how much of the oracle's time a
    vehicle following it really achieves."""

    name = "oracle"

    def __init__(self, cavity, plan: OraclePlan, vehicle: VehicleConfig):
        self.cavity, self.plan, self.vehicle = cavity, plan, vehicle

    def reset(self, n: int, streams) -> None:
        """Nothing to reset: the follower keeps no state."""

    def command(self, observation) -> np.ndarray:
        """Target depths (n,) m; NaN for vehicles no longer under way."""
        live = np.flatnonzero(observation.live)
        target = np.full(observation.n, np.nan)
        if live.size:
            xyz = np.column_stack([observation.x[live], observation.y[live],
                                   observation.z[live]])
            _, best = self.plan.best_step(self.cavity, self.vehicle, xyz,
                                          np.asarray(observation.time_s, dtype=np.float64)[live])
            target[live] = np.where(np.isfinite(best), best, xyz[:, 2])
        return target


def regret(rollouts: Rollouts, oracle: np.ndarray, decision_period_s: float) -> dict:
    """A policy's results against the oracle's (``OracleArrivals.arrival_time_s`` of the same
    vehicles), JSON-ready.

    Keys: ``oracle_reached_fraction``; ``missed_fraction``, the vehicles the oracle delivers and
    the policy does not (regret in success); ``time_ratio_median`` and ``time_ratio_p90``, the
    policy's arrival time over the oracle's, over the vehicles both deliver (regret in time;
    None where none are; a zero oracle time, a release inside an end region, counts 1);
    ``beats_oracle``, the vehicles the policy delivers sooner than the oracle by more than one
    decision period, or where the oracle finds no way (the oracle's shortfalls).
    """
    oracle = np.asarray(oracle, dtype=np.float64)
    if oracle.shape != (rollouts.n,):
        raise ValueError(f"regret: {rollouts.n} vehicles of policy {rollouts.policy!r} but "
                         f"{oracle.size} oracle arrival times")
    reached = rollouts.status == Outcome.REACHED
    possible = np.isfinite(oracle)
    both = reached & possible
    arrival = rollouts.arrival_time_s
    ratio = np.ones(int(both.sum()))
    positive = oracle[both] > 0
    ratio[positive] = arrival[both][positive] / oracle[both][positive]
    beats = reached & (~possible | (arrival < np.where(possible, oracle, 0.0)
                                    - decision_period_s))
    n = max(rollouts.n, 1)
    return {"oracle_reached_fraction": float(possible.sum() / n),
            "missed_fraction": float((possible & ~reached).sum() / n),
            "time_ratio_median": float(np.median(ratio)) if ratio.size else None,
            "time_ratio_p90": float(np.percentile(ratio, 90)) if ratio.size else None,
            "beats_oracle": int(beats.sum())}
