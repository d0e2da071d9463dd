"""Outcome probabilities of a solved policy without Monte Carlo (``planning.reach``): a
hand-solvable corridor for the MDP's chain and the flow-model operator, the dense model's chain,
a Monte Carlo of the MDP's chain, and the flow model flown in continuous space on the built-in
scenario."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest
from support import channel_cavity, dense_model, random_problem

from icenav.config import Mission, PlannerConfig, VehicleConfig
from icenav.mission import resolve
from icenav.ocean.regions import Region
from icenav.planning import FlowStatistics, GuidanceMDP, Lattice, PolicyStore, plan
from icenav.planning.mdp import dwell_fractions
from icenav.planning.reach import LOST as FLOW_LOST
from icenav.planning.reach import (
    UNDER_WAY,
    ForecastOperator,
    flow_model_operator,
    fly_flow_model,
    forecast_from,
    forecast_reach,
)
from icenav.simulation import decision_count

FORWARD, STAY, LOST = 0.5, 0.3, 0.2


def channel_setup(transition: str):
    """(planner, vehicle, cavity, end region, lattice) of a uniform channel whose u·δ is one
    1000 m stride (4000 s decisions), the end region 1000 m east of the last column of
    states."""
    planner = PlannerConfig(stride_xy_m=1000.0, stride_z_m=25.0, decision_period_s=4000.0,
                            transition=transition)
    vehicle = VehicleConfig()
    cavity = channel_cavity(planner.stride_xy_m, planner.decision_period_s)
    end = Region("east_end", 50.0, box=(9400.0, 1e9, -1e9, 1e9))
    return planner, vehicle, cavity, end, Lattice.for_planner(cavity.geometry, [end], planner,
                                                              vehicle)


@pytest.fixture(scope="module")
def corridor():
    """A channel whose every state moves one stride east with probability FORWARD, stays with
    STAY and is swept out of the domain with LOST (three flow samples of those weights); the
    end region begins 1000 m east of the last column of states."""
    planner, vehicle, cavity, end, lattice = channel_setup("paper")
    x, y, z = lattice.state_positions()
    n = lattice.n_states
    speed = planner.stride_xy_m / planner.decision_period_s  # 0.25 m/s: exact in float32
    statistics = FlowStatistics(
        u=np.tile([speed, 0.0, -1000.0], (n, 1)), v=np.zeros((n, 3)),
        snapshot_index=np.arange(3), snapshot_time=np.arange(3.0), state_x=x, state_y=y,
        state_z=z, sample_fraction=1.0, sample_weight=np.array([FORWARD, STAY, LOST]))
    mdp = GuidanceMDP.build(lattice, cavity.geometry, statistics, planner, vehicle)
    strides_to_go = np.rint((9500.0 - x) / 1000.0).astype(int)
    store = PolicyStore(lattice=lattice, value=np.zeros(n),
                        q=np.where(mdp.feasible, 0.0, -np.inf), action=lattice.state_level,
                        failure_penalty=mdp.failure_penalty, discount=mdp.discount,
                        parameters={}, solver={}, residuals=np.zeros(0))

    def operator(refinement: int | None) -> ForecastOperator:
        """The MDP's chain (None) or the flow-model operator at ``refinement``."""
        if refinement is None:
            return ForecastOperator.of_chain(mdp, lattice.state_level)
        return flow_model_operator(store, statistics, cavity.geometry, [end],
                                   decision_period_s=planner.decision_period_s,
                                   sea_margin_m=None, refinement=refinement)

    return operator, strides_to_go


def hand_reach(m: int, horizon: int) -> float:
    """P(the m-th step east comes at decision k ≤ horizon, with no loss before)."""
    return sum(comb(k - 1, m - 1) * FORWARD ** m * STAY ** (k - m) for k in range(m, horizon + 1))


def hand_lost(m: int, horizon: int) -> float:
    """P(swept out at some decision k ≤ horizon while fewer than m steps east are done)."""
    return sum(LOST * comb(k - 1, j) * FORWARD ** j * STAY ** (k - 1 - j)
               for k in range(1, horizon + 1) for j in range(min(m, k)))


