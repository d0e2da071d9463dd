"""The guidance MDP: flow statistics, action sets, rewards and transitions against a slow,
obviously correct reference built here with loops (paper eqs. 2–3 and 6)."""

from __future__ import annotations

import dask.array as da
import numpy as np
import pytest
from support import (
    Problem,
    dense_model,
    depth_law_progress,
    dwell_reference,
    failure_worth,
    random_problem,
    sample_outcomes,
    step_reward,
)

from icenav.config import PlannerConfig, VehicleConfig
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.flow import sample_indices
from icenav.ocean.geometry import Geometry
from icenav.ocean.grid import CGrid
from icenav.ocean.regions import Region
from icenav.planning.flowstats import FlowStatistics
from icenav.planning.lattice import Lattice, NodeKind
from icenav.planning.mdp import GuidanceMDP, action_sets, dwell_fractions, energy_costs


@pytest.fixture(scope="module")
def problem() -> Problem:
    return random_problem(3)


@pytest.fixture(scope="module")
def reference(problem):
    return dense_model(problem)


def test_random_problem_exercises_every_case(problem, reference):
    P, _, feasible = reference
    lat = problem.lattice
    assert lat.n_states > 60 and (lat.kind == NodeKind.END).any()
    assert (P[..., -2][feasible.T] > 0).any() and (P[..., -1][feasible.T] > 0).any()
    assert not feasible.all() and feasible.sum(axis=1).min() >= 1
    # some state has samples whose s' is navigable at some levels only (several bands)
    assert np.any(np.diff(problem.mdp.state_rows) > 1)


def test_action_sets_respect_rates_and_navigability(problem, reference):
    _, _, feasible = reference
    assert np.array_equal(problem.mdp.feasible, feasible)
    lat = problem.lattice
    s = np.arange(lat.n_states)
    assert np.all(problem.mdp.feasible[s, lat.state_level])  # staying is always allowed


def test_action_set_edges_strict_for_ascent_inclusive_for_descent():
    """δ·rate exactly two strides: descending two levels is allowed, ascending two is not."""
    ds = make_dataset(shape=(4, 3, 3), spacing=(25.0, 1000.0, 1000.0))
    geometry = Geometry(CGrid.from_dataset(ds))
    lat = Lattice.build(geometry, [], 1000.0, 25.0, 2000.0)
    feasible = action_sets(lat, decision_period_s=1000.0, ascent_rate_m_s=0.05,
                           descent_rate_m_s=0.05)
    middle = np.flatnonzero(lat.state_level == 2)[0]
    assert list(np.flatnonzero(feasible[middle])) == [1, 2, 3, 4]


def test_energy_costs_follow_the_configuration():
    planner = PlannerConfig(decision_period_s=7200.0, energy_weight_per_kj=0.2)
    vehicle = VehicleConfig(hotel_power_w=0.5, ascent_energy_j_per_m=30.0)
    hotel, ascent = energy_costs(planner, vehicle)
    assert hotel == pytest.approx(0.5 * 7200 / 1000 * 0.2)
    assert ascent == pytest.approx(30.0 / 1000 * 0.2)


def test_exported_transitions_match_the_loop_reference_and_rows_sum_to_one(problem, reference):
    P_ref, R_ref, feasible = reference
    matrices, rewards = problem.mdp.action_matrices()
    n = problem.lattice.n_states
    for a, m in enumerate(matrices):
        dense = m.toarray()
        assert np.all(dense >= 0)
        assert np.allclose(dense.sum(axis=1), 1.0, atol=1e-12)           # every row sums to 1
        rows = feasible[:, a]
        assert np.allclose(dense[:n][rows], P_ref[a][rows], atol=1e-12)
        assert np.allclose(rewards[:n, a][rows], R_ref[rows, a], atol=1e-12)
        assert np.all(dense[:n][~rows, n] == 1.0)                        # infeasible: failure
        assert dense[n, n] == 1.0 and dense[n + 1, n + 1] == 1.0         # absorbing terminals
    # reference rows sum to one too
    assert np.allclose(P_ref.sum(axis=2)[feasible.T], 1.0, atol=1e-12)


