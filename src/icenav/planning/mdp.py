"""The guidance MDP on the lattice (paper: "Continuous-space MDP" and "ADP Solution").

States are the lattice's ``STATE`` nodes s = (x, y, z). An action is a target level a (index
into the lattice's z levels) with

    −δ · descent_rate ≤ z_a − z < δ · ascent_rate        (z up positive; a = z, staying, included)

and (x, y, z_a) a state or an end-region node (so a vehicle may aim at the depth of an end
region in its own column). For each flow sample (u, v) of the state (``FlowStatistics``) the
next position is s' = (x + u·δ, y + v·δ, z_a), each sample weighing its
``FlowStatistics.sample_weight`` (1 / n_samples for one record, paper eqs. 2–3; per source for
pooled records). Its value is interpolated over the lattice (paper eq. 6): because z' = z_a
lies exactly on a lattice level, the 3-D cell around s' degenerates to the horizontal cell on
that level, and s' takes the inverse-distance weights λ ∝ 1/‖s' − v‖ of that cell's 4 vertices
(a point on a vertex takes it whole). A vertex that is an end-region node is worth its region's
lump reward; a vertex that is neither state nor end node, or an s' outside navigable water
(``Geometry.navigable(x', y', z_a)`` false) or outside the domain, is failure, worth
``failure_value``: ``failure_penalty`` less the hotel cost of the rest of the horizon,
e_h/(1 − γ) (``failure_pays_hotel``), so that a lost vehicle never costs less than one that
survives forever without ascending. Terminal rewards are lump sums collected on arrival
(discounted by γ like any next-step value); the terminals absorb with no further reward.

Reward: r(s, a) = −e_h − α_b · max(z_a − z, 0), with e_h = hotel_power_w · δ / 1000 ·
energy_weight_per_kj and α_b = ascent_energy_j_per_m / 1000 · energy_weight_per_kj.

Structure (no per-action matrices): z' = z_a exactly and the horizontal displacement depends only
on the current state, so one sparse horizontal kernel K (rows: (state, band) pairs, columns:
lattice columns) serves every action. A sample's *band* is the range of levels at which its s'
is navigable — floor(x', y') ≤ z_a ≤ ceiling(x', y') is a contiguous range — and a state's samples
are grouped by band. With W = Vext − penalty (Vext: the (columns × levels) value field with the
terminal values filled in, so W = 0 at failure nodes) and Σλ = 1:

    Q(s, a) = r(s, a) + γ · (penalty + Σ_{rows of s whose band holds a} (K @ W)[row, a]),

then infeasible actions are masked (−inf). The compiled backups below evaluate this directly.

Dwell transition (``PlannerConfig.transition = "dwell"``; the paper's is the default): a
vehicle commanded to another level gets there long before the period ends (with δ = 4 h and
τ = 20 min it covers 11/12 of a 25 m move on average), so most of its drift is at the target
depth, not the start's. Its displacement is δ · ((1 − φ) · u(z) + φ · u(z_a)), φ the mean
fraction of the way covered (``dwell_fractions``), and the transition mixes the two depths'
samples with those weights: with probability φ the sample is one of the state t = (x, y, z_a)
of the same column, whose rows with a in their band give (K @ W)[row, a] at t. With
hold(t) that term for t at its own level (``hold_values``),

    Q(s, a) = r(s, a) + γ · (penalty + (1 − φ) · acc_s(a) + φ · hold(t)),

acc_s(a) the paper's sum above; actions into an end node of the column keep the paper's
transition. The policy's linear system (``policy_rows``) merges t's rows, weighted φ, with
s's own, weighted 1 − φ.

Risk-averse backup (``PlannerConfig.risk_level`` α < 1): every flow sample k of s has a kernel
row of its own, with mass p_k (its weight), and the expectation above becomes the lower-tail
CVaR of the next-step offset value,

    Q(s, a) = r(s, a) + γ · (penalty + ρ[W_k(a)]),   W_k(a) = (K @ W)[row k, a] / p_k,
    ρ = (1 − λ) · mean + λ · CVaR_α                      (λ: ``PlannerConfig.risk_weight``),

W_k(a) = 0 (failure) where the sample's band misses a, and the mass of samples outside the
domain at 0 too; CVaR_α is the mean of the lowest α of probability. ρ is monotone and
translation-equivariant, so this Bellman operator is a γ-contraction and every solver but the
exact, linear policy iteration applies unchanged; α = 1 is the expectation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from numba import njit, prange

from icenav.config import PlannerConfig, VehicleConfig
from icenav.ocean.geometry import Geometry
from icenav.planning.flowstats import FlowStatistics
from icenav.planning.lattice import VERTEX_SNAP_FRACTION, Lattice, NodeKind

#: Samples handled together when building the kernel (bounds the temporary memory to ~100 MB).
KERNEL_BLOCK_SAMPLES = 1 << 20
#: States per parallel work item of the compiled backups.
BACKUP_CHUNK = 256


def energy_costs(planner: PlannerConfig, vehicle: VehicleConfig) -> tuple[float, float]:
    """(e_h, α_b): hotel cost per decision step and ascent cost per metre, reward units."""
    weight = planner.energy_weight_per_kj
    hotel = vehicle.hotel_power_w * planner.decision_period_s / 1000.0 * weight
    ascent = vehicle.ascent_energy_j_per_m / 1000.0 * weight
    return hotel, ascent


def dwell_fractions(lattice: Lattice, planner: PlannerConfig, vehicle: VehicleConfig
                    ) -> np.ndarray:
    """φ of the dwell transition by level offset: entry L − 1 + d (L levels) is for a target d
    levels below the state's (d < 0: above); empty for the paper's transition.

    Without a vertical current the depth law (``simulation.vehicle.buoyancy_speed``) closes
    the remaining distance e at rate r (the ascent or descent rate) while e > τ·r, then
    exponentially with time constant τ. Taking the current to vary linearly with depth
    between the two levels, the displacement over the period δ is
    δ · ((1 − φ) · u(z) + φ · u(z_a)), with φ = 1 − ∫_0^δ e(t) dt / (|z_a − z| · δ) the mean
    fraction of the way covered. The transition mixes the two depths' flow samples with these
    weights (``_mix_dwell``), so its mean displacement is that one. φ = 0 for d = 0."""
    n_levels = lattice.n_levels
    if planner.transition == "paper":
        return np.empty(0)
    delta, tau = planner.decision_period_s, vehicle.depth_time_constant_s
    offset = np.arange(-(n_levels - 1), n_levels)
    distance = np.abs(offset) * lattice.stride_z_m
    rate = np.where(offset < 0, vehicle.ascent_rate_m_s, vehicle.descent_rate_m_s)
    linear_time = np.minimum(np.maximum(distance - tau * rate, 0.0) / rate, delta)
    linear = distance * linear_time - 0.5 * rate * linear_time**2
    tail = np.minimum(distance, tau * rate) * tau * (
        1.0 - np.exp(-(delta - linear_time) / tau))
    tail = np.where(linear_time < delta, tail, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        phi = 1.0 - (linear + tail) / (distance * delta)
    return np.where(distance > 0, phi, 0.0)


def dwell_targets(lattice: Lattice, dwell: np.ndarray, state: np.ndarray, action: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(t, φ) of the dwell transition (``dwell``: ``dwell_fractions``, empty for the paper's
    transition) for states ``state`` taking levels ``action``: the state of the same column
    at the target level, whose flow samples the period's drift takes with probability φ
    (−1 and 0 where the paper's transition holds)."""
    if not np.size(dwell):
        return np.full(np.shape(state), -1, dtype=np.int64), np.zeros(np.shape(state))
    phi = np.asarray(dwell)[action - lattice.state_level[state] + lattice.n_levels - 1]
    target = lattice.column_states()[lattice.state_column[state], action]
    phi = np.where(target >= 0, phi, 0.0)
    return np.where(phi > 0, target, -1), phi