@pytest.mark.parametrize("refinement", [None, 1, 2])
def test_a_hand_solvable_chain_has_the_hand_computed_probabilities(corridor, refinement):
    """The MDP's chain and the flow-model operator (every step lands on a node of its
    lattice, so neither interpolates) both give the hand-computed probabilities."""
    operator, to_go = corridor
    horizon = 12
    x_tracked = int(np.flatnonzero(to_go == 4)[0])
    forecast = forecast_reach(operator(refinement), horizon, tracked_states=[x_tracked])
    for m in range(1, 10):
        states = to_go == m
        assert states.any()
        np.testing.assert_allclose(forecast.reach[states, 0], hand_reach(m, horizon), atol=1e-12)
        np.testing.assert_allclose(forecast.lost[states], hand_lost(m, horizon), atol=1e-12)
        np.testing.assert_allclose(forecast.timed_out[states],
                                   1.0 - hand_reach(m, horizon) - hand_lost(m, horizon),
                                   atol=1e-12)
    # arrival times from 4 strides away: P(T = k) = C(k−1, 3)·q⁴·s^(k−4)
    p_at = np.array([comb(k - 1, 3) * FORWARD ** 4 * STAY ** (k - 4) if k >= 4 else 0.0
                     for k in range(horizon + 1)])
    np.testing.assert_allclose(forecast.arrival_cdf[:, 0], np.cumsum(p_at), atol=1e-12)
    mean_h = (p_at * np.arange(horizon + 1)).sum() / p_at.sum() * 4000.0 / 3600.0
    median_h = np.argmax(np.cumsum(p_at) >= 0.5 * p_at.sum()) * 4000.0 / 3600.0
    outlook = forecast.at(x_tracked)
    assert outlook["mean_arrival_h"] == pytest.approx(mean_h, rel=1e-12)
    assert outlook["median_arrival_h"] == pytest.approx(median_h, rel=1e-12)
    assert outlook["reached_by_region"] == {"east_end": pytest.approx(hand_reach(4, horizon))}
    # without a limit the chain reaches the region with probability (q / (q + r))^m
    long = forecast_reach(operator(refinement), 2000)
    np.testing.assert_allclose(long.reach[to_go == 3, 0], (FORWARD / (FORWARD + LOST)) ** 3,
                               atol=1e-12)


def test_the_dwell_transition_has_the_hand_computed_probabilities():
    """A channel whose top level moves one stride east per period and whose other levels are
    still, every state commanded to the top: with the dwell transition a vehicle ℓ levels down
    drifts with the top's flow with probability φ_ℓ (``dwell_fractions``), so from m strides
    away it arrives within m decisions with probability φ_ℓ and within m + 1 surely (the
    paper's transition: never within m). The MDP's chain, the operator at r = 1 and 2, and the
    flow model flown in continuous space agree."""
    planner, vehicle, cavity, end, lattice = channel_setup("dwell")
    x, y, z = lattice.state_positions()
    n = lattice.n_states
    speed = planner.stride_xy_m / planner.decision_period_s
    top = lattice.state_level == 0
    statistics = FlowStatistics(
        u=np.where(top, speed, 0.0)[:, None], v=np.zeros((n, 1)), snapshot_index=np.arange(1),
        snapshot_time=np.zeros(1), state_x=x, state_y=y, state_z=z, sample_fraction=1.0)
    mdp = GuidanceMDP.build(lattice, cavity.geometry, statistics, planner, vehicle)
    action = np.zeros(n, dtype=np.int64)
    store = PolicyStore(lattice=lattice, value=np.zeros(n), q=np.where(mdp.feasible, 0.0, -np.inf),
                        action=action, failure_penalty=mdp.failure_penalty,
                        discount=mdp.discount, parameters={}, solver={}, residuals=np.zeros(0))
    phi = dwell_fractions(lattice, planner, vehicle)[lattice.n_levels - 1 - lattice.state_level]
    to_go = np.rint((9500.0 - x) / 1000.0).astype(int)
    inside = (to_go >= 2) & (to_go <= 7) & (x > 1000.0)  # clear of the slow west half cell
    where = {"decision_period_s": planner.decision_period_s, "sea_margin_m": None}
    operators = [ForecastOperator.of_chain(mdp, action),
                 *[flow_model_operator(store, statistics, cavity.geometry, [end],
                                       refinement=r, dwell=mdp.dwell, **where) for r in (1, 2)]]
    for operator in operators:
        for m in range(2, 8):
            states = inside & (to_go == m)
            assert states.any() and (states & ~top).any()
            within_m = forecast_reach(operator, m).reach[states, 0]
            np.testing.assert_allclose(within_m, np.where(top[states], 1.0, phi[states]),
                                       atol=1e-12)
            np.testing.assert_allclose(forecast_reach(operator, m + 1).reach[states, 0], 1.0,
                                       atol=1e-12)
    assert 0.5 < phi[~top].min() and phi[~top].max() < 1.0
    paper = flow_model_operator(store, statistics, cavity.geometry, [end], refinement=1, **where)
    states = inside & (to_go == 4) & ~top
    assert np.all(forecast_reach(paper, 4).reach[states, 0] == 0.0)
    deep = int(np.flatnonzero(states & (lattice.state_level == lattice.state_level.max()))[0])
    outcome = fly_flow_model(store, statistics, cavity.geometry, [end],
                             tuple(np.array(lattice.state_positions())[:, deep]), 4000, 4,
                             rng=np.random.default_rng(0), dwell=mdp.dwell, **where)
    assert np.mean(outcome == 0) == pytest.approx(phi[deep], abs=4 * np.sqrt(0.25 / 4000))


