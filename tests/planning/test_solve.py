"""Solving the guidance MDP: hand-solvable channel, dense linear solve of the returned policy,
mdptoolbox-hiive's value iteration, the stopping bound, monotonicity in the end reward, the
block policy evaluation of modified policy iteration, and persistent regimes against the dense
product MDP of position and regime."""

from __future__ import annotations

from dataclasses import replace

import numba
import numpy as np
import pytest
from hiive.mdptoolbox.mdp import ValueIteration
from support import channel_cavity, dense_model, dwell_reference, random_problem

from icenav.config import PlannerConfig, VehicleConfig
from icenav.ocean.regions import Region
from icenav.planning.lattice import Lattice
from icenav.planning.mdp import GuidanceMDP, dwell_fractions, evaluate_policy
from icenav.planning.solve import METHODS, plan, regime_switching, solve
from icenav.planning.store import PolicyStore

TIGHT = 1e-11


@pytest.fixture(scope="module")
def problems():
    return [random_problem(seed) for seed in (11, 12)]


@pytest.fixture(scope="module")
def references(problems):
    return [dense_model(p) for p in problems]


# ----------------------------------------------------------------------------- known answer
@pytest.mark.parametrize("method", METHODS)
def test_uniform_channel_flow_has_the_hand_computed_values(method):
    """u·δ = one stride: a state n strides before the end region reaches it in n steps, with
    V = γ^n·R − e_h·(1 − γ^n)/(1 − γ); staying at its depth is optimal (ascent costs)."""
    planner = PlannerConfig(stride_xy_m=1000.0, stride_z_m=25.0, tolerance=1e-10,
                            discount=0.95, end_reward=50.0)
    vehicle = VehicleConfig()
    cavity = channel_cavity(planner.stride_xy_m, planner.decision_period_s)
    end = Region("east_end", 50.0, box=(9400.0, 1e9, -1e9, 1e9))
    lattice = Lattice.for_planner(cavity.geometry, [end], planner, vehicle)
    store, _, report = plan(cavity, lattice, planner, vehicle, progress=False, method=method)
    lat = store.lattice
    x, _, _ = lat.state_positions()
    gamma, reward = planner.discount, 50.0
    hotel = vehicle.hotel_power_w * planner.decision_period_s / 1000 * planner.energy_weight_per_kj
    steps = np.rint((9500.0 - x) / 1000.0)
    expected = gamma ** steps * reward - hotel * (1 - gamma ** steps) / (1 - gamma)
    # the first node (x = 500 m) lies in the half cell by the closed west face, where the model
    # flow slows to 0: it is not uniform there
    uniform = x > 1000.0
    assert uniform.sum() == 8 * 3 * lat.n_levels
    assert np.allclose(store.value[uniform], expected[uniform], atol=1e-8)
    assert np.array_equal(store.action[uniform], lat.state_level[uniform])
    assert report["solver"]["converged"] and report["mdp"]["states"] == lat.n_states
    assert set(report["stages_s"]) == {"flow_statistics", "mdp", "solve", "store", "total"}


# ----------------------------------------------------------------------------- references
@pytest.mark.parametrize("method", METHODS)
def test_returned_policy_value_solves_the_dense_linear_system(problems, references, method):
    for problem, (P, R, feasible) in zip(problems, references, strict=True):
        sol = solve(problem.mdp, tolerance=TIGHT, max_iterations=5000, method=method)
        n = problem.lattice.n_states
        s = np.arange(n)
        assert np.all(feasible[s, sol.action])
        gamma = problem.planner.discount
        p_pi = P[sol.action, s, :n]
        v_pi = np.linalg.solve(np.eye(n) - gamma * p_pi, R[s, sol.action])
        assert np.max(np.abs(sol.value - v_pi)) < 1e-6
        # and V is a fixed point of the dense Bellman operator
        q = np.where(feasible, R + gamma * np.einsum("asj,j->sa", P[:, :, :n], sol.value),
                     -np.inf)
        assert np.max(np.abs(q.max(axis=1) - sol.value)) < 1e-6
        assert np.allclose(sol.q[feasible], q[feasible], atol=1e-6)
        assert np.all(np.isneginf(sol.q[~feasible]))