def failure_value(planner: PlannerConfig, vehicle: VehicleConfig) -> float:
    """The lump reward of failure (reward units): ``planner.failure_penalty``, less the hotel
    cost of the rest of the horizon, e_h/(1 − γ), when ``planner.failure_pays_hotel``, so that
    surviving forever without ascending (−e_h/(1 − γ)) is never worse than being lost."""
    if not planner.failure_pays_hotel:
        return float(planner.failure_penalty)
    hotel, _ = energy_costs(planner, vehicle)
    return float(planner.failure_penalty) - hotel / (1.0 - planner.discount)


def incentive_problems(planner: PlannerConfig, vehicle: VehicleConfig,
                       region_rewards: dict[str, float]) -> list[str]:
    """Why these settings would make the optimum give a vehicle up, each naming its keys: being
    lost worth more than surviving the horizon, or an end region (name -> lump reward) worth no
    more than being lost or than surviving. Empty when there is no such incentive."""
    hotel, _ = energy_costs(planner, vehicle)
    surviving = -hotel / (1.0 - planner.discount)
    lost = failure_value(planner, vehicle)
    cost_keys = (f"vehicle.hotel_power_w = {vehicle.hotel_power_w:g} W × "
                 f"planner.decision_period_s = {planner.decision_period_s:g} s × "
                 f"planner.energy_weight_per_kj = {planner.energy_weight_per_kj:g} per kJ, "
                 f"planner.discount = {planner.discount:g}")
    problems = []
    if lost > surviving:
        problems.append(
            f"planner.failure_penalty = {planner.failure_penalty:g} with "
            "planner.failure_pays_hotel = false makes being lost worth more than surviving "
            f"the horizon, −e_h/(1 − γ) = {surviving:.4g} ({cost_keys}): the MDP will lose "
            "vehicles on purpose; set planner.failure_pays_hotel = true or a failure_penalty "
            f"below {surviving:.4g}")
    for name, reward in region_rewards.items():
        if reward <= lost:
            problems.append(f"end region {name!r}: its reward {reward:g} is worth no more than "
                            f"being lost ({lost:.4g}): the MDP will not aim for it")
        elif reward < surviving:
            problems.append(f"end region {name!r}: its reward {reward:g} is worth less than "
                            f"surviving the horizon ({surviving:.4g}, {cost_keys}): the MDP "
                            "would rather never arrive")
    return problems


# ----------------------------------------------------------------------------- compiled backups
@njit(cache=True, inline="always")
def _accumulate(s, state_rows, row_lo, row_hi, indptr, indices, data, w_field, lo_a, hi_a, acc):
    """acc[a] = Σ over rows of s whose band holds a of (K @ W)[row, a], for a in lo_a..hi_a."""
    for a in range(lo_a, hi_a + 1):
        acc[a] = 0.0
    for r in range(state_rows[s], state_rows[s + 1]):
        lo = max(row_lo[r], lo_a)
        hi = min(row_hi[r], hi_a)
        if lo > hi:
            continue
        target = acc[lo:hi + 1]
        for e in range(indptr[r], indptr[r + 1]):
            w = data[e]
            source = w_field[indices[e], lo:hi + 1]
            for t in range(target.size):  # slices from 0: the compiler vectorises this loop
                target[t] += w * source[t]


#: Ranges of at most this many samples are finished by insertion sort in ``_lower_tail_mean``.
TAIL_SORT_SIZE = 16


@njit(cache=True, inline="always")
def _swap(values, masses, i, j):
    values[i], values[j] = values[j], values[i]
    masses[i], masses[j] = masses[j], masses[i]


