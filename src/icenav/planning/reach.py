"""A solved policy's outcome probabilities under the planning model, without Monte Carlo.

The planning model is the stochastic flow model the MDP is built on (``planning.mdp``): each
decision period the vehicle takes the action a*(s) of its nearest lattice state s, meets one of
that state's flow samples, drawn independently from one decision to the next with the samples'
weights, moves by (u·δ, v·δ) and ends the period at the target level. It is lost where it lands
outside the lattice's box, outside navigable water or over the open sea, and arrives where it
lands in an end region (the first that holds it); otherwise it goes on. With the dwell
transition (``planning.mdp``) the sample is, with probability φ, one of the state of the same
column at the target level (``planning.mdp.dwell_targets``).

Fixing the policy makes one decision period a linear operator on outcome probabilities
(``ForecastOperator``): with A_k(s) the probabilities of reaching each end region within k
periods from state s (and L_k of failure),

    A_0 = 0,  A_{k+1} = e + M · A_k,

where e_r(s) is the probability that the period from s ends in region r (ℓ(s) in failure) and
M interpolates A_k at the period's landing points. H sparse products give the outcomes within H
decisions from every state at once; what is left, 1 − Σ_r A_H,r − L_H, times out. With T the
decision at which a vehicle arrives, E[T | T ≤ H] = H − Σ_{k<H} A_k / A_H (any region).
Arrivals count at the end of a decision period, where the simulator counts the moment a vehicle
enters the region, so the forecast's arrival times are late by up to one period.

``flow_model_operator`` judges each landing point as a vehicle's is (lost, arrived or going on)
and interpolates A_k there on a *forecast lattice* ``refinement`` times finer horizontally than
the policy's (the same levels): Catmull–Rom (cubic) weights over the 4 × 4 nodes around the
point where all are states or end nodes (where A_k is 1 for the node's region), else bilinear
weights over its cell's vertices that are (renormalised over them: a wall carries no value;
the nearest state where none is). This is the backward (semi-Lagrangian) form of
the flow model; the cubic weights keep its numerical diffusion far below the bilinear ones', and
the forecast converges to the flow model flown in continuous space (``fly_flow_model``, its
Monte Carlo, for checks) as r grows. Its negative outer weights can carry a value a hair outside
[0, 1], so every A_k is clipped to it.

The MDP's own chain (``GuidanceMDP.policy_chain``: each step spread over the policy lattice's
vertices by the inverse-distance weights of paper eq. 6, outcomes judged at the vertices) is a
``ForecastOperator`` too (``ForecastOperator.of_chain``), exact for the model the MDP's values
are exact for, and a far more diffusive forecast of the vehicles.

Neither sees what the record's flow does between independent samples: vehicles flown in the
record (``simulation``) meet currents that persist from one decision to the next, and the
difference between the two is the planning model's own error.

Release points: the states over open water (``release_candidates``) are where a ship can put a
vehicle in; ``rank_candidates`` orders them by their forecast.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit, prange

from icenav.ocean.geometry import Geometry
from icenav.ocean.regions import Region
from icenav.planning.flowstats import FlowStatistics
from icenav.planning.lattice import Lattice, StateLocator
from icenav.planning.mdp import GuidanceMDP, dwell_targets
from icenav.planning.store import PolicyStore

#: Step outcome codes of ``step_outcomes`` (end regions are their index, 0 and up).
UNDER_WAY, LOST = -1, -2
#: Landing points handled per block by ``flow_model_operator`` (memory: up to 300 bytes each).
BLOCK_POINTS = 1 << 18


@dataclass(frozen=True, eq=False)
class ReachForecast:
    """The outcome probabilities of a policy from every state, within a horizon.

    Attributes:
        reach: (n_states, n_regions) probability of reaching each end region within
            ``decisions`` decision periods.
        lost: (n_states,) probability of failure (leaving navigable water, swept out) within
            the horizon.
        mean_arrival_decisions: (n_states,) E[T | arrival within the horizon], decision periods
            (NaN where no arrival is possible).
        tracked_states: (m,) states whose arrival-time distribution is kept.
        arrival_cdf: (decisions + 1, m) probability of arrival (any region) within k
            decisions from each tracked state, k = 0..decisions.
        decisions: H, decision periods in the horizon.
        decision_period_s: δ, s.
        region_names: name of each end region.
        method: how the forecast was made (``ForecastOperator.method``).
    """

    reach: np.ndarray
    lost: np.ndarray
    mean_arrival_decisions: np.ndarray
    tracked_states: np.ndarray
    arrival_cdf: np.ndarray
    decisions: int
    decision_period_s: float
    region_names: tuple[str, ...]
    method: str

    @property
    def reach_any(self) -> np.ndarray:
        """(n_states,) probability of reaching some end region within the horizon."""
        return self.reach.sum(axis=1)

    @property
    def timed_out(self) -> np.ndarray:
        """(n_states,) probability of being still under way at the end of the horizon."""
        return np.maximum(1.0 - self.reach_any - self.lost, 0.0)

    def median_arrival_h(self, state: int) -> float | None:
        """Median arrival time (h) from a tracked ``state`` among the vehicles that arrive
        within the horizon: the first k with A_k ≥ A_H / 2, times δ; None if none arrive."""
        where = np.flatnonzero(self.tracked_states == state)
        if where.size == 0:
            raise ValueError(f"state {state} is not tracked (tracked: "
                             f"{self.tracked_states.tolist()})")
        cdf = self.arrival_cdf[:, where[0]]
        if cdf[-1] <= 0.0:
            return None
        return float(np.argmax(cdf >= 0.5 * cdf[-1])) * self.decision_period_s / 3600.0

    def at(self, state: int) -> dict:
        """JSON-ready outcome probabilities from ``state`` (arrival times in h)."""
        mean = self.mean_arrival_decisions[state]
        result = {
            "reached": float(self.reach_any[state]),
            "reached_by_region": {name: float(p) for name, p in
                                  zip(self.region_names, self.reach[state], strict=True)},
            "lost": float(self.lost[state]),
            "timed_out": float(self.timed_out[state]),
            "mean_arrival_h": None if np.isnan(mean) else
            float(mean * self.decision_period_s / 3600.0),
            "horizon_decisions": self.decisions,
            "method": self.method,
        }
        if state in self.tracked_states:
            result["median_arrival_h"] = self.median_arrival_h(state)
        return result

    @classmethod
    def of_one_state(cls, reach: np.ndarray, lost: float, arrival_cdf: np.ndarray,
                     operator: ForecastOperator) -> ReachForecast:
        """The forecast of one state (index 0, tracked) from its reach per region, loss and
        arrival-time distribution over k = 0..H decisions (``forecast_from``)."""
        decisions = arrival_cdf.size - 1
        arrived = float(arrival_cdf[-1])
        mean = decisions - arrival_cdf[:-1].sum() / arrived if arrived > 0.0 else np.nan
        return cls(reach=np.asarray(reach, dtype=np.float64).reshape(1, -1),
                   lost=np.array([lost]), mean_arrival_decisions=np.array([mean]),
                   tracked_states=np.array([0]), arrival_cdf=arrival_cdf.reshape(-1, 1),
                   decisions=decisions, decision_period_s=operator.decision_period_s,
                   region_names=operator.region_names, method=operator.method)


@dataclass(frozen=True, eq=False)
class ForecastOperator:
    """One decision period of a fixed policy, backward (module docstring).

    Attributes:
        interpolation: (n, n) CSR M, the weights of the operator's states at which each
            state's landing points that go on take A_k (non-negative and a chain's
            transition probabilities for ``of_chain``; signed for ``flow_model_operator``).
        arrival: (n, n_regions) probability that the period from a state ends in each region.
        lost: (n,) probability that it ends in failure.
        policy_state: (n_policy_states,) the operator's state at each state of the policy's
            lattice (the forecast is reported there).
        decision_period_s: δ, s.
        region_names: name of each end region (the columns of ``arrival``).
        method: how the operator was made, for the record.
    """

    interpolation: sp.csr_matrix
    arrival: np.ndarray
    lost: np.ndarray
    policy_state: np.ndarray
    decision_period_s: float
    region_names: tuple[str, ...]
    method: str

    @classmethod
    def of_chain(cls, mdp: GuidanceMDP, action: np.ndarray) -> ForecastOperator:
        """The MDP's own chain under the policy ``action`` (``GuidanceMDP.policy_chain``)."""
        chain = mdp.policy_chain(action)
        return cls(interpolation=chain.transitions, arrival=chain.arrival, lost=chain.lost,
                   policy_state=np.arange(mdp.n_states), decision_period_s=mdp.decision_period_s,
                   region_names=tuple(mdp.lattice.region_names),
                   method="the MDP's chain on its lattice")