def test_structured_backup_equals_dense_backup(problem, reference):
    P_ref, R_ref, feasible = reference
    rng = np.random.default_rng(0)
    value = rng.normal(0.0, 10.0, problem.lattice.n_states)
    q = problem.mdp.q_values(value)
    terminal_zero = np.concatenate([value, [0.0, 0.0]])       # lump rewards are in R_ref
    q_ref = R_ref + problem.planner.discount * np.einsum("asj,j->sa", P_ref, terminal_zero)
    assert np.allclose(q[feasible], q_ref[feasible], atol=1e-10)
    assert np.all(np.isneginf(q[~feasible]))


# ----------------------------------------------------------------------------- dwell transition
@pytest.fixture(scope="module")
def dwell_problem() -> Problem:
    return random_problem(3, transition="dwell")


@pytest.fixture(scope="module")
def dwell_model(dwell_problem):
    """(P, R, feasible, φ by offset) of the dwell transition built from the loop reference,
    with φ from a numerical integration of the depth law."""
    P, R, feasible = dense_model(dwell_problem)
    lat, vehicle = dwell_problem.lattice, dwell_problem.vehicle
    offsets = np.arange(-(lat.n_levels - 1), lat.n_levels)
    phi = np.array([0.0 if d == 0 else depth_law_progress(
        abs(d) * lat.stride_z_m, vehicle.ascent_rate_m_s if d < 0 else vehicle.descent_rate_m_s,
        vehicle.depth_time_constant_s, dwell_problem.planner.decision_period_s, steps=20_000)
        for d in offsets])
    return (*dwell_reference(dwell_problem, P, R, phi), feasible, phi)