@pytest.mark.parametrize("method", METHODS)
def test_the_dwell_transition_solves_its_dense_mixture(method):
    """Every method on the dwell transition's model (``planning.mdp.dwell_fractions``) reaches
    the fixed point of the dense mixture's Bellman operator, and its policy's value solves the
    mixture's linear system."""
    problem = random_problem(12, transition="dwell")
    P, R, feasible = dense_model(problem)
    phi = dwell_fractions(problem.lattice, problem.planner, problem.vehicle)
    P, R = dwell_reference(problem, P, R, phi)
    sol = solve(problem.mdp, tolerance=TIGHT, max_iterations=5000, method=method)
    n = problem.lattice.n_states
    s = np.arange(n)
    gamma = problem.planner.discount
    v_pi = np.linalg.solve(np.eye(n) - gamma * P[sol.action, s, :n], R[s, sol.action])
    assert np.max(np.abs(sol.value - v_pi)) < 1e-6
    q = np.where(feasible, R + gamma * np.einsum("asj,j->sa", P[:, :, :n], sol.value), -np.inf)
    assert np.max(np.abs(q.max(axis=1) - sol.value)) < 1e-6


def test_value_iteration_agrees_with_mdptoolbox_hiive(problems, references):
    for problem, (P, R, feasible) in zip(problems, references, strict=True):
        n, n_levels = R.shape
        gamma = problem.planner.discount
        # mdptoolbox form: absorbing zero-reward failure and end states; infeasible actions
        # lead to failure with a reward no policy would accept
        matrices = []
        for a in range(n_levels):
            m = np.zeros((n + 2, n + 2))
            m[:n] = np.where(feasible[:, a:a + 1], P[a], 0.0)
            m[:n, n] += ~feasible[:, a]
            m[n, n] = m[n + 1, n + 1] = 1.0
            matrices.append(m)
        rewards = np.zeros((n + 2, n_levels))
        rewards[:n] = np.where(feasible, R, -1e6)
        tool = ValueIteration(np.array(matrices), rewards, gamma, epsilon=1e-10,
                              max_iter=100_000)
        tool.run()
        ours = solve(problem.mdp, tolerance=TIGHT, max_iterations=5000, method="value-iteration")
        assert np.max(np.abs(np.asarray(tool.V)[:n] - ours.value)) < 1e-6
        # same policy wherever the best action is not tied to within 1e-6
        q = ours.q
        gap = np.sort(q, axis=1)[:, -1] - np.sort(q, axis=1)[:, -2]
        clear = gap > 1e-6
        assert clear.mean() > 0.5
        assert np.array_equal(np.asarray(tool.policy)[:n][clear], ours.action[clear])
        s = np.arange(n)
        assert np.all(q[s, np.asarray(tool.policy)[:n]] >= ours.value - 1e-6)


def test_all_methods_agree(problems):
    problem = problems[0]
    solutions = [solve(problem.mdp, tolerance=TIGHT, max_iterations=5000, method=m)
                 for m in METHODS]
    for other in solutions[1:]:
        assert np.max(np.abs(other.value - solutions[0].value)) < 1e-8
        assert np.allclose(other.q[np.isfinite(other.q)],
                           solutions[0].q[np.isfinite(solutions[0].q)], atol=1e-8)


# ----------------------------------------------------------------------------- properties
@pytest.mark.parametrize("method", ["value-iteration", "gauss-seidel",
                                    "modified-policy-iteration"])
