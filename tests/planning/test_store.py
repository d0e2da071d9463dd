"""The policy store and the flow-statistics cache: NetCDF round trips and lookups."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from support import random_problem

from icenav.planning.flowstats import FlowStatistics
from icenav.planning.lattice import NodeKind
from icenav.planning.solve import solve
from icenav.planning.store import PolicyStore


@pytest.fixture(scope="module")
def problem():
    return random_problem(5)


@pytest.fixture(scope="module")
def store(problem):
    sol = solve(problem.mdp, tolerance=1e-9, max_iterations=5000)
    return PolicyStore(lattice=problem.lattice, value=sol.value, q=sol.q, action=sol.action,
                       failure_penalty=problem.planner.failure_penalty,
                       discount=problem.planner.discount,
                       parameters={"planner": problem.planner.model_dump(),
                                   "vehicle": problem.vehicle.model_dump()},
                       solver=sol.describe(), residuals=sol.residuals, input_hash="data:abc123")


def test_round_trip_keeps_everything(store, tmp_path):
    path = store.save(tmp_path / "policy.nc")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.nc"]   # no temporary left
    back = PolicyStore.load(path)
    for name in ("value", "q", "action", "residuals"):
        assert np.array_equal(getattr(back, name), getattr(store, name)), name
    for name in ("x", "y", "z", "kind", "region", "state_column", "state_level"):
        assert np.array_equal(getattr(back.lattice, name), getattr(store.lattice, name)), name
    assert back.lattice.region_names == store.lattice.region_names
    assert back.parameters == store.parameters and back.solver == store.solver
    assert back.input_hash == "data:abc123" and back.array_hash == store.array_hash
    assert back.failure_penalty == store.failure_penalty and back.discount == store.discount


def test_damaged_file_is_refused(store, tmp_path):
    path = store.save(tmp_path / "policy.nc")
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    ds["value"].values[0] += 1.0
    ds.to_netcdf(tmp_path / "edited.nc")
    with pytest.raises(ValueError, match="do not match the stored hash"):
        PolicyStore.load(tmp_path / "edited.nc")
    xr.Dataset(attrs={"format": "other"}).to_netcdf(tmp_path / "other.nc")
    with pytest.raises(ValueError, match="not an icenav policy file"):
        PolicyStore.load(tmp_path / "other.nc")


def test_action_lookup_is_the_nearest_state(store):
    lat = store.lattice
    x, y, z = lat.state_positions()
    assert np.array_equal(store.action_at(x, y, z), store.action)
    assert np.array_equal(store.target_depth(x, y, z), lat.z[store.action])
    rng = np.random.default_rng(7)
    px = rng.uniform(lat.x[0] - 500, lat.x[-1] + 500, 300)
    py = rng.uniform(lat.y[0] - 500, lat.y[-1] + 500, 300)
    pz = rng.uniform(lat.z[-1] - 20, lat.z[0] + 20, 300)
    d2 = (px[:, None] - x) ** 2 + (py[:, None] - y) ** 2 + (pz[:, None] - z) ** 2
    nearest = np.argmin(d2, axis=1)
    index, distance = store.nearest_state(px, py, pz)
    assert np.array_equal(index, nearest)
    assert np.allclose(distance, np.sqrt(d2.min(axis=1)))
    assert np.array_equal(store.action_at(px, py, pz), store.action[nearest])
    # points on nodes that are not states take the nearest state's action
    k, j, i = np.nonzero(lat.kind != NodeKind.STATE)
    assert np.array_equal(store.action_at(lat.x[i], lat.y[j], lat.z[k]),
                          store.action[store.nearest_state(lat.x[i], lat.y[j], lat.z[k])[0]])


def test_q_lookup_for_qmdp(store):
    lat = store.lattice
    x, y, z = lat.state_positions()
    q, feasible = store.q_at(x + 10.0, y - 10.0, z)
    assert q.shape == (lat.n_states, lat.n_levels)
    assert np.array_equal(q, store.q) and np.array_equal(feasible, np.isfinite(store.q))
    assert np.array_equal(store.levels, lat.z)
    assert np.all(q[np.arange(lat.n_states), store.action] == store.value)


def test_value_lookup_on_nodes_cells_and_outside(store):
    lat = store.lattice
    x, y, z = lat.state_positions()
    assert np.allclose(store.value_at(x, y, z), store.value, rtol=0, atol=1e-12)
    k, j, i = np.nonzero(lat.kind == NodeKind.END)
    assert np.all(store.value_at(lat.x[i], lat.y[j], lat.z[k])
                  == lat.region_rewards[lat.region[k, j, i]])
    k, j, i = np.nonzero(lat.kind == NodeKind.OUTSIDE)
    assert np.all(store.value_at(lat.x[i], lat.y[j], lat.z[k]) == store.failure_penalty)
    outside = store.value_at([lat.x[0] - 1.0, lat.x[1]], [lat.y[1], lat.y[1]],
                             [lat.z[1], lat.z[0] + 1.0])
    assert np.all(outside == store.failure_penalty)


def _node_value(store, i, j, k):
    lat = store.lattice
    kind = lat.kind[k, j, i]
    if kind == NodeKind.STATE:
        return store.value[lat.state_index[k, j, i]]
    if kind == NodeKind.END:
        return lat.region_rewards[lat.region[k, j, i]]
    return store.failure_penalty


def test_value_lookup_inverse_distance_by_hand(store):
    lat = store.lattice
    s, sz = lat.stride_xy, lat.stride_z_m
    px, py = lat.x[2] + 0.3 * s, lat.y[1] + 0.6 * s
    # on a level: the 4 vertices of the horizontal cell on that level
    vertices = [(2, 1), (3, 1), (2, 2), (3, 2)]
    d = np.array([np.hypot(px - lat.x[i], py - lat.y[j]) for i, j in vertices])
    values = np.array([_node_value(store, i, j, 2) for i, j in vertices])
    expected = np.sum(values / d) / np.sum(1 / d)
    assert store.value_at(px, py, lat.z[2])[0] == pytest.approx(expected, rel=1e-12)
    # between levels 2 and 3: the 8 vertices of the 3-D cell
    pz = lat.z[2] - 0.25 * sz
    d8, v8 = [], []
    for k in (2, 3):
        for i, j in vertices:
            d8.append(np.sqrt((px - lat.x[i]) ** 2 + (py - lat.y[j]) ** 2 + (pz - lat.z[k]) ** 2))
            v8.append(_node_value(store, i, j, k))
    d8, v8 = np.array(d8), np.array(v8)
    assert store.value_at(px, py, pz)[0] == pytest.approx(np.sum(v8 / d8) / np.sum(1 / d8),
                                                          rel=1e-12)


def test_interpolated_action_on_nodes_and_by_hand(store):
    """On a state the interpolated lookup is that state's a*; inside a cell, the best of the
    inverse-distance mean of Q* over the cell's state vertices (infeasible: the failure
    penalty), among the actions feasible at the nearest state, worked out by loops here."""
    lat = store.lattice
    x, y, z = lat.state_positions()
    assert np.array_equal(store.interpolated_action(x, y, z), store.action)
    rng = np.random.default_rng(3)
    n = 200
    px = rng.uniform(lat.x[0], lat.x[-1], n)
    py = rng.uniform(lat.y[0], lat.y[-1], n)
    pz = np.where(rng.random(n) < 0.5, rng.choice(lat.z, n), rng.uniform(lat.z[-1], lat.z[0], n))
    got = store.interpolated_action(px, py, pz)
    nearest = store.nearest_state(px, py, pz)[0]
    differs = 0
    for p in range(n):
        i = min(int((px[p] - lat.x[0]) // lat.stride_xy), lat.x.size - 2)
        j = min(int((py[p] - lat.y[0]) // lat.stride_xy), lat.y.size - 2)
        position = (lat.z[0] - pz[p]) / lat.stride_z_m
        on_level = abs(position - round(position)) < 1e-9
        ks = [round(position)] if on_level else [int(position), int(position) + 1]
        score, total = np.zeros(lat.n_levels), 0.0
        for k in ks:
            for di, dj in ((0, 0), (1, 0), (0, 1), (1, 1)):
                state = lat.state_index[k, j + dj, i + di]
                if state < 0:
                    continue
                d = np.sqrt((px[p] - lat.x[i + di]) ** 2 + (py[p] - lat.y[j + dj]) ** 2
                            + (pz[p] - lat.z[k]) ** 2)
                q = np.where(np.isfinite(store.q[state]), store.q[state],
                             store.failure_penalty)
                score += q / d
                total += 1 / d
        if total == 0:
            assert got[p] == store.action[nearest[p]]
            continue
        score = np.where(store.feasible[nearest[p]], score, -np.inf)
        assert got[p] == np.argmax(score), p
        differs += got[p] != store.action[nearest[p]]
    assert differs > 0  # the lookup is not the nearest state's in general


def test_invalid_solution_is_refused(store):
    bad = store.action.copy()
    state = int(np.flatnonzero(~store.feasible.all(axis=1))[0])
    bad[state] = int(np.flatnonzero(~store.feasible[state])[0])
    with pytest.raises(ValueError, match="feasible level index"):
        PolicyStore(lattice=store.lattice, value=store.value, q=store.q, action=bad,
                    failure_penalty=store.failure_penalty, discount=store.discount,
                    parameters={}, solver={}, residuals=store.residuals)


def test_flow_statistics_round_trip_and_lattice_check(problem, tmp_path):
    stats = problem.statistics
    path = stats.save(tmp_path / "flowstats.nc")
    back = FlowStatistics.load(path)
    assert np.array_equal(back.u, stats.u) and np.array_equal(back.v, stats.v)
    assert back.u.dtype == np.float32
    assert np.array_equal(back.snapshot_index, stats.snapshot_index)
    assert back.positions_digest == stats.positions_digest
    back.check_matches(problem.lattice)
    other = random_problem(6)
    with pytest.raises(ValueError, match="recompute them"):
        back.check_matches(other.lattice)


def test_the_worst_case_of_plans_takes_each_actions_worst_q(store):
    from dataclasses import replace

    from icenav.planning.solve import worst_case

    same = worst_case([store, store], input_hash="worst")
    for name in ("q", "value", "action"):  # the worst case of one plan twice is the plan
        assert np.array_equal(getattr(same, name), getattr(store, name)), name
    rng = np.random.default_rng(3)
    harsher = np.where(store.feasible, store.q - rng.uniform(0.0, 5.0, store.q.shape), -np.inf)
    other = replace(store, q=harsher, action=np.argmax(harsher, axis=1),
                    value=harsher.max(axis=1))
    robust = worst_case([store, other])
    expected = np.minimum(store.q, harsher)
    np.testing.assert_array_equal(robust.q, expected)
    states = np.arange(store.lattice.n_states)
    np.testing.assert_allclose(robust.value, expected.max(axis=1), rtol=1e-9)
    np.testing.assert_array_equal(robust.value, expected[states, robust.action])
    assert robust.solver["method"] == "worst case of 2 plans"
    assert np.array_equal(robust.feasible, store.feasible)
    with pytest.raises(ValueError, match="at least two plans"):
        worst_case([store])
    with pytest.raises(ValueError, match="one lattice and discount"):
        worst_case([store, replace(store, discount=0.5)])