def open_sea(geometry: Geometry, sea_margin_m: float | None) -> np.ndarray:
    """(ny, nx) the open-sea columns (``Geometry.sea``) at the planner's sea margin, m; none
    where the margin is None."""
    if sea_margin_m is None:
        return np.zeros_like(geometry.wet)
    return geometry.sea(sea_margin_m)


def step_outcomes(geometry: Geometry, regions: Sequence[Region], sea: np.ndarray,
                  box: Lattice, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(n,) int64 outcome of decision periods that end at (x, y, z), m: ``LOST`` outside
    ``box``'s horizontal extent, outside navigable water or over the open sea (``sea``,
    ``open_sea``); else the index of the first end region that holds
    the point; else ``UNDER_WAY``."""
    inside = (x >= box.x[0]) & (x <= box.x[-1]) & (y >= box.y[0]) & (y <= box.y[-1])
    j, i = geometry.column_of(x, y)
    ok = inside & geometry.navigable(x, y, z) & ~sea[j, i]
    outcome = np.where(ok, UNDER_WAY, LOST).astype(np.int64)
    for index, region in enumerate(regions):
        going = np.flatnonzero(outcome == UNDER_WAY)
        outcome[going[region.holds(geometry, x[going], y[going], z[going])]] = index
    return outcome


@njit(cache=True)
def _catmull_rom(t, w):
    """The four Catmull–Rom weights of nodes −1, 0, 1, 2 at fraction t ∈ [0, 1] of the
    interval between nodes 0 and 1, into ``w`` (they sum to 1; the outer two are ≤ 0)."""
    w[0] = 0.5 * (-t * t * t + 2.0 * t * t - t)
    w[1] = 0.5 * (3.0 * t * t * t - 5.0 * t * t + 2.0)
    w[2] = 0.5 * (-3.0 * t * t * t + 4.0 * t * t + t)
    w[3] = 0.5 * (t * t * t - t * t)


@njit(cache=True)
def _landing_rows(x, y, outcome, level, point_weight, n_samples, state_index, node_region, x0,
                  y0, stride, n_regions, scratch, touched_mark):
    """The operator's rows for a block of states (``n_samples`` landing points per state,
    state-major, each with its probability in ``point_weight``): per state, lost and arrived
    mass by outcome and, for the points that go on, the interpolation weights of the
    forecast-lattice nodes at the state's target level ``level`` (module docstring:
    Catmull–Rom over the 4 × 4 nodes around the point where all are states or end nodes, else
    bilinear over its cell's vertices that are, renormalised). A state's weight goes to the
    matrix, merged per state in ``scratch`` and
    ``touched_mark`` (one entry per state, zero and False, left so); an end node's (its region
    in ``node_region``) to the arrivals, as A_k is 1 there. Returns (indptr, columns, weights,
    arrival, lost, orphans): orphans are the points whose cell has no such vertex."""
    n_block = x.size // n_samples
    ny, nx = state_index.shape[1], state_index.shape[2]
    indptr = np.zeros(n_block + 1, dtype=np.int64)
    columns = np.empty(16 * x.size, dtype=np.int64)
    weights = np.empty(16 * x.size, dtype=np.float64)
    arrival = np.zeros((n_block, n_regions))
    lost = np.zeros(n_block)
    orphans = np.empty(x.size, dtype=np.int64)
    touched = np.empty(16 * n_samples, dtype=np.int64)
    wx = np.empty(4)
    wy = np.empty(4)
    stencil = np.empty(16, dtype=np.int64)  # state, or −1 − region for an end node
    stencil_weight = np.empty(16)
    n_orphans = 0
    count = 0
    for b in range(n_block):
        n_touched = 0
        lv = level[b]
        for k in range(n_samples):
            p = b * n_samples + k
            if outcome[p] == LOST:
                lost[b] += point_weight[p]
                continue
            if outcome[p] >= 0:
                arrival[b, outcome[p]] += point_weight[p]
                continue
            px = (x[p] - x0) / stride
            py = (y[p] - y0) / stride
            i = min(max(int(np.floor(px)), 0), nx - 2)
            j = min(max(int(np.floor(py)), 0), ny - 2)
            fx = min(max(px - i, 0.0), 1.0)
            fy = min(max(py - j, 0.0), 1.0)
            n_stencil = 0
            if 1 <= i and i + 2 < nx and 1 <= j and j + 2 < ny:
                _catmull_rom(fx, wx)
                _catmull_rom(fy, wy)
                for dj in range(4):
                    for di in range(4):
                        s = state_index[lv, j - 1 + dj, i - 1 + di]
                        r = node_region[lv, j - 1 + dj, i - 1 + di]
                        if s < 0 and r < 0:
                            n_stencil = -1
                            break
                        stencil[n_stencil] = s if s >= 0 else -1 - r
                        stencil_weight[n_stencil] = wx[di] * wy[dj]
                        n_stencil += 1
                    if n_stencil < 0:
                        n_stencil = 0
                        break
            if n_stencil == 0:
                total = 0.0
                for v in range(4):
                    s = state_index[lv, j + v // 2, i + v % 2]
                    r = node_region[lv, j + v // 2, i + v % 2]
                    if s >= 0 or r >= 0:
                        stencil[n_stencil] = s if s >= 0 else -1 - r
                        stencil_weight[n_stencil] = ((fx if v % 2 else 1.0 - fx)
                                                     * (fy if v // 2 else 1.0 - fy))
                        total += stencil_weight[n_stencil]
                        n_stencil += 1
                if total <= 0.0:
                    orphans[n_orphans] = p
                    n_orphans += 1
                    continue
                for m in range(n_stencil):
                    stencil_weight[m] /= total
            for m in range(n_stencil):
                s = stencil[m]
                if s < 0:
                    arrival[b, -1 - s] += point_weight[p] * stencil_weight[m]
                    continue
                if not touched_mark[s]:
                    touched_mark[s] = True
                    touched[n_touched] = s
                    n_touched += 1
                scratch[s] += point_weight[p] * stencil_weight[m]
        for m in range(n_touched):
            s = touched[m]
            columns[count] = s
            weights[count] = scratch[s]
            scratch[s] = 0.0
            touched_mark[s] = False
            count += 1
        indptr[b + 1] = count
    return (indptr, columns[:count].copy(), weights[:count].copy(), arrival, lost,
            orphans[:n_orphans].copy())


def forecast_lattice(lattice: Lattice, geometry: Geometry, regions: Sequence[Region],
                     refinement: int, sea_margin_m: float | None) -> Lattice:
    """The lattice ``refinement`` times finer horizontally than ``lattice`` over its box (the
    same levels, depth rating, end regions and sea margin): node (j·r, i·r) of it is node
    (j, i) of ``lattice``."""
    if refinement == 1:
        return lattice

    def finer(axis: np.ndarray) -> np.ndarray:
        return axis[0] + (axis[1] - axis[0]) / refinement * np.arange(
            (axis.size - 1) * refinement + 1)

    return Lattice.on_axes(geometry, regions, finer(lattice.x), finer(lattice.y), lattice.z,
                           lattice.stride_z_m, lattice.depth_rating_m,
                           sea_margin_m=sea_margin_m)


def flow_model_operator(store: PolicyStore, statistics: FlowStatistics, geometry: Geometry,
                        regions: Sequence[Region], *, decision_period_s: float,
                        sea_margin_m: float | None, refinement: int,
                        dwell: np.ndarray | None = None) -> ForecastOperator:
    """The policy of ``store`` flown in the planning model (module docstring), backward on the
    forecast lattice ``refinement`` times finer than the policy's.

    Args:
        store: the solved policy and its lattice.
        statistics: the flow samples the policy was planned with, at the policy lattice's
            states (``FlowStatistics.as_planned``).
        geometry, regions: the planning model's navigable water and end regions (local m).
        decision_period_s: δ, s.
        sea_margin_m: the planner's sea margin (``Geometry.sea``), m; None: no open sea.
        refinement: forecast-lattice nodes per policy-lattice stride (1: the policy's lattice).
        dwell: the dwell transition's φ by level offset (``planning.mdp.dwell_fractions``);
            None or empty: the paper's transition. With it each state's landing points are
            its policy state's samples, weighing 1 − φ, and those of the dwell target
            (``planning.mdp.dwell_targets``), weighing φ.
    """
    if isinstance(refinement, bool) or not isinstance(refinement, (int, np.integer)) \
            or refinement < 1:
        raise ValueError(f"refinement must be a whole number of at least 1, got {refinement!r}")
    lattice = store.lattice
    statistics.check_matches(lattice)
    fine = forecast_lattice(lattice, geometry, regions, int(refinement), sea_margin_m)
    j, i = np.divmod(lattice.state_column, lattice.x.size)
    policy_state = fine.state_index[lattice.state_level, j * refinement,
                                    i * refinement].astype(np.int64)
    if np.any(policy_state < 0):
        raise ValueError("the forecast lattice lacks a state at some policy-lattice state")
    sea = open_sea(geometry, sea_margin_m)
    x, y, z = fine.state_positions()
    nearest = store.nearest_state(x, y, z)[0]
    level = store.action[nearest]
    n, n_regions = fine.n_states, len(regions)
    mixed = dwell is not None and np.size(dwell) > 0
    n_samples = statistics.n_samples * (2 if mixed else 1)  # landing points per state
    u = statistics.u.astype(np.float64) * decision_period_s
    v = statistics.v.astype(np.float64) * decision_period_s
    scratch, touched_mark = np.zeros(n), np.zeros(n, dtype=np.bool_)
    block = max(1, BLOCK_POINTS // n_samples)
    pieces, arrival, lost, orphan_rows, orphan_points = [], [], [], [], []
    for first in range(0, n, block):
        rows = slice(first, min(n, first + block))
        source = nearest[rows]
        du, dv = u[source], v[source]
        weight = np.broadcast_to(statistics.sample_weight, du.shape)
        if mixed:
            target, phi = dwell_targets(lattice, dwell, source, level[rows])
            at = np.where(target >= 0, target, source)
            du, dv = np.hstack([du, u[at]]), np.hstack([dv, v[at]])
            weight = np.hstack([weight * (1.0 - phi[:, None]), weight * phi[:, None]])
        xs = (x[rows, None] + du).ravel()
        ys = (y[rows, None] + dv).ravel()
        zs = np.repeat(lattice.z[level[rows]], n_samples)
        point_weight = np.ascontiguousarray(weight, dtype=np.float64).ravel()
        outcome = step_outcomes(geometry, regions, sea, lattice, xs, ys, zs)
        indptr, columns, weights, arrived, gone, orphans = _landing_rows(
            xs, ys, outcome, level[rows], point_weight, n_samples, fine.state_index,
            fine.region, float(fine.x[0]), float(fine.y[0]), fine.stride_xy, n_regions, scratch,
            touched_mark)
        pieces.append(sp.csr_matrix((weights, columns, indptr), shape=(indptr.size - 1, n)))
        arrival.append(arrived)
        lost.append(gone)
        orphan_rows.append(first + orphans // n_samples)
        orphan_points.append((xs[orphans], ys[orphans], zs[orphans], point_weight[orphans]))
    interpolation = sp.vstack(pieces, format="csr")
    rows = np.concatenate(orphan_rows)
    if rows.size:
        ox, oy, oz, ow = (np.concatenate(a) for a in zip(*orphan_points, strict=True))
        target = StateLocator(x, y, z).query(ox, oy, oz)[0]
        interpolation = (interpolation + sp.csr_matrix((ow, (rows, target)), shape=(n, n))
                         ).tocsr()
    return ForecastOperator(
        interpolation=interpolation, arrival=np.concatenate(arrival), lost=np.concatenate(lost),
        policy_state=policy_state, decision_period_s=float(decision_period_s),
        region_names=tuple(r.name for r in regions),
        method=f"the flow model, cubic on a lattice of stride {fine.stride_xy:.0f} m ("
               + ("the policy's)" if refinement == 1 else
                  f"{refinement}x finer than the policy's)"))


@njit(parallel=True, cache=True)
def _iterate(indptr, indices, data, step, decisions, tracked, n_regions):
    """A_{k+1} = clip(e + M · A_k, 0, 1) for k < ``decisions`` from A_0 = 0 (``step`` holds e
    per column; M in CSR), parallel over rows. Returns (A_H, Σ_{k<H} of A_k summed over the
    first ``n_regions`` columns, (decisions + 1, len(tracked)) that sum at the ``tracked``
    rows after each k)."""
    n, width = step.shape
    current = np.zeros((n, width))
    following = np.empty((n, width))
    arrived_sum = np.zeros(n)
    cdf = np.zeros((decisions + 1, tracked.size))
    for k in range(1, decisions + 1):
        for s in prange(n):
            total = 0.0
            for c in range(n_regions):
                total += current[s, c]
            arrived_sum[s] += total
            for c in range(width):
                acc = step[s, c]
                for e in range(indptr[s], indptr[s + 1]):
                    acc += data[e] * current[indices[e], c]
                following[s, c] = min(max(acc, 0.0), 1.0)
        current, following = following, current
        for t in range(tracked.size):
            total = 0.0
            for c in range(n_regions):
                total += current[tracked[t], c]
            cdf[k, t] = total
    return current, arrived_sum, cdf


def _check_decisions(decisions) -> None:
    """A ValueError unless ``decisions`` is a whole number of decision periods, at least 1."""
    if isinstance(decisions, bool) or not isinstance(decisions, (int, np.integer)) \
            or decisions < 1:
        raise ValueError(f"decisions must be a positive number of decision periods, got "
                         f"{decisions!r}")


def forecast_reach(operator: ForecastOperator, decisions: int,
                   tracked_states: Sequence[int] = ()) -> ReachForecast:
    """The outcome probabilities of ``operator``'s policy within ``decisions`` decision periods
    at every policy-lattice state (module docstring); the arrival-time distribution is kept for
    ``tracked_states`` (policy-lattice states)."""
    _check_decisions(decisions)
    where = operator.policy_state
    tracked = np.asarray(tracked_states, dtype=np.int64).reshape(-1)
    if tracked.size and (tracked.min() < 0 or tracked.max() >= where.size):
        raise ValueError(f"tracked_states must be state indices below {where.size}, got "
                         f"{tracked.tolist()}")
    # columns: the end regions, then failure
    step = np.column_stack([operator.arrival, operator.lost])
    m = operator.interpolation
    outcome, arrived_sum, cdf = _iterate(m.indptr.astype(np.int64), m.indices.astype(np.int32),
                                         m.data.astype(np.float64), step, int(decisions),
                                         where[tracked], operator.arrival.shape[1])
    n_regions = operator.arrival.shape[1]
    reach = np.minimum(outcome[where, :n_regions], 1.0)
    arrived = reach.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(arrived > 0.0, decisions - arrived_sum[where] / arrived, np.nan)
    return ReachForecast(reach=reach, lost=np.minimum(outcome[where, n_regions], 1.0),
                         mean_arrival_decisions=mean, tracked_states=tracked, arrival_cdf=cdf,
                         decisions=int(decisions),
                         decision_period_s=operator.decision_period_s,
                         region_names=operator.region_names, method=operator.method)


#: ``forecast_from`` drops the probability mass of a state once it is below this (at most
#: this times the states and the decisions in all; from the built-in start the reach agrees
#: with a floor of 1e-18 to ten digits, in 0.43 of the time).
MASS_FLOOR = 1e-15


@njit(cache=True)
def _propagate(indptr, indices, data, arrival, lost, start, decisions, floor):
    """The mass p_k of one unit at ``start`` carried forward, p_{k+1} = p_k · M (M in CSR),
    touching only the states that hold mass; returns (reach per region, lost, (decisions + 1)
    arrival-time distribution)."""
    n, n_regions = arrival.shape
    mass = np.zeros(n)
    following = np.zeros(n)
    live = np.empty(n, dtype=np.int64)
    reached = np.empty(n, dtype=np.int64)
    marked = np.zeros(n, dtype=np.bool_)
    reach = np.zeros(n_regions)
    gone = 0.0
    cdf = np.zeros(decisions + 1)
    mass[start] = 1.0
    live[0] = start
    n_live = 1
    for k in range(1, decisions + 1):
        n_reached = 0
        for q in range(n_live):
            s = live[q]
            m = mass[s]
            mass[s] = 0.0
            for c in range(n_regions):
                reach[c] += m * arrival[s, c]
            gone += m * lost[s]
            for e in range(indptr[s], indptr[s + 1]):
                t = indices[e]
                following[t] += m * data[e]
                if not marked[t]:
                    marked[t] = True
                    reached[n_reached] = t
                    n_reached += 1
        n_live = 0
        for q in range(n_reached):
            t = reached[q]
            marked[t] = False
            if abs(following[t]) > floor:
                mass[t] = following[t]
                live[n_live] = t
                n_live += 1
            following[t] = 0.0
        cdf[k] = reach.sum()
    return reach, gone, cdf


def forecast_from(operator: ForecastOperator, state: int, decisions: int) -> ReachForecast:
    """The outcome probabilities within ``decisions`` decision periods from one policy-lattice
    ``state`` (a ``ReachForecast`` of that state alone, index 0, tracked): its unit of
    probability carried forward through ``operator``, p_{k+1} = p_k · M, which touches only
    the states the mass reaches (on the built-in scenario 6 % of the work of
    ``forecast_reach``, which finds every state's at once). The two are the same sums, but for
    ``forecast_reach``'s clipping of A_k to [0, 1] against the cubic weights' overshoot and
    the mass below ``MASS_FLOOR`` dropped here: from the built-in start they give 98.73 and
    98.72 % at the default refinement 2, 99.32 and 99.94 % at refinement 1, whose coarser
    lattice overshoots more (``benchmarks/bench_forecast.py``)."""
    _check_decisions(decisions)
    if not 0 <= state < operator.policy_state.size:
        raise ValueError(f"state must be a state index below {operator.policy_state.size}, "
                         f"got {state}")
    m = operator.interpolation
    reach, lost, cdf = _propagate(m.indptr.astype(np.int64), m.indices.astype(np.int64),
                                  m.data.astype(np.float64),
                                  np.ascontiguousarray(operator.arrival, dtype=np.float64),
                                  np.ascontiguousarray(operator.lost, dtype=np.float64),
                                  int(operator.policy_state[state]), int(decisions), MASS_FLOOR)
    return ReachForecast.of_one_state(np.clip(reach, 0.0, 1.0), float(np.clip(lost, 0.0, 1.0)),
                                      cdf, operator)


def fly_flow_model(store: PolicyStore, statistics: FlowStatistics, geometry: Geometry,
                   regions: Sequence[Region], start_xyz: tuple[float, float, float], n: int,
                   decisions: int, *, decision_period_s: float, sea_margin_m: float | None,
                   rng: np.random.Generator, dwell: np.ndarray | None = None) -> np.ndarray:
    """The Monte Carlo of the planning model (module docstring) in continuous space: ``n``
    vehicles from ``start_xyz`` (local m) for ``decisions`` decision periods, each drawing its
    own flow sample every period (with the dwell transition, ``dwell`` as in
    ``flow_model_operator``: from the dwell target's samples with probability φ). Returns
    (n,) int64 outcomes: the end region's index, ``LOST``, or ``UNDER_WAY`` (timed out)."""
    statistics.check_matches(store.lattice)
    levels = store.lattice.z
    sea = open_sea(geometry, sea_margin_m)
    x, y, z = (np.full(n, float(a)) for a in start_xyz)
    outcome = np.full(n, UNDER_WAY, dtype=np.int64)
    for _ in range(decisions):
        alive = np.flatnonzero(outcome == UNDER_WAY)
        if alive.size == 0:
            break
        state = store.nearest_state(x[alive], y[alive], z[alive])[0]
        action = store.action[state]
        sample = rng.choice(statistics.n_samples, size=alive.size, p=statistics.sample_weight)
        drift = state
        if dwell is not None and np.size(dwell):
            target, phi = dwell_targets(store.lattice, dwell, state, action)
            drift = np.where(rng.random(alive.size) < phi, target, state)
        x[alive] += statistics.u[drift, sample] * decision_period_s
        y[alive] += statistics.v[drift, sample] * decision_period_s
        z[alive] = levels[action]
        outcome[alive] = step_outcomes(geometry, regions, sea, store.lattice, x[alive],
                                       y[alive], z[alive])
    return outcome


def release_candidates(lattice: Lattice, geometry: Geometry) -> np.ndarray:
    """States (indices) over open water: their column is wet and not under the ice."""
    x, y, _ = lattice.state_positions()
    j, i = geometry.column_of(x, y)
    return np.flatnonzero(geometry.wet[j, i] & ~geometry.ice[j, i])


def rank_candidates(forecast: ReachForecast, candidates: np.ndarray) -> np.ndarray:
    """``candidates`` best first: highest reach probability, then shortest mean arrival."""
    mean = np.nan_to_num(forecast.mean_arrival_decisions[candidates], nan=np.inf)
    return candidates[np.lexsort((mean, -forecast.reach_any[candidates]))]