def test_stated_error_bound_holds(problems, method):
    problem = problems[1]
    exact = solve(problem.mdp, tolerance=TIGHT, max_iterations=5000, method="policy-iteration")
    for tolerance in (1.0, 1e-1, 1e-3):
        sol = solve(problem.mdp, tolerance=tolerance, max_iterations=5000, method=method)
        gamma = problem.planner.discount
        assert sol.converged and sol.residuals[-1] < tolerance
        assert sol.error_bound == pytest.approx(gamma * sol.residuals[-1] / (1 - gamma))
        assert np.max(np.abs(sol.value - exact.value)) <= sol.error_bound
        assert sol.error_bound <= gamma * tolerance / (1 - gamma)


def test_jacobi_residuals_contract_by_gamma(problems):
    problem = problems[0]
    sol = solve(problem.mdp, tolerance=1e-8, max_iterations=5000, method="value-iteration")
    r = sol.residuals
    assert np.all(r[1:] <= problem.planner.discount * r[:-1] * (1 + 1e-9) + 1e-13)


def test_value_grows_with_the_end_reward():
    low = random_problem(21, end_reward=10.0)
    high = random_problem(21, end_reward=25.0)
    v_low = solve(low.mdp, tolerance=TIGHT, max_iterations=5000).value
    v_high = solve(high.mdp, tolerance=TIGHT, max_iterations=5000).value
    assert np.all(v_high >= v_low - 1e-8)
    assert np.any(v_high > v_low + 1.0)


def test_lower_bound_start_of_modified_policy_iteration(problems):
    """L = value_lower_bound satisfies T·L ≥ L and L ≤ V*, so modified policy iteration rises
    monotonically to V*."""
    mdp = problems[0].mdp
    low = np.full(mdp.n_states, mdp.value_lower_bound())
    assert np.all(mdp.q_values(low).max(axis=1) >= low)
    exact = solve(mdp, tolerance=TIGHT, max_iterations=100, method="policy-iteration")
    assert np.all(low <= exact.value)
    sol = solve(mdp, tolerance=1e-9, max_iterations=5000, method="modified-policy-iteration")
    assert sol.evaluation_sweeps > sol.iterations
    assert np.max(np.abs(sol.value - exact.value)) <= sol.error_bound


def test_bad_arguments_are_rejected(problems):
    with pytest.raises(ValueError, match="allowed: modified-policy-iteration"):
        solve(problems[0].mdp, tolerance=1e-3, max_iterations=10, method="magic")
    with pytest.warns(RuntimeWarning, match="still above tolerance"):
        sol = solve(problems[0].mdp, tolerance=1e-12, max_iterations=2, method="value-iteration")
    assert not sol.converged and sol.iterations == 2


# ----------------------------------------------------------------------------- policy evaluation
@pytest.mark.parametrize("blocks", [1, 2, 5])
def test_block_evaluation_converges_to_the_policys_exact_value(problems, references, blocks):
    """Block Gauss–Seidel sweeps of the policy's state-space system (``policy_rows``) reach
    V_π of the dense model, (I − γ·P_π)·V_π = R_π, whatever the number of blocks."""
    for problem, (P, R, _) in zip(problems, references, strict=True):
        mdp = problem.mdp
        n, gamma, penalty = mdp.n_states, mdp.discount, mdp.failure_penalty
        action = solve(mdp, tolerance=1e-3, max_iterations=500).action
        states = np.arange(n)
        exact = np.linalg.solve(np.eye(n) - gamma * P[action, states, :n], R[states, action])
        begin, end, target, weight, offset = mdp.policy_entries(action)
        for s in range(n):  # merged per target, in order
            assert np.all(np.diff(target[begin[s]:end[s]]) > 0)
        offsets = np.full(n, mdp.value_lower_bound() - penalty)
        base = mdp.policy_rewards(action) + (gamma - 1.0) * penalty
        sweeps, change = evaluate_policy(begin, end, target, weight, offset, base, gamma,
                                         offsets, blocks, 100_000, 1e-13, True)
        assert change < 1e-13 and sweeps < 100_000
        assert np.allclose(offsets + penalty, exact, rtol=0, atol=1e-9)