def test_dwell_fractions_follow_the_depth_law(dwell_problem, dwell_model):
    """φ against the depth law integrated numerically, for every level offset of the random
    problem (rate-limited and exponential phases both), and for the built-in defaults: a
    vehicle one 25 m level from its target covers 11/12 of the way on average in 4 hours
    (τ = 20 minutes: 1 − τ/δ), one 500 m away 81.6 %."""
    *_, phi = dwell_model
    computed = dwell_fractions(dwell_problem.lattice, dwell_problem.planner, dwell_problem.vehicle)
    assert computed.shape == phi.shape and computed[phi.size // 2] == 0.0
    np.testing.assert_allclose(computed, phi, atol=1e-6)
    assert 0.0 < computed.min(where=computed > 0, initial=1.0) and computed.max() < 1.0
    vehicle = VehicleConfig()
    for distance, expected in ((25.0, 1 - 1200 / 14400), (500.0, None)):
        numeric = depth_law_progress(distance, 0.1, 1200.0, 14400.0, steps=20_000)
        lattice = type("L", (), {"n_levels": 2, "stride_z_m": distance})()
        value = dwell_fractions(lattice, PlannerConfig(transition="dwell"), vehicle)[2]
        assert value == pytest.approx(numeric, abs=1e-6)
        if expected is not None:
            assert value == pytest.approx(expected, abs=1e-6)
    assert dwell_fractions(dwell_problem.lattice, PlannerConfig(), vehicle).size == 0


def test_dwell_backup_and_export_equal_the_dense_mixture(dwell_problem, dwell_model):
    P, R, feasible, _ = dwell_model
    mdp = dwell_problem.mdp
    rng = np.random.default_rng(1)
    value = rng.normal(0.0, 10.0, dwell_problem.lattice.n_states)
    q = mdp.q_values(value)
    q_ref = R + dwell_problem.planner.discount * np.einsum(
        "asj,j->sa", P, np.concatenate([value, [0.0, 0.0]]))
    assert np.allclose(q[feasible], q_ref[feasible], atol=1e-10)
    matrices, rewards = mdp.action_matrices()
    n = dwell_problem.lattice.n_states
    for a, m in enumerate(matrices):
        rows = feasible[:, a]
        assert np.allclose(m.toarray()[:n][rows], P[a][rows], atol=1e-12)
        assert np.allclose(rewards[:n, a][rows], R[rows, a], atol=1e-12)
    # the mixture moves the values: the paper's model differs at some feasible pair
    paper = random_problem(3).mdp.q_values(value)
    assert np.abs(paper[feasible] - q[feasible]).max() > 1e-3


def test_dwell_policy_system_equals_the_dense_mixture(dwell_problem, dwell_model):
    P, R, feasible, _ = dwell_model
    mdp, lat = dwell_problem.mdp, dwell_problem.lattice
    rng = np.random.default_rng(2)
    action = np.array([rng.choice(np.flatnonzero(row)) for row in feasible])
    transitions, lump = mdp.policy_system(action)
    s = np.arange(lat.n_states)
    assert np.allclose(transitions.toarray(), P[action, s, :lat.n_states], atol=1e-12)
    expected_lump = (R[s, action] - mdp.policy_rewards(action)) / dwell_problem.planner.discount
    assert np.allclose(lump, expected_lump, atol=1e-12)


def test_dwell_needs_the_expectation():
    with pytest.raises(ValueError, match="transition = 'dwell' needs planner.risk_level = 1"):
        PlannerConfig(transition="dwell", risk_level=0.5)


def lower_tail_mean(values: list[float], alpha: float) -> float:
    """CVaR_α of equally likely ``values``: the mean of the lowest α of probability."""
    ordered = sorted(values)
    mass, taken, total = 1.0 / len(ordered), 0.0, 0.0
    for v in ordered:
        take = min(mass, alpha - taken)
        if take <= 1e-15:
            break
        total, taken = total + take * v, taken + take
    return total / taken


def test_the_lower_tail_mean_equals_a_sorted_reference():
    """The weighted quickselect against sorting, on draws with ties and unequal masses, short
    (sorted outright) and long (partitioned)."""
    from icenav.planning.mdp import _lower_tail_mean

    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 16, 17, 40, 333):
        for ties in (False, True):
            values = rng.normal(0.0, 10.0, n)
            if ties:
                values = np.round(values / 5.0) * 5.0
            masses = rng.uniform(0.1, 1.0, n)
            masses /= masses.sum()
            order = np.argsort(values, kind="stable")
            below = np.cumsum(masses[order]) - masses[order]
            for alpha in (1.0, 0.5, 0.1, 1e-9):
                take = np.clip(alpha - below, 0.0, masses[order])
                expected = (take * values[order]).sum() / take.sum()
                got = _lower_tail_mean(values.copy(), masses.copy(), n, alpha)
                assert got == pytest.approx(expected, rel=1e-12, abs=1e-12), (n, ties, alpha)


@pytest.mark.parametrize(("alpha", "weight", "n_samples"), [
    (1.0, 1.0, 5), (0.6, 1.0, 5), (0.2, 1.0, 5), (1e-6, 1.0, 5), (0.3, 1.0, 40), (0.2, 0.4, 5),
    (0.2, 0.0, 5)])