@pytest.mark.parametrize("refinement", [None, 1, 2])
def test_forward_from_one_state_equals_the_backward_forecast(corridor, refinement):
    """``forecast_from`` (one state's mass carried forward) gives the backward forecast's
    record at the hand-solved corridor, arrival times included."""
    operator, to_go = corridor
    op = operator(refinement)
    horizon = 12
    for m in (1, 4, 9):
        state = int(np.flatnonzero(to_go == m)[0])
        backward = forecast_reach(op, horizon, tracked_states=[state]).at(state)
        forward = forecast_from(op, state, horizon)
        record = forward.at(0)
        for key in ("reached", "lost", "timed_out", "mean_arrival_h", "median_arrival_h"):
            assert record[key] == pytest.approx(backward[key], abs=1e-12)
        assert record["method"] == backward["method"]
        np.testing.assert_allclose(forward.arrival_cdf[:, 0], forecast_reach(
            op, horizon, tracked_states=[state]).arrival_cdf[:, 0], atol=1e-12)
    with pytest.raises(ValueError, match="decisions must be a positive number"):
        forecast_from(op, 0, 0)


def test_the_chain_is_the_dense_models_under_the_policy():
    problem = random_problem(21)
    P, _, feasible = dense_model(problem)
    n = problem.lattice.n_states
    rng = np.random.default_rng(2)
    action = np.array([rng.choice(np.flatnonzero(row)) for row in feasible])
    chain = problem.mdp.policy_chain(action)
    s = np.arange(n)
    np.testing.assert_allclose(chain.transitions.toarray(), P[action, s, :n], atol=1e-12)
    np.testing.assert_allclose(chain.arrival[:, 0], P[action, s, n + 1], atol=1e-12)
    np.testing.assert_allclose(chain.lost, P[action, s, n], atol=1e-12)
    # within H decisions: the dense chain iterated H times
    horizon = 7
    reach, lost = np.zeros(n), np.zeros(n)
    for _ in range(horizon):
        reach, lost = P[action, s, n + 1] + P[action, s, :n] @ reach, \
            P[action, s, n] + P[action, s, :n] @ lost
    forecast = forecast_reach(ForecastOperator.of_chain(problem.mdp, action), horizon)
    np.testing.assert_allclose(forecast.reach[:, 0], reach, atol=1e-12)
    np.testing.assert_allclose(forecast.lost, lost, atol=1e-12)
    with pytest.raises(ValueError, match="infeasible action: level"):
        bad = action.copy()
        row = int(np.flatnonzero((~feasible).any(axis=1))[0])
        bad[row] = int(np.flatnonzero(~feasible[row])[0])
        ForecastOperator.of_chain(problem.mdp, bad)
    with pytest.raises(ValueError, match="decisions must be a positive"):
        forecast_reach(ForecastOperator.of_chain(problem.mdp, action), 0)


def sample_chain(chain, starts: np.ndarray, horizon: int, rng: np.random.Generator
                 ) -> np.ndarray:
    """Outcome of each vehicle (region index, −1 lost, −2 timed out) by drawing every step of
    the chain: the reference Monte Carlo of the planning model."""
    n = chain.transitions.shape[0]
    n_regions = chain.arrival.shape[1]
    state = starts.copy()
    outcome = np.full(starts.size, -2)
    for _ in range(horizon):
        alive = np.flatnonzero(outcome == -2)
        if alive.size == 0:
            break
        draw = rng.random(alive.size)
        for i, v in enumerate(alive):
            s = state[v]
            row = chain.transitions.getrow(s)
            masses = np.concatenate([chain.arrival[s], [chain.lost[s]], row.data])
            pick = min(int(np.searchsorted(np.cumsum(masses), draw[i], side="right")),
                       masses.size - 1)
            if pick < n_regions:
                outcome[v] = pick
            elif pick == n_regions:
                outcome[v] = -1
            else:
                state[v] = row.indices[pick - n_regions - 1]
    assert state.max() < n
    return outcome