@njit(cache=True)
def _lower_tail_mean(values, masses, n, alpha):
    """CVaR_α of the lower tail: the mean of the lowest ``alpha`` of probability of the
    distribution with ``values[:n]`` and probabilities ``masses[:n]`` (summing to 1).

    A weighted quickselect (expected O(n)): a three-way partition around a median-of-three
    pivot keeps whichever part holds the α-quantile, adding the mass and mass-weighted sum of
    every part that lies wholly below it; short ranges are sorted. Reorders both arrays.
    """
    lo, hi = 0, n
    taken = 0.0
    total = 0.0
    while hi > lo:
        if hi - lo <= TAIL_SORT_SIZE:
            for i in range(lo + 1, hi):
                j = i
                while j > lo and values[j - 1] > values[j]:
                    _swap(values, masses, j - 1, j)
                    j -= 1
            for i in range(lo, hi):
                take = min(masses[i], alpha - taken)
                if take <= 0.0:
                    break
                total += take * values[i]
                taken += take
            break
        a, b, c = values[lo], values[(lo + hi) // 2], values[hi - 1]
        pivot = max(min(a, b), min(max(a, b), c))
        below, i, above = lo, lo, hi
        while i < above:
            if values[i] < pivot:
                _swap(values, masses, i, below)
                below += 1
                i += 1
            elif values[i] > pivot:
                above -= 1
                _swap(values, masses, i, above)
            else:
                i += 1
        low_mass = 0.0
        low_sum = 0.0
        for k in range(lo, below):
            low_mass += masses[k]
            low_sum += masses[k] * values[k]
        if taken + low_mass >= alpha:  # the quantile lies below the pivot
            hi = below
            continue
        taken += low_mass
        total += low_sum
        equal_mass = 0.0
        for k in range(below, above):
            equal_mass += masses[k]
        take = min(equal_mass, alpha - taken)
        total += take * pivot
        taken += take
        if taken >= alpha:
            break
        lo = above
    return total / taken if taken > 0.0 else 0.0


@njit(cache=True, inline="always")
def _accumulate_risk(s, state_rows, row_lo, row_hi, indptr, indices, data, row_mass, w_field,
                     lo_a, hi_a, alpha, risk_weight, acc, sample_values, tail_values,
                     tail_masses):
    """acc[a] = (1 − λ)·mean + λ·CVaR_α (λ = ``risk_weight``) over the flow samples of s (one
    kernel row each) of the next-step offset value: a sample whose band holds a is worth its
    vertex-weighted W, any other sample (and the mass of samples outside the domain) failure,
    W = 0; for a in lo_a..hi_a."""
    first, last = state_rows[s], state_rows[s + 1]
    m = last - first
    total = 0.0
    for q in range(m):
        r = first + q
        total += row_mass[r]
        for a in range(lo_a, hi_a + 1):
            sample_values[q, a] = 0.0
        lo = max(row_lo[r], lo_a)
        hi = min(row_hi[r], hi_a)
        if lo > hi:
            continue
        target = sample_values[q, lo:hi + 1]
        for e in range(indptr[r], indptr[r + 1]):
            w = data[e] / row_mass[r]
            source = w_field[indices[e], lo:hi + 1]
            for t in range(target.size):
                target[t] += w * source[t]
    rest = 1.0 - total
    for a in range(lo_a, hi_a + 1):
        mean = 0.0
        for q in range(m):
            tail_values[q] = sample_values[q, a]
            tail_masses[q] = row_mass[first + q]
            mean += tail_masses[q] * tail_values[q]
        n = m
        if rest > 1e-12:
            tail_values[n] = 0.0
            tail_masses[n] = rest
            n += 1
        tail = _lower_tail_mean(tail_values, tail_masses, n, alpha)
        acc[a] = tail if risk_weight == 1.0 else \
            (1.0 - risk_weight) * mean + risk_weight * tail


@njit(cache=True, inline="always")
def _backup_values(s, state_rows, row_lo, row_hi, indptr, indices, data, row_mass, w_field,
                   lo_a, hi_a, alpha, risk_weight, acc, sample_values, tail_values, tail_masses):
    """acc[a] for a in lo_a..hi_a: the expectation (α = 1) or the risk-averse mix of the mean
    and CVaR_α of the next-step W (``_accumulate_risk``)."""
    if alpha < 1.0:
        _accumulate_risk(s, state_rows, row_lo, row_hi, indptr, indices, data, row_mass,
                         w_field, lo_a, hi_a, alpha, risk_weight, acc, sample_values,
                         tail_values, tail_masses)
    else:
        _accumulate(s, state_rows, row_lo, row_hi, indptr, indices, data, w_field, lo_a, hi_a,
                    acc)


@njit(cache=True, inline="always")
def _scratch(max_rows, n_levels, alpha):
    """Per-worker buffers of the risk-averse backup (samples × levels, tail values, tail
    masses), for states of at most ``max_rows`` rows; empty for the expectation (α = 1)."""
    rows = max_rows if alpha < 1.0 else 0
    return np.empty((rows, n_levels)), np.empty(rows + 1), np.empty(rows + 1)


@njit(cache=True, inline="always")
def _hold_range(lo, hi, state_rows, row_lo, row_hi, indptr, indices, data, w_field,
                state_level, hold):
    """hold[t] = Σ over rows of t whose band holds its own level of (K @ W)[row, level(t)]:
    the next-step W of staying at t's level with t's flow samples, for t in lo..hi−1."""
    for t in range(lo, hi):
        level = state_level[t]
        total = 0.0
        for r in range(state_rows[t], state_rows[t + 1]):
            if row_lo[r] <= level <= row_hi[r]:
                for e in range(indptr[r], indptr[r + 1]):
                    total += data[e] * w_field[indices[e], level]
        hold[t] = total


@njit(cache=True, inline="always")
def _dwell_target(s, a, state_level, state_column, column_states, dwell):
    """(t, φ) of the dwell transition for action a at state s: the state of s's column at
    level a and the weight of its samples; (−1, 0) where the paper's transition holds
    (``dwell_targets`` for arrays)."""
    if dwell.size:
        phi = dwell[a + dwell.size // 2 - state_level[s]]
        if phi > 0.0:
            t = column_states[state_column[s], a]
            if t >= 0:
                return t, phi
    return -1, 0.0


@njit(cache=True, inline="always")
def _mix_dwell(s, acc, lo_a, hi_a, state_level, state_column, column_states, dwell, hold):
    """The dwell transition (``dwell_fractions``): acc[a] for a in lo_a..hi_a becomes
    (1 − φ)·acc[a] + φ·hold[t], t the state of s's column at level a (φ the fraction of the
    period spent drifting at the target depth); actions to end nodes keep the paper's."""
    for a in range(lo_a, hi_a + 1):
        t, phi = _dwell_target(s, a, state_level, state_column, column_states, dwell)
        if t >= 0:
            acc[a] += phi * (hold[t] - acc[a])


@njit(cache=True, inline="always")
def _q_value(a, level, acc, gamma, penalty, hotel, ascent_cost, stride_z):
    rise = (level - a) * stride_z
    return -hotel - ascent_cost * max(rise, 0.0) + gamma * (penalty + acc[a])


@njit(parallel=True, cache=True)
def hold_values(state_rows, row_lo, row_hi, indptr, indices, data, row_mass, max_rows,
                state_column, column_states, dwell, w_field, state_level):
    """``_hold_range`` of every state (parallel), for the dwell transition; empty when the
    model has none (``dwell`` empty)."""
    n = state_level.size if dwell.size else 0
    hold = np.empty(n)
    n_chunks = (n + BACKUP_CHUNK - 1) // BACKUP_CHUNK
    for c in prange(n_chunks):
        _hold_range(c * BACKUP_CHUNK, min(n, (c + 1) * BACKUP_CHUNK), state_rows, row_lo,
                    row_hi, indptr, indices, data, w_field, state_level, hold)
    return hold


@njit(parallel=True, cache=True)
def backup_jacobi(state_rows, row_lo, row_hi, indptr, indices, data, row_mass, max_rows,
                  state_column, column_states, dwell, w_field, act_lo, act_hi, feasible,
                  state_level, hold, gamma, penalty, hotel, ascent_cost, stride_z, alpha,
                  risk_weight, value_out, action_out):
    """One Bellman backup of every state from the offset field W (parallel over states);
    ``hold``: ``hold_values`` of the same W."""
    n = act_lo.size
    n_levels = w_field.shape[1]
    n_chunks = (n + BACKUP_CHUNK - 1) // BACKUP_CHUNK
    for c in prange(n_chunks):
        acc = np.empty(n_levels)
        sample_values, tail_values, tail_masses = _scratch(max_rows, n_levels, alpha)
        for s in range(c * BACKUP_CHUNK, min(n, (c + 1) * BACKUP_CHUNK)):
            lo_a, hi_a = act_lo[s], act_hi[s]
            _backup_values(s, state_rows, row_lo, row_hi, indptr, indices, data, row_mass,
                           w_field, lo_a, hi_a, alpha, risk_weight, acc, sample_values,
                           tail_values, tail_masses)
            if dwell.size:
                _mix_dwell(s, acc, lo_a, hi_a, state_level, state_column, column_states,
                           dwell, hold)
            best = -np.inf
            best_a = -1
            for a in range(lo_a, hi_a + 1):
                if feasible[s, a]:
                    q = _q_value(a, state_level[s], acc, gamma, penalty, hotel, ascent_cost,
                                 stride_z)
                    if q > best:
                        best = q
                        best_a = a
            value_out[s] = best
            action_out[s] = best_a


@njit(cache=True)
def sweep_gauss_seidel(state_rows, row_lo, row_hi, indptr, indices, data, row_mass, max_rows,
                       state_column, column_states, dwell, w_field, act_lo, act_hi, feasible,
                       state_level, gamma, penalty, hotel, ascent_cost, stride_z, alpha,
                       risk_weight, value):
    """One in-place Gauss–Seidel Bellman sweep over the states in order; returns ‖ΔV‖∞.

    ``value`` and the state entries of ``w_field`` are updated as each state is backed up, so
    later states of the sweep see the new values (the dwell transition's hold values are
    those of the sweep's start).
    """
    n_levels = w_field.shape[1]
    acc = np.empty(n_levels)
    sample_values, tail_values, tail_masses = _scratch(max_rows, n_levels, alpha)
    hold = np.empty(act_lo.size if dwell.size else 0)
    _hold_range(0, hold.size, state_rows, row_lo, row_hi, indptr, indices, data, w_field,
                state_level, hold)
    residual = 0.0
    for s in range(act_lo.size):
        lo_a, hi_a = act_lo[s], act_hi[s]
        _backup_values(s, state_rows, row_lo, row_hi, indptr, indices, data, row_mass, w_field,
                       lo_a, hi_a, alpha, risk_weight, acc, sample_values, tail_values,
                       tail_masses)
        if dwell.size:
            _mix_dwell(s, acc, lo_a, hi_a, state_level, state_column, column_states, dwell,
                       hold)
        best = -np.inf
        for a in range(lo_a, hi_a + 1):
            if feasible[s, a]:
                q = _q_value(a, state_level[s], acc, gamma, penalty, hotel, ascent_cost,
                             stride_z)
                if q > best:
                    best = q
        residual = max(residual, abs(best - value[s]))
        value[s] = best
        w_field[state_column[s], state_level[s]] = best - penalty
    return residual


@njit(cache=True)
def sweep_policy_risk(state_rows, row_lo, row_hi, indptr, indices, data, row_mass, max_rows,
                      state_column, column_states, dwell, w_field, action, state_level, gamma,
                      penalty, hotel, ascent_cost, stride_z, alpha, risk_weight, value):
    """One in-place Gauss–Seidel sweep of V ← r_π + γ·(penalty + ρ[W]) for the fixed policy
    ``action`` under the risk-averse backup (α < 1, ``_accumulate_risk``; the expectation's
    linear system is swept by ``evaluate_policy``; no dwell transition); returns ‖ΔV‖∞."""
    residual = 0.0
    n_levels = w_field.shape[1]
    acc = np.empty(n_levels)
    sample_values, tail_values, tail_masses = _scratch(max_rows, n_levels, alpha)
    for s in range(action.size):
        a = action[s]
        _accumulate_risk(s, state_rows, row_lo, row_hi, indptr, indices, data, row_mass,
                         w_field, a, a, alpha, risk_weight, acc, sample_values, tail_values,
                         tail_masses)
        v = _q_value(a, state_level[s], acc, gamma, penalty, hotel, ascent_cost, stride_z)
        residual = max(residual, abs(v - value[s]))
        value[s] = v
        w_field[state_column[s], state_level[s]] = v - penalty
    return residual


@njit(parallel=True, cache=True)
def policy_rows(state_rows, row_lo, row_hi, indptr, indices, data, row_mass, max_rows,
                state_column, column_states, dwell, level_w, level_state, state_level, action,
                target, weight):
    """The linear system of the fixed policy ``action`` in state space, from the model arrays
    of the backups (``GuidanceMDP.backup_arguments``; the row masses unused), written into
    ``target`` (int32) and ``weight`` (float64), or into new ones where they are too short for
    the policy's entries before merging: for each state s, ``target[begin[s]:end[s]]`` and
    ``weight[begin[s]:end[s]]`` are the entries (target state, weight) of its kernel rows whose
    band holds a = action[s] at nodes that are states (``level_state``: (levels, columns)
    state index, −1 at terminals), merged per target in column order (the kernel's rows hold
    sorted columns: a k-way merge of the state's rows), and ``offset[s]`` is Σ weight · W of
    its entries at terminal nodes (``level_w``: the offset field W, (levels, columns)). With
    the dwell transition the rows of the dwell target t (``_dwell_target``) whose band holds a
    join in, weighted φ, and s's own rows 1 − φ. Returns (begin, end, offset, target,
    weight); with w = V − penalty at the states, the backup's next-step term is offset[s] +
    Σ weight · w[target]."""
    n = action.size
    begin = np.zeros(n + 1, dtype=np.int64)  # room for the entries before merging
    for s in prange(n):
        a = action[s]
        t, _ = _dwell_target(s, a, state_level, state_column, column_states, dwell)
        for part in range(2 if t >= 0 else 1):
            owner = np.int64(s) if part == 0 else t
            for r in range(state_rows[owner], state_rows[owner + 1]):
                if row_lo[r] <= a <= row_hi[r]:
                    begin[s + 1] += indptr[r + 1] - indptr[r]
    begin = np.cumsum(begin)
    if begin[n] > target.size:  # many states of a column may take the same dwell target
        target = np.empty(begin[n], dtype=np.int32)
        weight = np.empty(begin[n])
    end = np.empty(n, dtype=np.int64)
    offset = np.zeros(n)
    n_chunks = (n + BACKUP_CHUNK - 1) // BACKUP_CHUNK
    for chunk in prange(n_chunks):
        room = max(2 * max_rows, 1)
        head = np.empty(room, dtype=np.int64)  # next entry of each row
        stop = np.empty(room, dtype=np.int64)
        scale = np.empty(room)
        for s in range(chunk * BACKUP_CHUNK, min(n, (chunk + 1) * BACKUP_CHUNK)):
            a = action[s]
            t, phi = _dwell_target(s, a, state_level, state_column, column_states, dwell)
            n_rows = 0
            for part in range(2 if t >= 0 else 1):
                owner = np.int64(s) if part == 0 else t
                share = 1.0 - phi if part == 0 else phi
                for r in range(state_rows[owner], state_rows[owner + 1]):
                    if row_lo[r] <= a <= row_hi[r]:
                        head[n_rows], stop[n_rows] = indptr[r], indptr[r + 1]
                        scale[n_rows] = share
                        n_rows += 1
            k = begin[s]
            terminal = 0.0
            while True:  # the entry of least column among the rows' heads
                best = -1
                column = 0
                for q in range(n_rows):
                    if head[q] < stop[q] and (best < 0 or indices[head[q]] < column):
                        best, column = q, indices[head[q]]
                if best < 0:
                    break
                e = head[best]
                head[best] += 1
                mass = data[e] * scale[best]
                j = level_state[a, column]
                if j < 0:
                    terminal += mass * level_w[a, column]
                elif k > begin[s] and target[k - 1] == j:
                    weight[k - 1] += mass
                else:
                    target[k] = j
                    weight[k] = mass
                    k += 1
            end[s] = k
            offset[s] = terminal
    return begin[:n], end, offset, target, weight


#: Extrapolation by ``evaluate_policy`` needs the last two sweeps' change ratios r to agree
#: within this fraction of 1 − r.
RATIO_AGREEMENT = 1e-3


@njit(parallel=True, cache=True)
def evaluate_policy(begin, end, target, weight, offset, base, gamma, w, blocks, max_sweeps,
                    stop_change, extrapolate):
    """Block Gauss–Seidel sweeps of w ← base + γ · (offset + P·w) (the ``policy_rows`` system;
    base = r_π + (γ − 1) · penalty, so w = V − penalty) in place, until a sweep changes w by
    less than ``stop_change`` or after ``max_sweeps``; returns (sweeps, last change).

    The states are split into ``blocks`` contiguous ranges swept in parallel, each in place in
    its own order, reading the other ranges' values of the previous sweep: the result depends
    on ``blocks``, never on the number of threads.

    With ``extrapolate``, sweeps that stop at ``max_sweeps`` with a steady change ratio
    r = ‖Δ_k‖∞ / ‖Δ_k−1‖∞ (one slow mode left: a recirculation the vehicles take many steps
    to leave) add that mode's remaining geometric tail, w += Δ_k · r / (1 − r) (Aitken's
    extrapolation)."""
    n = w.size
    previous = np.empty(n)
    changes = np.zeros(blocks)
    size = (n + blocks - 1) // blocks
    change = 0.0
    ratio = 0.0
    steady = False
    for sweep in range(max_sweeps):
        previous[:] = w
        for b in prange(blocks):
            lo = b * size
            hi = min(n, lo + size)
            block_change = 0.0
            for s in range(lo, hi):
                acc = offset[s]
                for e in range(begin[s], end[s]):
                    j = target[e]
                    acc += weight[e] * (w[j] if lo <= j < hi else previous[j])
                new = base[s] + gamma * acc
                block_change = max(block_change, abs(new - w[s]))
                w[s] = new
            changes[b] = block_change
        last = change
        change = changes.max()
        if change < stop_change:
            return sweep + 1, change
        new_ratio = change / last if last > 0.0 else 0.0
        steady = abs(new_ratio - ratio) < RATIO_AGREEMENT * (1.0 - new_ratio)
        ratio = new_ratio
    if extrapolate and steady and 0.0 < ratio < 1.0:
        factor = ratio / (1.0 - ratio)
        for s in prange(n):
            w[s] += factor * (w[s] - previous[s])
    return max_sweeps, change


@njit(parallel=True, cache=True)
def q_table(state_rows, row_lo, row_hi, indptr, indices, data, row_mass, max_rows,
            state_column, column_states, dwell, w_field, act_lo, act_hi, feasible, state_level,
            hold, gamma, penalty, hotel, ascent_cost, stride_z, alpha, risk_weight, q_out):
    """Q(s, a) for every state and level from the offset field W (``hold``: its
    ``hold_values``); −inf where infeasible."""
    n = act_lo.size
    n_levels = w_field.shape[1]
    n_chunks = (n + BACKUP_CHUNK - 1) // BACKUP_CHUNK
    for c in prange(n_chunks):
        acc = np.empty(n_levels)
        sample_values, tail_values, tail_masses = _scratch(max_rows, n_levels, alpha)
        for s in range(c * BACKUP_CHUNK, min(n, (c + 1) * BACKUP_CHUNK)):
            lo_a, hi_a = act_lo[s], act_hi[s]
            _backup_values(s, state_rows, row_lo, row_hi, indptr, indices, data, row_mass,
                           w_field, lo_a, hi_a, alpha, risk_weight, acc, sample_values,
                           tail_values, tail_masses)
            if dwell.size:
                _mix_dwell(s, acc, lo_a, hi_a, state_level, state_column, column_states,
                           dwell, hold)
            for a in range(n_levels):
                q_out[s, a] = -np.inf
            for a in range(lo_a, hi_a + 1):
                if feasible[s, a]:
                    q_out[s, a] = _q_value(a, state_level[s], acc, gamma, penalty, hotel,
                                           ascent_cost, stride_z)


# ----------------------------------------------------------------------------- the model
class PolicyChain(NamedTuple):
    """A fixed policy on the guidance MDP as an absorbing Markov chain on its states.

    Attributes:
        transitions: (n_states, n_states) CSR P_π(s, s'), the probability that one decision
            period from state s ends at state s' (row sums below 1 where mass is absorbed).
        arrival: (n_states, n_regions) probability that the step from s ends in each end region.
        lost: (n_states,) probability that the step from s ends in failure (outside navigable
            water or the domain); each row of ``transitions`` plus ``arrival`` plus ``lost``
            sums to 1.
    """

    transitions: sp.csr_matrix
    arrival: np.ndarray
    lost: np.ndarray


@dataclass(frozen=True, eq=False)
class GuidanceMDP:
    """The compact guidance MDP (see the module docstring).

    Attributes:
        lattice: the states, end nodes and failure nodes.
        kernel: (n_rows, n_columns) CSR float64, columns sorted in each row; row r holds, for
            the samples of state ``row_state[r]`` whose band is ``row_lo[r]..row_hi[r]``, the
            sum of their vertex weights λ × the sample's weight on each lattice column.
        row_state, row_lo, row_hi: (n_rows,) int64 state and band (level indices, inclusive)
            of each row; rows are sorted by state.
        state_rows: (n_states + 1,) int64 row pointer: rows of state s are
            ``state_rows[s]:state_rows[s + 1]``.
        feasible: (n_states, n_levels) bool, the action sets.
        action_lo, action_hi: (n_states,) int64 lowest and highest feasible level index.
        discount: γ.
        failure_penalty: lump reward of failure (≤ 0; ``failure_value``: with the hotel cost
            of the rest of the horizon by default).
        hotel_cost: e_h, reward units per step.
        ascent_cost_per_m: α_b, reward units per metre of ascent.
        decision_period_s: δ, s.
        n_samples: flow samples per state.
        risk_level: α of the backup: 1 the expectation over the flow samples (the paper's);
            below 1 the CVaR_α of the next-step value (each sample then has a row of its own).
        risk_weight: λ, the weight of CVaR_α against the mean in the risk-averse backup.
        dwell: the dwell transition's φ by level offset (``dwell_fractions``); empty for the
            paper's transition.
    """

    lattice: Lattice
    kernel: sp.csr_matrix
    row_state: np.ndarray
    row_lo: np.ndarray
    row_hi: np.ndarray
    state_rows: np.ndarray
    feasible: np.ndarray
    action_lo: np.ndarray
    action_hi: np.ndarray
    discount: float
    failure_penalty: float
    hotel_cost: float
    ascent_cost_per_m: float
    decision_period_s: float
    n_samples: int
    risk_level: float = 1.0
    risk_weight: float = 1.0
    dwell: np.ndarray = field(default_factory=lambda: np.empty(0))

    # ---------------------------------------------------------------- construction
    @classmethod
    def build(cls, lattice: Lattice, geometry: Geometry, statistics: FlowStatistics,
              planner: PlannerConfig, vehicle: VehicleConfig) -> GuidanceMDP:
        """Action sets, rewards and the horizontal kernel from the flow samples as planned
        (``FlowStatistics.as_planned``: pooled over ``planner.pool_radius_strides``, then
        spread by ``planner.flow_spread_factor``)."""
        statistics = statistics.as_planned(lattice, planner)
        delta = planner.decision_period_s
        feasible = action_sets(lattice, delta, vehicle.ascent_rate_m_s, vehicle.descent_rate_m_s)
        levels = np.arange(lattice.n_levels)
        action_lo = np.where(feasible, levels, lattice.n_levels).min(axis=1)
        action_hi = np.where(feasible, levels, -1).max(axis=1)
        risk_level = float(planner.risk_level)
        kernel, row_state, row_lo, row_hi = horizontal_kernel(
            lattice, geometry, statistics, delta, by_sample=risk_level < 1.0)
        state_rows = np.searchsorted(row_state, np.arange(lattice.n_states + 1)).astype(np.int64)
        hotel, ascent = energy_costs(planner, vehicle)
        return cls(lattice=lattice, kernel=kernel, row_state=row_state, row_lo=row_lo,
                   row_hi=row_hi, state_rows=state_rows, feasible=feasible, action_lo=action_lo,
                   action_hi=action_hi, discount=planner.discount,
                   failure_penalty=failure_value(planner, vehicle), hotel_cost=hotel,
                   ascent_cost_per_m=ascent, decision_period_s=delta,
                   n_samples=statistics.n_samples, risk_level=risk_level,
                   risk_weight=float(planner.risk_weight),
                   dwell=dwell_fractions(lattice, planner, vehicle))

    # ---------------------------------------------------------------- sizes
    @property
    def n_states(self) -> int:
        return self.lattice.n_states

    @property
    def n_levels(self) -> int:
        return self.lattice.n_levels

    @property
    def n_actions(self) -> int:
        """Feasible (state, action) pairs."""
        return int(self.feasible.sum())

    def summary(self) -> dict:
        """JSON-ready sizes of the model."""
        return {
            "states": self.n_states,
            "levels": self.n_levels,
            "state_action_pairs": self.n_actions,
            "kernel_rows": int(self.kernel.shape[0]),
            "kernel_nonzeros": int(self.kernel.nnz),
            "samples_per_state": self.n_samples,
            "risk_level": self.risk_level,
            "risk_weight": self.risk_weight,
            "transition": "dwell" if self.dwell.size else "paper",
            "kernel_bytes": int(self.kernel.data.nbytes + self.kernel.indices.nbytes
                                + self.kernel.indptr.nbytes),
            "hotel_cost_per_step": self.hotel_cost,
            "ascent_cost_per_m": self.ascent_cost_per_m,
            "failure_value": self.failure_penalty,
        }

    # ---------------------------------------------------------------- rewards and values
    def rewards(self) -> np.ndarray:
        """(n_states, n_levels) r(s, a) = −e_h − α_b · max(z_a − z, 0) (also where infeasible)."""
        return self._step_reward(self.lattice.state_level[:, None],
                                 np.arange(self.n_levels)[None, :])

    def policy_rewards(self, action: np.ndarray) -> np.ndarray:
        """(n_states,) r(s, action[s])."""
        return self._step_reward(self.lattice.state_level, np.asarray(action))

    def _step_reward(self, level: np.ndarray, target: np.ndarray) -> np.ndarray:
        rise = (level - target) * self.lattice.stride_z_m  # level indices count downward
        return -self.hotel_cost - self.ascent_cost_per_m * np.maximum(rise, 0.0)

    def value_lower_bound(self) -> float:
        """A constant L ≤ V* with T·L ≥ L: the worst lump reward (or 0) minus the costliest
        step forever, min(penalty, rewards, 0) − (e_h + α_b·(n_levels − 1)·stride_z)/(1 − γ)."""
        worst_lump = min(self.failure_penalty, float(np.min(self.lattice.region_rewards,
                                                            initial=0.0)), 0.0)
        worst_step = self.hotel_cost + self.ascent_cost_per_m * self.lattice.stride_z_m * (
            self.n_levels - 1)
        return worst_lump - worst_step / (1.0 - self.discount)

    def offset_field(self, value: np.ndarray) -> np.ndarray:
        """W = Vext − penalty, (n_columns, n_levels) C-contiguous, for state values ``value``."""
        lat = self.lattice
        offsets = lat.terminal_values(self.failure_penalty) - self.failure_penalty
        offsets[lat.state_column, lat.state_level] = np.asarray(value) - self.failure_penalty
        return np.ascontiguousarray(offsets)

    def backup_arguments(self) -> tuple:
        """The model arrays the compiled backups take, in order (up to the value field): the
        row pointers and bands, the CSR kernel, each row's probability mass, the most rows
        of a state, and the dwell transition's state columns, (columns, levels) state index
        and φ by level offset (made once per model)."""
        return self._backup_arrays

    @cached_property
    def _backup_arrays(self) -> tuple:
        k = self.kernel
        row_mass = np.asarray(k.sum(axis=1), dtype=np.float64).ravel()
        max_rows = int(np.max(np.diff(self.state_rows), initial=0))
        lat = self.lattice
        return (self.state_rows, self.row_lo, self.row_hi, k.indptr.astype(np.int64),
                k.indices.astype(np.int64), k.data, row_mass, max_rows,
                lat.state_column.astype(np.int64),
                np.ascontiguousarray(lat.column_states(), dtype=np.int64),
                np.ascontiguousarray(self.dwell, dtype=np.float64))

    def hold_values(self, w_field: np.ndarray) -> np.ndarray:
        """The dwell transition's hold values of the offset field W (``hold_values``)."""
        return hold_values(*self.backup_arguments(), w_field, self.lattice.state_level)

    @cached_property
    def _terminal_offsets_by_level(self) -> np.ndarray:
        """W = Vext − penalty at the terminal nodes, (n_levels, n_columns) (states: 0)."""
        return np.ascontiguousarray(self.offset_field(np.full(self.n_states,
                                                              self.failure_penalty)).T)

    def policy_entries(self, action: np.ndarray, entries: tuple | None = None,
                       terminal: np.ndarray | None = None) -> tuple:
        """The linear system of the policy ``action`` in state space (``policy_rows``):
        (begin, end, target, weight, offset). ``entries``: the (target int32, weight float64)
        buffers to write into when they are long enough (new ones otherwise, and when None:
        ``kernel.nnz`` long for the paper's transition). ``terminal``: the (n_levels,
        n_columns) field that ``offset`` sums over the entries at terminal nodes (default:
        W = Vext − penalty, the terminal values less the failure penalty)."""
        if entries is None:
            entries = (np.empty(self.kernel.nnz, dtype=np.int32), np.empty(self.kernel.nnz))
        values = self._terminal_offsets_by_level if terminal is None else terminal
        begin, end, offset, target, weight = policy_rows(
            *self.backup_arguments(), np.ascontiguousarray(values, dtype=np.float64),
            self.lattice.level_states(), self.lattice.state_level,
            np.asarray(action, dtype=np.int64), *entries)
        return begin, end, target, weight, offset

    def scalar_arguments(self) -> tuple:
        return (float(self.discount), float(self.failure_penalty), float(self.hotel_cost),
                float(self.ascent_cost_per_m), float(self.lattice.stride_z_m),
                float(self.risk_level), float(self.risk_weight))

    def q_values(self, value: np.ndarray) -> np.ndarray:
        """Q(s, a) (n_states, n_levels) for state values ``value``; −inf where infeasible."""
        q = np.empty((self.n_states, self.n_levels))
        w_field = self.offset_field(value)
        q_table(*self.backup_arguments(), w_field, self.action_lo, self.action_hi,
                self.feasible, self.lattice.state_level, self.hold_values(w_field),
                *self.scalar_arguments(), q)
        return q

    # ---------------------------------------------------------------- explicit transitions
    def _entries(self):
        """Kernel entries as flat arrays: (state, band lo, band hi, column, weight)."""
        coo = self.kernel.tocoo()
        return (self.row_state[coo.row], self.row_lo[coo.row], self.row_hi[coo.row],
                coo.col.astype(np.int64), coo.data)

    def _targets(self, columns: np.ndarray, levels: np.ndarray):
        """State index (−1 if none), kind and terminal value of nodes (column, level)."""
        lat = self.lattice
        terminal = lat.terminal_values(self.failure_penalty)
        return (lat.column_states()[columns, levels], lat.column_kinds()[columns, levels],
                terminal[columns, levels])

    def policy_chain(self, action: np.ndarray) -> PolicyChain:
        """The policy ``action`` as an absorbing Markov chain on the states (``PolicyChain``):
        the kernel entries of each state's action, those at states merged per target state,
        those at end nodes summed per region, and the rest of the state's unit mass (failure
        nodes, samples that leave navigable water or the domain) lost."""
        action = np.asarray(action, dtype=np.int64)
        if action.shape != (self.n_states,):
            raise ValueError(f"the policy must give one action per state ({self.n_states}), "
                             f"got shape {action.shape}")
        bad = ~self.feasible[np.arange(self.n_states), action]
        if bad.any():
            s = int(np.argmax(bad))
            raise ValueError(f"the policy takes an infeasible action: level {int(action[s])} "
                             f"at state {s}")
        lat = self.lattice
        n = self.n_states
        begin, end, target, weight, _ = self.policy_entries(action)
        counts = end - begin
        entries = np.repeat(begin - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
        transitions = sp.csr_matrix((weight[entries], target[entries], np.concatenate(
            ([0], np.cumsum(counts)))), shape=(n, n))
        regions = lat.region.reshape(self.n_levels, lat.n_columns)
        arrival = np.column_stack([
            self.policy_entries(action, terminal=(regions == r).astype(np.float64))[-1]
            for r in range(len(lat.region_names))]).reshape(n, len(lat.region_names))
        state_mass = np.asarray(transitions.sum(axis=1)).ravel()
        lost = np.maximum(1.0 - state_mass - arrival.sum(axis=1), 0.0)
        return PolicyChain(transitions, arrival, lost)

    def policy_system(self, action: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """(P_π, c_π) with V_π = r_π + γ · (P_π @ V_π + c_π) for the policy ``action``.

        P_π (n_states × n_states) holds the transition probabilities between states, c_π the
        expected terminal reward collected on the step (failure and end regions): the policy's
        expected return, whatever the model's ``risk_level``.
        """
        chain = self.policy_chain(action)
        lump = chain.arrival @ self.lattice.region_rewards
        return chain.transitions, self.failure_penalty * chain.lost + lump

    def reaches_end(self, state: int) -> bool:
        """Whether some policy reaches an end region from ``state`` with positive probability.

        A breadth-first search forward over the MDP's graph: from a state, every feasible action
        a whose band holds the level of a flow sample leads to the lattice node (column, a) of each
        vertex that sample weighs (``kernel``); with the dwell transition, an action a also
        leads where the samples of the column's state at level a lead at that level. End nodes
        stop the search, failure nodes are dead ends. Each state is expanded once.
        """
        lat = self.lattice
        kinds = lat.column_kinds()
        index = lat.column_states()
        seen = np.zeros(lat.n_states, dtype=bool)
        seen[state] = True
        frontier = np.array([state], dtype=np.int64)
        while frontier.size:
            node_column, node_level = self._successor_nodes(frontier, index)
            if np.any(kinds[node_column, node_level] == NodeKind.END):
                return True
            targets = index[node_column, node_level]
            targets = np.unique(targets[targets >= 0])
            frontier = targets[~seen[targets]]
            seen[frontier] = True
        return False

    def _successor_nodes(self, frontier: np.ndarray, index: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
        """(column, level) of the nodes some feasible action of the ``frontier`` states reaches
        with positive probability (``reaches_end``); ``index``: ``Lattice.column_states``."""
        lat = self.lattice

        def rows_of(states: np.ndarray) -> np.ndarray:
            first, last = self.state_rows[states], self.state_rows[states + 1]
            counts = last - first
            return np.repeat(first - np.cumsum(counts) + counts, counts) + np.arange(
                counts.sum())

        rows = rows_of(frontier)
        block = self.kernel[rows].tocoo()
        entry_rows = rows[block.row[block.data > 0]]
        columns = block.col[block.data > 0].astype(np.int64)
        lo, hi = self.row_lo[entry_rows], self.row_hi[entry_rows]
        widths = np.maximum(hi - lo + 1, 0)
        entry = np.repeat(np.arange(entry_rows.size), widths)
        level = lo[entry] + np.arange(widths.sum()) - np.repeat(np.cumsum(widths) - widths,
                                                                 widths)
        ok = self.feasible[self.row_state[entry_rows][entry], level]
        node_column, node_level = columns[entry][ok], level[ok]
        if not self.dwell.size:
            return node_column, node_level
        # the dwell targets of the frontier's feasible actions
        mixed, _ = dwell_targets(lat, self.dwell, frontier[:, None],
                                 np.arange(self.n_levels)[None, :])
        targets = np.unique(mixed[self.feasible[frontier] & (mixed >= 0)])
        rows = rows_of(targets)
        block = self.kernel[rows].tocoo()
        entry_rows = rows[block.row[block.data > 0]]
        own = lat.state_level[self.row_state[entry_rows]]
        holds = (self.row_lo[entry_rows] <= own) & (own <= self.row_hi[entry_rows])
        return (np.concatenate([node_column, block.col[block.data > 0][holds]]),
                np.concatenate([node_level, own[holds]]))

    def action_matrices(self) -> tuple[list[sp.csr_matrix], np.ndarray]:
        """The model as per-action matrices, in the form of mdptoolbox (``hiive.mdptoolbox``).

        Returns ``(P, R)``: P is a list of n_levels CSR matrices ((n_states + 2)²), R is
        (n_states + 2, n_levels). State ``n_states`` is the failure terminal and ``n_states + 1``
        the end terminal, both absorbing with zero reward; the lump rewards become expected
        transition rewards, R(s, a) = r(s, a) + γ · c_a(s). An infeasible action leads to
        failure with a reward below any attainable value, so a maximiser never takes it.
        """
        n, n_levels = self.n_states, self.n_levels
        fail, end = n, n + 1
        state, lo, hi, column, weight = self._entries()
        entry_start = np.searchsorted(state, np.arange(n + 1))
        lat = self.lattice
        rewards = self.rewards()
        worst_step = self.hotel_cost + self.ascent_cost_per_m * self.lattice.stride_z_m * n_levels
        span = abs(self.failure_penalty) + np.abs(self.lattice.region_rewards).sum()
        infeasible_reward = -(span + worst_step / (1.0 - self.discount)) * 10.0 - 1.0
        matrices, reward_table = [], np.zeros((n + 2, n_levels))
        for a in range(n_levels):
            ok = self.feasible[:, a]
            keep = (lo <= a) & (a <= hi) & ok[state]
            s, w, c = state[keep], weight[keep], column[keep]
            if self.dwell.size:  # own entries × (1 − φ), the dwell target's × φ (``_mix_dwell``)
                mixed, phi = dwell_targets(lat, self.dwell, np.arange(n), np.full(n, a))
                phi = np.where(ok, phi, 0.0)
                w = w * (1.0 - phi[s])
                owners = np.flatnonzero(phi > 0)
                counts = entry_start[mixed[owners] + 1] - entry_start[mixed[owners]]
                picked = np.repeat(entry_start[mixed[owners]] - np.cumsum(counts) + counts,
                                   counts) + np.arange(counts.sum())
                by = np.repeat(owners, counts)
                band = (lo[picked] <= a) & (a <= hi[picked])
                s = np.concatenate([s, by[band]])
                w = np.concatenate([w, weight[picked][band] * phi[by[band]]])
                c = np.concatenate([c, column[picked][band]])
            target, kind, terminal = self._targets(c, np.full(c.size, a))
            to_state = target >= 0
            is_end = kind == NodeKind.END
            state_mass = np.bincount(s[to_state], weights=w[to_state], minlength=n)
            end_mass = np.bincount(s[is_end], weights=w[is_end], minlength=n)
            end_reward = np.bincount(s[is_end], weights=w[is_end] * terminal[is_end],
                                     minlength=n)
            fail_mass = np.where(ok, np.maximum(1.0 - state_mass - end_mass, 0.0), 1.0)
            rows = np.concatenate([s[to_state], np.arange(n), np.arange(n), [fail, end]])
            cols = np.concatenate([target[to_state], np.full(n, fail), np.full(n, end),
                                   [fail, end]])
            vals = np.concatenate([w[to_state], fail_mass, end_mass, [1.0, 1.0]])
            m = sp.csr_matrix((vals, (rows, cols)), shape=(n + 2, n + 2))
            m.sum_duplicates()
            m.eliminate_zeros()
            matrices.append(m)
            expected = self.discount * (self.failure_penalty * fail_mass + end_reward)
            reward_table[:n, a] = np.where(ok, rewards[:, a] + expected, infeasible_reward)
        return matrices, reward_table


def action_sets(lattice: Lattice, decision_period_s: float, ascent_rate_m_s: float,
                descent_rate_m_s: float) -> np.ndarray:
    """(n_states, n_levels) feasible target levels (see the module docstring)."""
    levels = np.arange(lattice.n_levels)
    rise = (lattice.state_level[:, None] - levels[None, :]) * lattice.stride_z_m
    within_rates = (rise >= -decision_period_s * descent_rate_m_s) & (
        rise < decision_period_s * ascent_rate_m_s)
    target_kind = lattice.column_kinds()[lattice.state_column]
    return within_rates & (target_kind != NodeKind.OUTSIDE)


@njit(cache=True)
def _kernel_block(xs, ys, valid, lo, hi, sample_weight, x0, y0, stride, nx, ny, snap,
                  by_sample):
    """CSR pieces of the kernel for a block of states (samples state-major, one weight in
    ``sample_weight`` per sample of a state).

    Per state, the valid samples are grouped by band (``by_sample``: each sample is a group of
    its own); each group's 4 vertex weights per sample (inverse distance, paper eq. 6; a sample
    on a vertex gives it all) are summed per column.
    Returns (indptr, columns, weights, row_state, row_lo, row_hi) with local state numbers.
    """
    n_samples = sample_weight.size
    n_block = xs.size // n_samples
    n_valid_total = 0
    for n in range(valid.size):
        n_valid_total += valid[n]
    columns = np.empty(4 * n_valid_total, dtype=np.int64)
    weights = np.empty(4 * n_valid_total, dtype=np.float64)
    indptr = np.zeros(n_valid_total + 1, dtype=np.int64)
    row_state = np.empty(n_valid_total, dtype=np.int64)
    row_lo = np.empty(n_valid_total, dtype=np.int64)
    row_hi = np.empty(n_valid_total, dtype=np.int64)
    scratch = np.zeros(nx * ny)
    touched = np.empty(4 * n_samples, dtype=np.int64)
    band_lo = np.empty(n_samples, dtype=np.int64)
    band_hi = np.empty(n_samples, dtype=np.int64)
    band_of = np.empty(n_samples, dtype=np.int64)
    dist = np.empty(4)
    n_rows = 0
    count = 0
    for b in range(n_block):
        first = b * n_samples
        n_bands = 0
        for k in range(n_samples):
            band_of[k] = -1
            if not valid[first + k]:
                continue
            for g in range(0 if by_sample else n_bands):
                if band_lo[g] == lo[first + k] and band_hi[g] == hi[first + k]:
                    band_of[k] = g
                    break
            if band_of[k] < 0:
                band_lo[n_bands] = lo[first + k]
                band_hi[n_bands] = hi[first + k]
                band_of[k] = n_bands
                n_bands += 1
        for g in range(n_bands):
            n_touched = 0
            for k in range(n_samples):
                if band_of[k] != g:
                    continue
                px = (xs[first + k] - x0) / stride
                py = (ys[first + k] - y0) / stride
                i = min(max(int(np.floor(px)), 0), nx - 2)
                j = min(max(int(np.floor(py)), 0), ny - 2)
                fx = min(max(px - i, 0.0), 1.0)
                fy = min(max(py - j, 0.0), 1.0)
                dist[0] = np.sqrt(fx * fx + fy * fy) * stride
                dist[1] = np.sqrt((1.0 - fx) ** 2 + fy * fy) * stride
                dist[2] = np.sqrt(fx * fx + (1.0 - fy) ** 2) * stride
                dist[3] = np.sqrt((1.0 - fx) ** 2 + (1.0 - fy) ** 2) * stride
                nearest = 0
                for v in range(1, 4):
                    if dist[v] < dist[nearest]:
                        nearest = v
                total = 0.0
                if dist[nearest] <= snap:
                    for v in range(4):
                        dist[v] = 1.0 if v == nearest else 0.0
                    total = 1.0
                else:
                    for v in range(4):
                        dist[v] = 1.0 / dist[v]
                        total += dist[v]
                for v in range(4):
                    w = dist[v] / total * sample_weight[k]
                    if w > 0.0:
                        c = (j + v // 2) * nx + i + v % 2
                        if scratch[c] == 0.0:
                            touched[n_touched] = c
                            n_touched += 1
                        scratch[c] += w
            # insertion sort of the (few) touched columns, then emit and reset
            for m in range(1, n_touched):
                c = touched[m]
                p = m - 1
                while p >= 0 and touched[p] > c:
                    touched[p + 1] = touched[p]
                    p -= 1
                touched[p + 1] = c
            for m in range(n_touched):
                c = touched[m]
                columns[count] = c
                weights[count] = scratch[c]
                scratch[c] = 0.0
                count += 1
            row_state[n_rows] = b
            row_lo[n_rows] = band_lo[g]
            row_hi[n_rows] = band_hi[g]
            n_rows += 1
            indptr[n_rows] = count
    return (indptr[:n_rows + 1].copy(), columns[:count].copy(), weights[:count].copy(),
            row_state[:n_rows].copy(), row_lo[:n_rows].copy(), row_hi[:n_rows].copy())


def horizontal_kernel(lattice: Lattice, geometry: Geometry, statistics: FlowStatistics,
                      decision_period_s: float, *, by_sample: bool = False):
    """The kernel and its rows' (state, band lo, band hi), built in blocks of states; one row
    per band of a state's samples, or per sample (``by_sample``, for the risk-averse backup)."""
    x, y, _ = lattice.state_positions()
    n_states, n_samples = statistics.n_states, statistics.n_samples
    depth = -lattice.z  # increasing
    block = max(1, KERNEL_BLOCK_SAMPLES // n_samples)
    snap = VERTEX_SNAP_FRACTION * lattice.stride_xy
    blocks, row_state, row_lo, row_hi = [], [], [], []
    for start in range(0, n_states, block):
        stop = min(n_states, start + block)
        xs = (x[start:stop, None] + statistics.u[start:stop].astype(np.float64)
              * decision_period_s).ravel()
        ys = (y[start:stop, None] + statistics.v[start:stop].astype(np.float64)
              * decision_period_s).ravel()
        column_ok, ceiling, floor = geometry.bounds_at(xs, ys)
        lo = np.searchsorted(depth, -ceiling, side="left").astype(np.int64)
        hi = (np.searchsorted(depth, -floor, side="right") - 1).astype(np.int64)
        inside = ((xs >= lattice.x[0]) & (xs <= lattice.x[-1]) & (ys >= lattice.y[0])
                  & (ys <= lattice.y[-1]))
        valid = column_ok & inside & (lo <= hi)
        indptr, columns, weights, states, los, his = _kernel_block(
            xs, ys, valid, lo, hi, statistics.sample_weight, float(lattice.x[0]),
            float(lattice.y[0]),
            lattice.stride_xy, lattice.x.size, lattice.y.size, snap, by_sample)
        blocks.append(sp.csr_matrix((weights, columns, indptr),
                                    shape=(states.size, lattice.n_columns)))
        row_state.append(start + states)
        row_lo.append(los)
        row_hi.append(his)
    kernel = sp.vstack(blocks, format="csr")
    kernel.sort_indices()  # ``policy_rows`` merges a state's rows by column
    return (kernel, np.concatenate(row_state), np.concatenate(row_lo), np.concatenate(row_hi))
