"""The stage cache: each stage is keyed and checked by exactly what it depends on, so a change
that only the policy depends on (discount, rewards, vehicle rates) reuses the flow statistics
and solves again, and a change of the lattice samples again (regression: the flow statistics
were once checked with the policy's key, so every discount change sampled them again)."""

from __future__ import annotations

import dataclasses

import pytest
from support import TINY_DOCUMENT, channel_cavity

from icenav.app import run
from icenav.config import EndRegionConfig, PlannerConfig, VehicleConfig
from icenav.experiment import StageCache
from icenav.mission import validate
from icenav.ocean.regions import Region
from icenav.planning import FlowStatistics, Lattice

BASE = PlannerConfig(stride_xy_m=1000.0, tolerance=1e-6)
END = [Region("east_end", 50.0, box=(9400.0, 1e9, -1e9, 1e9))]


def stages(cache: StageCache, planner: PlannerConfig, vehicle: VehicleConfig | None = None):
    vehicle = vehicle or VehicleConfig()
    cavity = channel_cavity(1000.0, BASE.decision_period_s)
    lattice = Lattice.for_planner(cavity.geometry, END, planner, vehicle)
    return cache.plan(cavity, lattice, END, planner, vehicle, progress=False)


@pytest.mark.parametrize(("change", "vehicle"), [
    ({"discount": 0.99}, None),
    ({"failure_penalty": -500.0}, None),
    ({"energy_weight_per_kj": 0.5}, None),
    ({}, VehicleConfig(ascent_energy_j_per_m=2000.0)),
])
def test_a_policy_only_change_reuses_the_flow_statistics(tmp_path, change, vehicle):
    cache = StageCache(tmp_path)
    first = stages(cache, BASE)
    assert not first.statistics_from_cache and not first.policy_from_cache
    again = stages(cache, BASE)
    assert again.statistics_from_cache and again.policy_from_cache
    assert again.store.array_hash == first.store.array_hash
    changed = stages(cache, BASE.model_copy(update=change), vehicle)
    assert changed.statistics_from_cache and not changed.policy_from_cache
    assert changed.store.array_hash != first.store.array_hash
    assert len(list(tmp_path.glob("flowstats-*.nc"))) == 1
    assert len(list(tmp_path.glob("policy-*.nc"))) == 2


@pytest.mark.parametrize("change", [{"stride_z_m": 12.5}, {"sample_fraction": 0.5},
                                    {"sea_margin_km": 1.0}])
def test_a_change_of_the_statistics_inputs_samples_again(tmp_path, change):
    cache = StageCache(tmp_path)
    stages(cache, BASE)
    changed = stages(cache, BASE.model_copy(update=change))
    assert not changed.statistics_from_cache and not changed.policy_from_cache
    assert len(list(tmp_path.glob("flowstats-*.nc"))) == 2


def test_a_reward_change_reuses_the_flow_statistics(tmp_path):
    cache = StageCache(tmp_path)
    cavity = channel_cavity(1000.0, BASE.decision_period_s)
    hashes = []
    for k, reward in enumerate((50.0, 80.0)):
        regions = [Region("east_end", reward, box=(9400.0, 1e9, -1e9, 1e9))]
        lattice = Lattice.for_planner(cavity.geometry, regions, BASE, VehicleConfig())
        planned = cache.plan(cavity, lattice, regions, BASE, VehicleConfig(), progress=False)
        assert planned.statistics_from_cache == (k > 0) and not planned.policy_from_cache
        hashes.append(planned.store.array_hash)
    assert hashes[0] != hashes[1]


def test_statistics_from_other_inputs_are_not_trusted(tmp_path):
    cache = StageCache(tmp_path)
    first = stages(cache, BASE)
    path = next(tmp_path.glob("flowstats-*.nc"))
    dataclasses.replace(FlowStatistics.load(path), input_hash="someone-else").save(path)
    for policy in tmp_path.glob("policy-*.nc"):
        policy.unlink()
    again = stages(cache, BASE)
    assert not again.statistics_from_cache
    assert FlowStatistics.load(path).input_hash == first.flow_statistics.input_hash
    assert again.store.array_hash == first.store.array_hash


@pytest.mark.slow
def test_a_run_with_another_discount_samples_no_flow_statistics(tmp_path):
    mission = validate(TINY_DOCUMENT)
    first = run(mission, tmp_path, progress=False)
    assert first.results["parameters"]["stages_from_cache"] == {"flow_statistics": False,
                                                               "policy": False}
    other = mission.model_copy(update={"planner": mission.planner.model_copy(
        update={"discount": 0.99})})
    second = run(other, tmp_path, progress=False)
    assert second.results["parameters"]["stages_from_cache"] == {"flow_statistics": True,
                                                                "policy": False}
    regions = (EndRegionConfig(name="grounding_zone", reward=250.0),)
    third = run(mission.model_copy(update={"end_regions": regions}), tmp_path, progress=False)
    assert third.results["parameters"]["stages_from_cache"] == {"flow_statistics": True,
                                                               "policy": False}