def test_exact_reach_matches_a_monte_carlo_of_the_planning_model_on_the_built_in_scenario():
    """Several start states of the built-in scenario's solved MDP: the exact probabilities of
    reaching, being lost and timing out within the experiment's horizon lie within the 99.9 %
    confidence interval of 400 vehicles drawn through the planning model's chain."""
    mission = Mission()
    resolved = resolve(mission)
    planned = plan(resolved.cavity, resolved.lattice, mission.planner, mission.vehicle,
                   progress=False)
    mdp = GuidanceMDP.build(planned.store.lattice, resolved.cavity.geometry,
                            planned.flow_statistics, mission.planner, mission.vehicle)
    horizon = int(np.ceil(mission.experiment.horizon_days * 86400.0
                          / mission.planner.decision_period_s))
    forecast = forecast_reach(ForecastOperator.of_chain(mdp, planned.store.action), horizon)
    chain = mdp.policy_chain(planned.store.action)
    rng = np.random.default_rng(5)
    uncertain = np.flatnonzero((forecast.reach_any > 0.15) & (forecast.reach_any < 0.85)
                               & (forecast.lost > 0.05))
    starts = [int(planned.store.nearest_state(*resolved.start)[0][0]),
              *rng.choice(uncertain, 3, replace=False)]
    n = 400
    for s in starts:
        outcome = sample_chain(chain, np.full(n, s), horizon, rng)
        for estimate, exact in ((np.mean(outcome >= 0), forecast.reach_any[s]),
                                (np.mean(outcome == -1), forecast.lost[s]),
                                (np.mean(outcome == -2), forecast.timed_out[s])):
            sigma = np.sqrt(max(exact * (1 - exact), 1e-4) / n)
            assert abs(estimate - exact) < 3.3 * sigma, (s, estimate, exact)


def test_the_flow_model_forecast_matches_the_flow_model_flown_in_continuous_space():
    """The built-in scenario's solved MDP at forecast refinement 3, at the start's state and
    five uncertain states drawn at random: 800 vehicles flown in the flow model in continuous
    space (each decision its own flow sample, outcomes at the landing point) reach, are lost
    and time out within the 99.9 % interval of the forecast at five of the six (along walls the
    forecast converges more slowly: the README's table), where the MDP's own chain misses it
    at two or more; the forecast's largest error is a third of the chain's."""
    mission = Mission()
    resolved = resolve(mission)
    planner = mission.planner
    planned = plan(resolved.cavity, resolved.lattice, planner, mission.vehicle, progress=False)
    store, geometry = planned.store, resolved.cavity.geometry
    statistics = planned.flow_statistics.as_planned(store.lattice, planner)
    where = {"decision_period_s": planner.decision_period_s,
             "sea_margin_m": planner.sea_margin_km * 1000.0}
    horizon = decision_count(mission.experiment, planner)
    operator = flow_model_operator(store, statistics, geometry, resolved.regions, refinement=3,
                                   **where)
    forecast = forecast_reach(operator, horizon)
    chain = forecast_reach(ForecastOperator.of_chain(
        GuidanceMDP.build(store.lattice, geometry, planned.flow_statistics, planner,
                          mission.vehicle), store.action), horizon)
    rng = np.random.default_rng(5)
    uncertain = np.flatnonzero((forecast.reach_any > 0.15) & (forecast.reach_any < 0.85))
    starts = [int(store.nearest_state(*resolved.start)[0][0]),
              *rng.choice(uncertain, 5, replace=False)]
    # carried forward from the start it gives the same forecast, but for the clipping
    forward = forecast_from(operator, starts[0], horizon).at(0)
    assert abs(forward["reached"] - forecast.reach_any[starts[0]]) < 2e-3
    assert abs(forward["lost"] - forecast.lost[starts[0]]) < 2e-3
    positions = np.column_stack(store.lattice.state_positions())
    n = 800
    agreement = {"forecast": [], "chain": []}  # per state: (within the interval, worst error)
    for s in starts:
        outcome = fly_flow_model(store, statistics, geometry, resolved.regions, positions[s], n,
                                 horizon, rng=rng, **where)
        estimates = np.array([np.mean(outcome >= 0), np.mean(outcome == FLOW_LOST),
                              np.mean(outcome == UNDER_WAY)])
        for name, model in (("forecast", forecast), ("chain", chain)):
            exact = np.array([model.reach_any[s], model.lost[s], model.timed_out[s]])
            sigma = np.sqrt(np.maximum(exact * (1 - exact), 1e-4) / n)
            error = np.abs(estimates - exact)
            agreement[name].append((bool(np.all(error < 3.3 * sigma)), float(error.max())))
    within = {name: sum(inside for inside, _ in rows) for name, rows in agreement.items()}
    worst = {name: max(e for _, e in rows) for name, rows in agreement.items()}
    assert within["forecast"] >= 5 and within["chain"] <= 4, agreement
    assert worst["forecast"] < worst["chain"] / 3, agreement