def test_risk_averse_backup_equals_a_loop_reference(alpha, weight, n_samples):
    """Q(s, a) = r + γ·((1 − λ)·mean + λ·CVaR_α) over the samples of each sample's
    vertex-weighted next value, by loops; α = 1 (or λ = 0) is the expectation, α below one
    sample's weight the worst sample."""
    problem = random_problem(3, risk_level=alpha, risk_weight=weight, n_samples=n_samples)
    outcomes, feasible = sample_outcomes(problem)
    lat, planner = problem.lattice, problem.planner
    value = np.random.default_rng(0).normal(0.0, 10.0, lat.n_states)
    worth = {"state": lambda i: value[i], "end": lambda i: lat.region_rewards[i],
             "fail": lambda i: failure_worth(planner, problem.vehicle)}
    q = problem.mdp.q_values(value)
    worst_case_differs = 0
    for s in range(lat.n_states):
        for a, samples in outcomes[s].items():
            next_values = [sum(w * worth[kind](i) for kind, i, w in vertices)
                           for vertices in samples]
            risk = (1.0 - weight) * np.mean(next_values) + weight * lower_tail_mean(
                next_values, alpha)
            expected = step_reward(problem, s, a) + planner.discount * risk
            assert q[s, a] == pytest.approx(expected, abs=1e-9), (s, a)
            worst_case_differs += min(next_values) < np.mean(next_values) - 1e-6
    assert worst_case_differs > 0  # the samples disagree somewhere: the test can tell α apart
    assert np.all(np.isneginf(q[~feasible]))
    assert problem.mdp.summary()["risk_level"] == alpha
    assert problem.mdp.summary()["risk_weight"] == weight


def test_a_risk_averse_plan_values_no_more_than_the_expectation():
    """CVaR_α ≤ the mean, so V*_α ≤ V*_1 everywhere, and decreasing in α; policy iteration,
    whose evaluation is linear, refuses a risk level."""
    from icenav.planning.solve import solve

    options = {"tolerance": 1e-9, "max_iterations": 100_000, "progress": False}
    values = [solve(random_problem(4, risk_level=alpha).mdp, method="modified-policy-iteration",
                    **options).value for alpha in (1.0, 0.5, 0.1)]
    assert np.all(values[1] <= values[0] + 1e-7) and np.all(values[2] <= values[1] + 1e-7)
    assert np.any(values[2] < values[0] - 1e-3)
    gauss_seidel = solve(random_problem(4, risk_level=0.5).mdp, method="gauss-seidel",
                         **options).value
    np.testing.assert_allclose(gauss_seidel, values[1], atol=1e-6)
    with pytest.raises(ValueError, match="policy-iteration .* expectation only"):
        solve(random_problem(4, risk_level=0.5).mdp, method="policy-iteration", **options)


def test_policy_system_matches_dense(problem, reference):
    P_ref, R_ref, feasible = reference
    rng = np.random.default_rng(1)
    n = problem.lattice.n_states
    action = np.array([rng.choice(np.flatnonzero(row)) for row in feasible])
    p, c = problem.mdp.policy_system(action)
    s = np.arange(n)
    assert np.allclose(p.toarray(), P_ref[action, s, :n], atol=1e-12)
    gamma = problem.planner.discount
    r = problem.mdp.rewards()[s, action]
    assert np.allclose(r + gamma * c, R_ref[s, action], atol=1e-12)
    bad = action.copy()
    state = int(np.flatnonzero((~feasible).any(axis=1))[0])
    bad[state] = int(np.flatnonzero(~feasible[state])[0])
    with pytest.raises(ValueError, match="infeasible"):
        problem.mdp.policy_system(bad)


def test_band_is_exactly_where_the_next_position_is_navigable(problem):
    """Each kernel row's band equals the levels at which geometry.navigable holds for the
    samples grouped in it (checked for every sample, every level)."""
    mdp, lat, stats = problem.mdp, problem.lattice, problem.statistics
    delta = problem.planner.decision_period_s
    xs, ys, _ = lat.state_positions()
    for s in range(lat.n_states):
        x1 = xs[s] + stats.u[s].astype(np.float64) * delta
        y1 = ys[s] + stats.v[s].astype(np.float64) * delta
        inside = (x1 >= lat.x[0]) & (x1 <= lat.x[-1]) & (y1 >= lat.y[0]) & (y1 <= lat.y[-1])
        nav = np.array([problem.geometry.navigable(x1, y1, np.full_like(x1, z)) & inside
                        for z in lat.z]).T
        bands = {(int(np.flatnonzero(r)[0]), int(np.flatnonzero(r)[-1])) for r in nav if r.any()}
        for r in nav[nav.any(axis=1)]:
            assert np.all(r[np.flatnonzero(r)[0]:np.flatnonzero(r)[-1] + 1])  # contiguous
        rows = range(mdp.state_rows[s], mdp.state_rows[s + 1])
        assert {(int(mdp.row_lo[r]), int(mdp.row_hi[r])) for r in rows} == bands
        mass = sum(mdp.kernel[r].sum() for r in rows)
        assert mass == pytest.approx(nav.any(axis=1).mean(), abs=1e-12)