def test_block_evaluation_does_not_depend_on_the_thread_count(problems):
    mdp = problems[1].mdp
    n, gamma, penalty = mdp.n_states, mdp.discount, mdp.failure_penalty
    action = solve(mdp, tolerance=1e-3, max_iterations=500).action
    begin, end, target, weight, offset = mdp.policy_entries(action)
    base = mdp.policy_rewards(action) + (gamma - 1.0) * penalty
    results = []
    for threads in (1, numba.config.NUMBA_NUM_THREADS):
        offsets = np.full(n, mdp.value_lower_bound() - penalty)
        numba.set_num_threads(threads)
        try:
            evaluate_policy(begin, end, target, weight, offset, base, gamma, offsets, 3, 7,
                            0.0, True)
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        results.append(offsets)
    assert np.array_equal(results[0], results[1])


def test_extrapolation_removes_the_slow_mode_a_capped_evaluation_leaves():
    """A random sparse system whose rows keep 99.9 % of their mass (a recirculation vehicles
    take thousands of steps to leave) at γ = 0.999: after 60 sweeps the error is the slow mode's,
    and Aitken's extrapolation removes nearly all of it."""
    rng = np.random.default_rng(5)
    n, per_row, gamma = 400, 6, 0.999
    begin = np.arange(0, n * per_row, per_row, dtype=np.int64)
    end = begin + per_row
    target = np.sort(rng.integers(0, n, size=(n, per_row)), axis=1).astype(np.int32).ravel()
    weight = rng.uniform(0.5, 1.0, size=(n, per_row))
    weight = (0.999 * weight / weight.sum(axis=1, keepdims=True)).ravel()
    offset, base = np.zeros(n), rng.uniform(-2.0, -1.0, n)
    p = np.zeros((n, n))
    np.add.at(p, (np.repeat(np.arange(n), per_row), target), weight)
    exact = np.linalg.solve(np.eye(n) - gamma * p, base)
    errors = {}
    for extrapolate in (False, True):
        w = np.zeros(n)
        sweeps, _ = evaluate_policy(begin, end, target, weight, offset, base, gamma, w, 2, 60,
                                    0.0, extrapolate)
        assert sweeps == 60
        errors[extrapolate] = np.max(np.abs(w - exact))
    assert errors[False] > 100.0  # the slow mode: |exact| ≈ 750, 60 sweeps cover a small part
    assert errors[True] < 1e-3 * errors[False]


# ----------------------------------------------------------------------------- persistent regimes
def _solved_store(problem) -> PolicyStore:
    sol = solve(problem.mdp, tolerance=TIGHT, max_iterations=5000)
    return PolicyStore(lattice=problem.lattice, value=sol.value, q=sol.q, action=sol.action,
                       failure_penalty=problem.mdp.failure_penalty,
                       discount=problem.planner.discount, parameters={}, solver=sol.describe(),
                       residuals=sol.residuals)


def _regime(problem, seed: int, mean_u: float):
    """``problem`` with other flow samples on the same lattice (another regime)."""
    rng = np.random.default_rng(seed)
    shape = problem.statistics.u.shape
    statistics = replace(problem.statistics, u=rng.normal(mean_u, 0.12, size=shape),
                         v=rng.normal(0.0, 0.1, size=shape))
    return replace(problem, statistics=statistics, mdp=GuidanceMDP.build(
        problem.lattice, problem.geometry, statistics, problem.planner, problem.vehicle))


