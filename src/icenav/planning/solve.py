"""Solving the guidance MDP, and the whole planning pipeline (``plan``).

All methods return V, Q, a* consistently: Q is computed from the last iterate, a* = argmax_a Q
and the returned V = Q(s, a*). Ties: among the actions within ``TIE_TOLERANCE`` (relative) of
the best, a* is the one nearest the current level (staying first, then the smaller move, the
shallower of two equal moves), so round-off cannot make a vehicle move for nothing.

- ``"value-iteration"``: Jacobi value iteration V ← max_a (r + γ·P_a·V) from V = 0, parallel
  over states, until the Bellman residual ‖V_{k+1} − V_k‖∞ < tolerance; then
  ‖V_{k+1} − V*‖∞ ≤ γ·tol/(1 − γ) (and the returned max_a Q is within that bound too).
- ``"gauss-seidel"``: the same backup updated in place, state by state in the lattice's order
  (serial). The Gauss–Seidel operator is a γ-contraction with the same fixed point, so the same
  stopping rule and bound hold. (Sweeping in an order that follows the flow backwards from the
  end regions was measured and gave no fewer sweeps on the synthetic cavity — the slow modes are
  recirculations, not propagation — while costing memory locality; so the lattice order.)
- ``"modified-policy-iteration"`` (Puterman 1994, §6.5): a Jacobi Bellman backup gives the
  greedy policy and the Bellman residual; then the policy is evaluated approximately by sweeps of
  V ← r_π + γ·P_π·V — one action per state, so each sweep costs a small fraction of a Bellman
  backup — until a sweep changes V by less than ``EVALUATION_FRACTION`` × the residual (at most
  ``EVALUATION_SWEEPS`` sweeps). For the expectation the sweeps run on the policy's own system
  in state space (``policy_rows``: the kernel entries of its action only, merged
  per target), block Gauss–Seidel in ``EVALUATION_BLOCKS`` ranges of states swept in parallel
  (``evaluate_policy``; each range in place, reading the others' values of the sweep before,
  so results do not depend on the thread count); an evaluation that ends at the sweep limit
  with a steady change ratio adds the slow mode's geometric tail (Aitken's extrapolation:
  1 064 instead of 1 498 sweeps on the 158 k-state benchmark, where the slow mode is the
  recirculation). For the risk-averse backup: serial in-place Gauss–Seidel sweeps. It starts
  from the lower bound ``GuidanceMDP.value_lower_bound`` (T·V0 ≥ V0); without extrapolation
  the values rise monotonically to V*. The evaluation only accelerates: the method stops on
  the Bellman residual exactly as value iteration does, with the same bound.
- ``"policy-iteration"``: exact policy evaluation by a sparse direct solve (SuperLU) of
  (I − γ·P_π)·V = r_π + γ·c_π, then greedy improvement, until the policy repeats (a change
  needs an improvement above ``POLICY_CHANGE_TOLERANCE`` relative, so near-ties cannot cycle);
  from the greedy policy of V = 0. The residual history holds ‖T·V_π − V_π‖∞ of each
  evaluated policy.

Several plans of one lattice (one per planning record, e.g. the regimes of a record split in
time) combine into a robust one by ``worst_case``: Q(s, a) = min_k Q*_k(s, a), a* its greedy
action (the same tie rule). Each Q*_k assumes record k's flow for the rest of the mission, so
a* is the action whose worst outcome over the records is best.

Several plans of one lattice can instead be regimes that persist (``regime_switching``): the
flow is in regime k for a while, then leaves it with probability ε_k per decision for regime j
with probability q_j (the planner knows the regime; the vehicle does not). Its values solve
V_k(s) = max_a [r(s, a) + γ·Σ P_k(s'|s, a)·((1 − ε_k)·V_k(s') + ε_k·Σ_j q_j·V_j(s'))] from
each regime's own V*_k, by modified policy iteration: a Jacobi backup of every regime (a
γ-contraction in the stacked values: the same stopping rule and bound), then sweeps of the
stacked greedy policies' own chains, as the single solver's (plain Jacobi value iteration
for the risk-averse backup), and the plan flown is Q = Σ_k π_k·Q_k with π the chain's
stationary distribution, the regime a vehicle is in at a random time. ε = 0 gives each
regime's own plan (kept for ever); pooling their samples instead draws the regime afresh at
every decision, and unseen.

The residual history of the first three is ‖T·V_k − V_k‖∞ of each Bellman backup (for
Gauss–Seidel, of each sweep). ``DEFAULT_METHOD`` is the one ``benchmarks/bench_solver.py``
measured fastest (see the figures there).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve
from tqdm import tqdm

from icenav.config import PlannerConfig, VehicleConfig
from icenav.planning.flowstats import FlowStatistics
from icenav.planning.lattice import Lattice
from icenav.planning.mdp import (
    GuidanceMDP,
    backup_jacobi,
    evaluate_policy,
    sweep_gauss_seidel,
    sweep_policy_risk,
)
from icenav.planning.store import PolicyStore

METHODS = ("modified-policy-iteration", "value-iteration", "gauss-seidel", "policy-iteration")
DEFAULT_METHOD = "modified-policy-iteration"
#: Relative Q improvement a policy-iteration step needs to change an action.
POLICY_CHANGE_TOLERANCE = 1e-12
#: Actions whose Q is within this (relative) of the best count as tied.
TIE_TOLERANCE = 1e-12
#: Modified policy iteration: evaluate until a sweep changes V by less than this fraction of
#: the last Bellman residual ...
EVALUATION_FRACTION = 0.01
#: ... or at most this many evaluation sweeps per improvement.
EVALUATION_SWEEPS = 100
#: Ranges of states swept in parallel by a policy evaluation (fixed, so results do not depend
#: on the machine's thread count; more ranges, more sweeps: 1 635 / 1 498 / 1 747 sweeps with
#: 1 / 2 / 4 on the 158 k-state benchmark, ``benchmarks/bench_solver.py``, before the
#: extrapolation).
EVALUATION_BLOCKS = 2


@dataclass(frozen=True)
class Solution:
    """The solved MDP.

    Attributes:
        value: (n_states,) V* estimate, reward units.
        q: (n_states, n_levels) Q*(s, a), −inf where infeasible.
        action: (n_states,) a*(s), level index.
        residuals: Bellman residual of every iteration (see the module docstring).
        iterations: Bellman backups (value iteration, Gauss–Seidel sweeps, modified policy
            iteration's improvements) or policy evaluations (policy iteration).
        evaluation_sweeps: modified policy iteration's evaluation sweeps in all (else 0).
        converged: the residual fell below the tolerance (the policy repeated, for policy
            iteration) within ``max_iterations``.
        method: the method used.
        tolerance: the stopping tolerance, reward units.
        error_bound: γ · final residual / (1 − γ), a bound on ‖V − V*‖∞.
        seconds: wall time of the solve.
    """

    value: np.ndarray
    q: np.ndarray
    action: np.ndarray
    residuals: np.ndarray
    iterations: int
    evaluation_sweeps: int
    converged: bool
    method: str
    tolerance: float
    error_bound: float
    seconds: float

    def describe(self) -> dict:
        return {"method": self.method, "iterations": self.iterations,
                "evaluation_sweeps": self.evaluation_sweeps, "converged": self.converged,
                "tolerance": self.tolerance,
                "residual": float(self.residuals[-1]) if self.residuals.size else None,
                "error_bound": self.error_bound, "seconds": self.seconds}


def greedy_actions(q: np.ndarray, state_level: np.ndarray) -> np.ndarray:
    """argmax_a Q(s, a), ties (``TIE_TOLERANCE``) broken toward the least depth change."""
    best = q.max(axis=1, keepdims=True)
    tied = q >= best - TIE_TOLERANCE * (1.0 + np.abs(best))
    levels = np.arange(q.shape[1])[None, :]
    move = levels - state_level[:, None]
    preference = 2 * np.abs(move) + (move > 0)
    return np.argmin(np.where(tied, preference, np.iinfo(np.int64).max), axis=1)


def worst_case(stores: Sequence[PolicyStore], input_hash: str = "") -> PolicyStore:
    """The robust plan of several plans on one lattice (module docstring): Q = min_k Q*_k
    (−inf where any plan cannot take the action), a* = ``greedy_actions`` of it, V = Q(s, a*).
    ``solver`` lists the plans' own; ``residuals`` is the largest final residual of them.

    Raises:
        ValueError: fewer than two plans, or plans on different lattices or discounts.
    """
    if len(stores) < 2:
        raise ValueError(f"worst_case: needs at least two plans, got {len(stores)}")
    first = stores[0]
    _check_one_lattice("worst_case", [s.lattice for s in stores], [s.discount for s in stores])
    q = np.minimum.reduce([store.q for store in stores])
    action = greedy_actions(q, first.lattice.state_level)
    final = [float(store.residuals[-1]) for store in stores if store.residuals.size]
    return PolicyStore(
        lattice=first.lattice, value=q[np.arange(q.shape[0]), action], q=q, action=action,
        failure_penalty=first.failure_penalty, discount=first.discount,
        parameters=first.parameters,
        solver={"method": f"worst case of {len(stores)} plans",
                "plans": [store.solver for store in stores]},
        residuals=np.array([max(final)] if final else [], dtype=np.float64),
        input_hash=input_hash)


def _check_one_lattice(what: str, lattices: Sequence[Lattice], discounts: Sequence[float]):
    """Raise ValueError unless the lattices are the same nodes, kinds and regions, and the
    discounts equal."""
    fields = ("x", "y", "z", "kind", "region", "region_rewards")
    first = lattices[0]
    for other, discount in zip(lattices[1:], discounts[1:], strict=True):
        same = other is first or all(np.array_equal(getattr(other, f), getattr(first, f))
                                     for f in fields)
        if not same or discount != discounts[0]:
            raise ValueError(f"{what}: the plans must share one lattice and discount")


def regime_switching(mdps: Sequence[GuidanceMDP], plans: Sequence[PolicyStore],
                     leave: Sequence[float], occupancy: Sequence[float], *, tolerance: float,
                     max_iterations: int, input_hash: str = "", progress: bool = False
                     ) -> PolicyStore:
    """The plan of persistent regimes (module docstring): regime k's model ``mdps[k]`` (its own
    solved plan ``plans[k]`` the start), left with probability ``leave[k]`` per decision;
    ``occupancy``: the stationary probability π_k of each regime (the share of time the flow
    spends in it, normalised here); the regime entered is drawn with q_j ∝ π_j·ε_j, so that π
    is stationary. Flown: Q = Σ_k π_k·Q_k, a* its greedy action, V = Q(s, a*).

    Raises:
        ValueError: fewer than two regimes, lengths that differ, models and plans on different
            lattices or discounts, ε outside [0, 1] or occupancies that are not positive.
    """
    count = len(mdps)
    if count < 2 or not len(plans) == len(leave) == len(occupancy) == count:
        raise ValueError(f"regime_switching: needs one model, plan, leaving probability and "
                         f"occupancy per regime for at least two regimes; got {count} models, "
                         f"{len(plans)} plans, {len(leave)} and {len(occupancy)}")
    lattice = plans[0].lattice
    _check_one_lattice("regime_switching", [*(p.lattice for p in plans),
                                            *(m.lattice for m in mdps)],
                       [*(p.discount for p in plans), *(m.discount for m in mdps)])
    eps = np.asarray(leave, dtype=np.float64)
    pi = np.asarray(occupancy, dtype=np.float64)
    if not ((eps >= 0) & (eps <= 1)).all() or not (pi > 0).all():
        raise ValueError(f"regime_switching: leaving probabilities must lie in [0, 1] and "
                         f"occupancies be positive; got {eps.tolist()}, {pi.tolist()}")
    pi = pi / pi.sum()
    entered = pi * eps
    entered = entered / entered.sum() if entered.sum() > 0 else pi
    started = time.perf_counter()
    gamma = plans[0].discount
    evaluate = all(m.risk_level == 1.0 for m in mdps)
    values = np.stack([np.asarray(p.value, dtype=np.float64) for p in plans])
    residuals: list[float] = []
    sweeps = 0
    bar = tqdm(total=max_iterations, desc="regime switching", unit="backup",
               disable=not progress)
    with bar:
        while True:
            arriving = entered @ values
            qs = [m.q_values((1.0 - e) * v + e * arriving)
                  for m, v, e in zip(mdps, values, eps, strict=True)]
            new = np.stack([q.max(axis=1) for q in qs])
            residuals.append(float(np.max(np.abs(new - values))))
            values = new
            bar.update()
            if residuals[-1] < tolerance or len(residuals) >= max_iterations:
                break
            if evaluate:
                values, done = _evaluate_regimes(mdps, qs, values, eps, entered, gamma,
                                                 EVALUATION_FRACTION * residuals[-1])
                sweeps += done
    converged = residuals[-1] < tolerance
    if not converged:
        warnings.warn(f"regime switching stopped at max_iterations={max_iterations} with "
                      f"residual {residuals[-1]:.3g} (tolerance {tolerance:g})", stacklevel=2)
    q = sum(share * q_k for share, q_k in zip(pi, qs, strict=True))
    action = greedy_actions(q, lattice.state_level)
    first = plans[0]
    return PolicyStore(
        lattice=lattice, value=q[np.arange(q.shape[0]), action], q=q, action=action,
        failure_penalty=first.failure_penalty, discount=gamma, parameters=first.parameters,
        solver={"method": f"regime switching over {count} plans",
                "leave_probabilities": eps.tolist(), "occupancy": pi.tolist(),
                "iterations": len(residuals), "evaluation_sweeps": sweeps,
                "converged": converged, "tolerance": tolerance,
                "residual": residuals[-1], "error_bound": gamma * residuals[-1] / (1 - gamma),
                "seconds": time.perf_counter() - started,
                "plans": [p.solver for p in plans]},
        residuals=np.asarray(residuals, dtype=np.float64), input_hash=input_hash)


def _evaluate_regimes(mdps: Sequence[GuidanceMDP], qs: Sequence[np.ndarray],
                      values: np.ndarray, eps: np.ndarray, entered: np.ndarray, gamma: float,
                      stop: float) -> tuple[np.ndarray, int]:
    """Modified policy iteration's evaluation for ``regime_switching``: the greedy policies of
    ``qs`` held, sweeps of V_k ← r_k + γ·(P_k·((1 − ε_k)·V_k + ε_k·Σ_j q_j·V_j) + c_k) on each
    policy's own chain (``GuidanceMDP.policy_system``) until a sweep changes the values by
    less than ``stop`` (at most ``EVALUATION_SWEEPS``): (values, sweeps)."""
    systems = []
    for mdp, q in zip(mdps, qs, strict=True):
        action = greedy_actions(q, mdp.lattice.state_level)
        transitions, terminal = mdp.policy_system(action)
        systems.append((transitions, mdp.policy_rewards(action) + gamma * terminal))
    sweeps, change = 0, np.inf
    while sweeps < EVALUATION_SWEEPS and change >= stop:
        arriving = entered @ values
        new = np.stack([fixed + gamma * (transitions @ ((1.0 - e) * v + e * arriving))
                        for (transitions, fixed), v, e in zip(systems, values, eps, strict=True)])
        change = float(np.max(np.abs(new - values)))
        values = new
        sweeps += 1
    return values, sweeps


def _finish(mdp: GuidanceMDP, value: np.ndarray, residuals: list[float], converged: bool,
            method: str, tolerance: float, started: float, evaluation_sweeps: int = 0
            ) -> Solution:
    q = mdp.q_values(value)
    action = greedy_actions(q, mdp.lattice.state_level)
    final = residuals[-1] if residuals else float("inf")
    gamma = mdp.discount
    return Solution(value=q[np.arange(mdp.n_states), action], q=q, action=action,
                    residuals=np.asarray(residuals, dtype=np.float64),
                    iterations=len(residuals), evaluation_sweeps=evaluation_sweeps,
                    converged=converged, method=method, tolerance=tolerance,
                    error_bound=gamma * final / (1.0 - gamma),
                    seconds=time.perf_counter() - started)


def solve(mdp: GuidanceMDP, *, tolerance: float, max_iterations: int,
          method: str = DEFAULT_METHOD, initial_value: np.ndarray | None = None,
          progress: bool = False) -> Solution:
    """Solve ``mdp`` (see the module docstring for the methods and their stopping rules).

    Args:
        mdp: the model.
        tolerance: stop when the Bellman residual is below this (reward units).
        max_iterations: at most this many Bellman backups (policy evaluations for
            ``"policy-iteration"``); a warning says when it is reached first.
        method: one of ``METHODS``.
        initial_value: start here instead of the method's default start.
        progress: show a progress bar.
    """
    if method not in METHODS:
        raise ValueError(f"solve: method {method!r} unknown; allowed: {', '.join(METHODS)}")
    if not tolerance > 0 or max_iterations < 1:
        raise ValueError(f"solve: need tolerance > 0 and max_iterations >= 1, got {tolerance}, "
                         f"{max_iterations}")
    started = time.perf_counter()
    if initial_value is not None:
        value = np.array(initial_value, dtype=np.float64)
    elif method == "modified-policy-iteration":
        value = np.full(mdp.n_states, mdp.value_lower_bound())
    else:
        value = np.zeros(mdp.n_states)
    if value.shape != (mdp.n_states,):
        raise ValueError(f"solve: initial_value must have shape ({mdp.n_states},)")
    if method == "policy-iteration":
        return _policy_iteration(mdp, value, max_iterations, progress, started, tolerance)
    lat = mdp.lattice
    arrays = mdp.backup_arguments()
    scalars = mdp.scalar_arguments()
    w_field = mdp.offset_field(value)
    residuals: list[float] = []
    evaluation_sweeps = 0
    converged = False
    new_value = np.empty_like(value)
    action = np.empty(mdp.n_states, dtype=np.int64)
    evaluate = _PolicyEvaluation(mdp, arrays, scalars, w_field)
    bar = tqdm(total=max_iterations, desc=f"solve ({method})", disable=not progress)
    for _ in range(max_iterations):
        if method == "gauss-seidel":
            residual = sweep_gauss_seidel(*arrays, w_field, mdp.action_lo, mdp.action_hi,
                                          mdp.feasible, lat.state_level, *scalars, value)
        else:
            backup_jacobi(*arrays, w_field, mdp.action_lo, mdp.action_hi, mdp.feasible,
                          lat.state_level, mdp.hold_values(w_field), *scalars, new_value,
                          action)
            residual = float(np.max(np.abs(new_value - value))) if value.size else 0.0
            value, new_value = new_value, value
            w_field[lat.state_column, lat.state_level] = value - mdp.failure_penalty
        residuals.append(float(residual))
        bar.update()
        bar.set_postfix(residual=f"{residual:.3g}", refresh=False)
        if residual < tolerance:
            converged = True
            break
        if method == "modified-policy-iteration":
            evaluation_sweeps += evaluate(action, value, EVALUATION_FRACTION * residual)
    bar.close()
    if not converged:
        warnings.warn(f"solve ({method}): residual {residuals[-1]:.3g} still above tolerance "
                      f"{tolerance:g} after max_iterations={max_iterations} backups",
                      RuntimeWarning, stacklevel=2)
    return _finish(mdp, value, residuals, converged, method, tolerance, started,
                   evaluation_sweeps)


class _PolicyEvaluation:
    """Modified policy iteration's approximate evaluation of the greedy policy: sweeps until
    one changes V by less than ``stop_change`` (at most ``EVALUATION_SWEEPS``), updating the
    values and the state entries of the offset field W in place. The policy's system
    (``policy_rows``) is kept while the policy repeats, as it does near convergence."""

    def __init__(self, mdp: GuidanceMDP, arrays: tuple, scalars: tuple, w_field: np.ndarray):
        self.mdp, self.arrays, self.scalars, self.w_field = mdp, arrays, scalars, w_field
        self._action: np.ndarray | None = None
        self._system: tuple = ()  # (begin, end, target, weight, offset); its buffers reused
        self._base = np.empty(0)

    def __call__(self, action: np.ndarray, value: np.ndarray, stop_change: float) -> int:
        """Evaluate ``action`` from ``value`` (updated in place); returns the sweeps made."""
        mdp, lat = self.mdp, self.mdp.lattice
        if mdp.risk_level < 1.0:
            for sweep in range(EVALUATION_SWEEPS):
                change = sweep_policy_risk(*self.arrays, self.w_field, action,
                                           lat.state_level, *self.scalars, value)
                if change < stop_change:
                    return sweep + 1
            return EVALUATION_SWEEPS
        penalty, gamma = mdp.failure_penalty, mdp.discount
        if self._action is None or not np.array_equal(action, self._action):
            self._action = action.copy()
            self._system = mdp.policy_entries(action, self._system[2:4] or None)
            self._base = mdp.policy_rewards(action) + (gamma - 1.0) * penalty
        offsets = value - penalty
        sweeps, _ = evaluate_policy(*self._system, self._base, gamma, offsets,
                                    EVALUATION_BLOCKS, EVALUATION_SWEEPS, stop_change, True)
        value[:] = offsets + penalty
        self.w_field[lat.state_column, lat.state_level] = offsets
        return sweeps


def _policy_iteration(mdp: GuidanceMDP, value: np.ndarray, max_iterations: int,
                      progress: bool, started: float, tolerance: float) -> Solution:
    if mdp.risk_level < 1.0:
        raise ValueError(f"solve: policy-iteration evaluates a policy by a linear solve, which "
                         f"holds for the expectation only, not for risk_level = "
                         f"{mdp.risk_level:g}: use another method")
    n = mdp.n_states
    states = np.arange(n)
    gamma = mdp.discount
    action = np.argmax(mdp.q_values(value), axis=1)
    identity = sp.identity(n, format="csr")
    residuals: list[float] = []
    converged = False
    for _ in tqdm(range(max_iterations), desc="solve (policy-iteration)", disable=not progress):
        p, c = mdp.policy_system(action)
        value = spsolve((identity - gamma * p).tocsc(), mdp.policy_rewards(action) + gamma * c)
        value = np.atleast_1d(value)
        q = mdp.q_values(value)
        best = q.max(axis=1)
        residuals.append(float(np.max(np.abs(best - value))) if n else 0.0)
        current = q[states, action]
        improve = best > current + POLICY_CHANGE_TOLERANCE * (1.0 + np.abs(best))
        if not improve.any():
            converged = True
            break
        action = np.where(improve, np.argmax(q, axis=1), action)
    if not converged:
        warnings.warn(f"solve (policy-iteration): the policy still changed after "
                      f"max_iterations={max_iterations} evaluations", RuntimeWarning,
                      stacklevel=3)
    return _finish(mdp, value, residuals, converged, "policy-iteration", tolerance, started)


# ----------------------------------------------------------------------------- the pipeline
class Plan(NamedTuple):
    """What ``plan`` produced.

    Attributes:
        store: the solved policy (V*, Q*, a*, parameters, provenance).
        flow_statistics: the velocity samples the MDP was built on.
        report: time per stage (s), sizes and solver figures, JSON-ready.
    """

    store: PolicyStore
    flow_statistics: FlowStatistics
    report: dict


def plan(cavity, lattice: Lattice, planner: PlannerConfig, vehicle: VehicleConfig, *,
         flow_statistics: FlowStatistics | None = None, sampler=None,
         method: str = DEFAULT_METHOD, progress: bool = True, input_hash: str = "") -> Plan:
    """Flow statistics → MDP → solve on ``lattice`` (``Lattice.for_planner``) for ``cavity``
    (an ``icenav.ocean.Cavity``): a pure function of its arguments, with no files. Caching the
    stages is the caller's business (``icenav.experiment.stages``).

    Args:
        cavity: the cavity (geometry and flow field).
        lattice: the lattice with its end regions.
        planner, vehicle: the parameters.
        flow_statistics: samples for this lattice (skips that stage), else computed.
        sampler: computes the flow statistics when they are not given, called as
            ``FlowStatistics.compute`` (e.g. ``icenav.parallel.Cluster.flow_statistics`` to
            sample on a dask cluster: the same bits).
        method: the solver method (``METHODS``).
        progress: show progress bars.
        input_hash: the caller's hash of the inputs, kept in the store as provenance.
    """
    stages: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        stages[name] = now - clock
        clock = now

    given = flow_statistics is not None
    if flow_statistics is None:
        compute = FlowStatistics.compute if sampler is None else sampler
        flow_statistics = compute(lattice, cavity.flow, planner.sample_fraction,
                                  progress=progress)
    else:
        flow_statistics.check_matches(lattice)
    lap("flow_statistics")
    mdp = GuidanceMDP.build(lattice, cavity.geometry, flow_statistics, planner, vehicle)
    lap("mdp")
    solution = solve(mdp, tolerance=planner.tolerance, max_iterations=planner.max_iterations,
                     method=method, progress=progress)
    lap("solve")
    store = PolicyStore(
        lattice=lattice, value=solution.value, q=solution.q, action=solution.action,
        failure_penalty=mdp.failure_penalty, discount=planner.discount,
        parameters={"planner": planner.model_dump(), "vehicle": vehicle.model_dump()},
        solver=solution.describe(), residuals=solution.residuals, input_hash=input_hash)
    lap("store")
    stages["total"] = sum(stages.values())
    report = {
        "stages_s": stages,
        "lattice": lattice.describe(),
        "flow_statistics": {"samples_per_state": flow_statistics.n_samples,
                            "snapshots_in_record": int(len(cavity.flow.times)),
                            "bytes": flow_statistics.nbytes, "given": given},
        "mdp": mdp.summary(),
        "solver": solution.describe(),
        "array_hash": store.array_hash,
    }
    return Plan(store, flow_statistics, report)