def test_statistics_for_another_lattice_are_rejected(problem):
    other = random_problem(4)
    with pytest.raises(ValueError, match="not the .* states of this lattice"):
        GuidanceMDP.build(problem.lattice, problem.geometry, other.statistics, problem.planner,
                          problem.vehicle)


# ----------------------------------------------------------------------------- flow statistics
def test_sample_indices_are_evenly_spaced():
    assert list(sample_indices(8760, 0.2)[:4]) == [0, 5, 10, 15]
    assert sample_indices(8760, 0.2).size == 1752
    assert list(sample_indices(12, 0.2)) == [0, 6]
    assert list(sample_indices(3, 0.01)) == [0]
    assert list(sample_indices(5, 1.0)) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="sample_fraction"):
        sample_indices(5, 0.0)


def _linear_flow_dataset(chunked: bool):
    """u, v linear in x, y, z and t (the flow interpolator is exact for them)."""
    times = 3600.0 * np.arange(10)
    ds = make_dataset(shape=(5, 6, 8), spacing=(20.0, 1000.0, 1000.0), times=times,
                      u=lambda x, y, z, t: 0.1 + 1e-5 * x - 2e-4 * z + 1e-6 * t,
                      v=lambda x, y, z, t: -0.05 + 2e-6 * y + 3e-6 * t + 0 * x,
                      mask_closed_faces=False)
    if chunked:
        for name in ("U", "V", "W"):
            ds[name] = ds[name].copy(data=da.from_array(ds[name].values, chunks=(1, -1, -1, -1)))
    return ds


@pytest.mark.parametrize("chunked", [False, True])
def test_flow_statistics_sample_the_record_at_the_states(chunked):
    ds = _linear_flow_dataset(chunked)
    cavity = Cavity(ds)
    lat = Lattice.build(cavity.geometry, [], 900.0, 15.0, 2000.0)
    stats = FlowStatistics.compute(lat, cavity.flow, 0.3, progress=False)
    assert list(stats.snapshot_index) == [0, 3, 6]
    assert stats.u.dtype == np.float32 and stats.u.shape == (lat.n_states, 3)
    x, y, z = lat.state_positions()
    t = ds["time"].values[stats.snapshot_index]
    # states between the outer faces and level centres (the interpolator closes the outer faces
    # and holds the end levels' values above / below them)
    g = cavity.grid
    interior = ((x >= g.xg[1]) & (x <= g.xg[-1]) & (y >= g.yg[1]) & (y <= g.yg[-1])
                & (z <= g.zc[0]) & (z >= g.zc[-1]))
    assert interior.sum() > 50
    u_exact = 0.1 + 1e-5 * x[:, None] - 2e-4 * z[:, None] + 1e-6 * t[None, :]
    v_exact = -0.05 + 2e-6 * y[:, None] + 3e-6 * t[None, :]
    assert np.allclose(stats.u[interior], u_exact[interior], atol=1e-6)
    assert np.allclose(stats.v[interior], v_exact[interior], atol=1e-6)
    if chunked:
        info = cavity.flow.cache_info()
        assert not info.whole_record and info.loads == 3   # read snapshot by snapshot
    stats.check_matches(lat)