@pytest.mark.parametrize("leave", [(0.3, 0.1), (1.0, 0.5)])
def test_persistent_regimes_solve_the_product_mdp_of_position_and_regime(problems, leave):
    """``regime_switching`` against dense value iteration on the states (regime k, s): from
    (k, s) under a, s' ~ P_k(·|s, a), then the regime stays with probability 1 − ε_k or is
    drawn again with q_j ∝ π_j·ε_j; the plan flown is Σ_k π_k·Q_k."""
    regimes = [problems[0], _regime(problems[0], 5, -0.05), _regime(problems[0], 6, 0.3)]
    leave = (*leave, 0.0)  # the third regime, once entered, is never left
    occupancy = np.array([2.0, 1.0, 1.0])
    pi = occupancy / occupancy.sum()
    entered = pi * np.array(leave) / np.sum(pi * np.array(leave))
    dense = [dense_model(r) for r in regimes]
    feasible = dense[0][2]
    gamma = regimes[0].planner.discount
    n = regimes[0].lattice.n_states
    values = np.zeros((3, n))
    for _ in range(3000):
        arriving = entered @ values
        q = np.stack([np.where(feasible, R + gamma * np.einsum(
            "asj,j->sa", P[:, :, :n], (1 - e) * v + e * arriving), -np.inf)
            for (P, R, _), v, e in zip(dense, values, leave, strict=True)])
        values = q.max(axis=2)
    expected = np.einsum("k,ksl->sl", pi, q)
    store = regime_switching([r.mdp for r in regimes], [_solved_store(r) for r in regimes],
                             leave, occupancy, tolerance=TIGHT, max_iterations=5000)
    assert store.solver["converged"] and store.solver["method"] == "regime switching over 3 plans"
    assert store.solver["evaluation_sweeps"] > 0  # modified policy iteration's evaluations ran
    np.testing.assert_allclose(store.solver["occupancy"], pi)
    np.testing.assert_allclose(store.q[feasible], expected[feasible], atol=1e-7)
    assert np.all(np.isneginf(store.q[~feasible]))
    best = store.q[np.arange(n), store.action]
    np.testing.assert_array_equal(best, store.q.max(axis=1))
    np.testing.assert_array_equal(store.value, best)


def test_regimes_never_left_are_their_own_plans_and_one_regime_twice_is_that_plan(problems):
    one, other = problems[0], _regime(problems[0], 5, -0.05)
    plans = [_solved_store(one), _solved_store(other)]
    kept = regime_switching([one.mdp, other.mdp], plans, (0.0, 0.0), (1.0, 3.0),
                            tolerance=TIGHT, max_iterations=5000)
    assert kept.solver["iterations"] == 1  # each V*_k is already the fixed point
    np.testing.assert_allclose(kept.q, 0.25 * plans[0].q + 0.75 * plans[1].q, atol=1e-9)
    twice = regime_switching([one.mdp, one.mdp], [plans[0], plans[0]], (0.4, 0.9), (1.0, 1.0),
                             tolerance=TIGHT, max_iterations=5000)
    np.testing.assert_allclose(twice.q, plans[0].q, atol=1e-8)
    np.testing.assert_array_equal(twice.action, plans[0].action)
    averse = random_problem(11, risk_level=0.5)  # the risk-averse backup: value iteration only
    own = _solved_store(averse)
    both = regime_switching([averse.mdp, averse.mdp], [own, own], (0.4, 0.9), (1.0, 1.0),
                            tolerance=TIGHT, max_iterations=5000)
    assert both.solver["evaluation_sweeps"] == 0
    np.testing.assert_allclose(both.q, own.q, atol=1e-8)
    with pytest.raises(ValueError, match="at least two regimes"):
        regime_switching([one.mdp], plans[:1], (0.1,), (1.0,), tolerance=1e-6,
                         max_iterations=10)
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        regime_switching([one.mdp, other.mdp], plans, (0.1, 1.5), (1.0, 1.0), tolerance=1e-6,
                         max_iterations=10)
    with pytest.raises(ValueError, match="one lattice and discount"):
        regime_switching([one.mdp, problems[1].mdp], plans, (0.1, 0.1), (1.0, 1.0),
                         tolerance=1e-6, max_iterations=10)