# ----------------------------------------------------------------------------- pooled samples
def test_pooled_samples_take_the_neighbours_on_the_level(problem):
    lattice, stats = problem.lattice, problem.statistics
    assert stats.pooled(lattice, 0) is stats
    pooled = stats.pooled(lattice, 1)
    m = stats.n_samples
    assert pooled.u.shape == (lattice.n_states, 9 * m)
    nx = lattice.x.size
    checked_inner = checked_edge = 0
    for s in range(lattice.n_states):
        j, i = divmod(int(lattice.state_column[s]), nx)
        k = int(lattice.state_level[s])
        for block, (dj, di) in enumerate((a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)):
            jj, ii = j + dj, i + di
            inside = 0 <= jj < lattice.y.size and 0 <= ii < nx
            other = int(lattice.state_index[k, jj, ii]) if inside else -1
            expected = stats.u[other if other >= 0 else s]
            np.testing.assert_array_equal(pooled.u[s, block * m:(block + 1) * m], expected)
            checked_inner += other >= 0 and other != s
            checked_edge += other < 0
    assert checked_inner > 0 and checked_edge > 0  # both cases exercised
    np.testing.assert_array_equal(pooled.snapshot_index, np.tile(stats.snapshot_index, 9))


def test_spread_samples_keep_the_mean_and_scale_the_spread(problem):
    stats = problem.statistics
    assert stats.spread(1.0) is stats
    weights = np.arange(1.0, stats.n_samples + 1.0)
    weighted = FlowStatistics(u=stats.u, v=stats.v, snapshot_index=stats.snapshot_index,
                              snapshot_time=stats.snapshot_time, state_x=stats.state_x,
                              state_y=stats.state_y, state_z=stats.state_z,
                              sample_fraction=stats.sample_fraction, sample_weight=weights)
    p = weights / weights.sum()
    for factor in (0.0, 2.5):
        spread = weighted.spread(factor)
        for name in ("u", "v"):
            before = getattr(weighted, name).astype(np.float64)
            after = getattr(spread, name).astype(np.float64)
            mean = before @ p
            np.testing.assert_allclose(after @ p, mean, atol=1e-6)
            np.testing.assert_allclose(after - mean[:, None], factor * (before - mean[:, None]),
                                       atol=1e-6)
        np.testing.assert_array_equal(spread.sample_weight, weighted.sample_weight)
    mean_only = stats.spread(0.0)
    np.testing.assert_allclose(mean_only.u, stats.u.mean(axis=1, keepdims=True).repeat(
        stats.n_samples, axis=1), atol=1e-6)


def test_pooling_a_uniform_flow_changes_nothing():
    from support import channel_cavity

    from icenav.planning.solve import plan

    planner = PlannerConfig(stride_xy_m=1000.0, stride_z_m=25.0, tolerance=1e-10,
                            discount=0.95)
    cavity = channel_cavity(1000.0, planner.decision_period_s)
    end = [Region("east_end", 50.0, box=(9400.0, 1e9, -1e9, 1e9))]
    lattice = Lattice.for_planner(cavity.geometry, end, planner, VehicleConfig())
    plain = plan(cavity, lattice, planner, VehicleConfig(), progress=False)
    robust = plan(cavity, lattice, planner.model_copy(update={"pool_radius_strides": 1}),
                  VehicleConfig(), flow_statistics=plain.flow_statistics, progress=False)
    x, _, _ = lattice.state_positions()
    uniform = x > 2000.0  # away from the closed west face, where the flow slows
    np.testing.assert_allclose(robust.store.value[uniform], plain.store.value[uniform],
                               atol=1e-8)
    assert robust.report["mdp"]["samples_per_state"] == 9 * plain.report["mdp"][
        "samples_per_state"]
    # a steady flow has no spread to scale: the same values at any spread factor
    spread = plan(cavity, lattice, planner.model_copy(update={"flow_spread_factor": 3.0}),
                  VehicleConfig(), flow_statistics=plain.flow_statistics, progress=False)
    np.testing.assert_allclose(spread.store.value, plain.store.value, atol=1e-8)
