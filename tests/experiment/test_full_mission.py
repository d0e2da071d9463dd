"""The whole mission (``icenav full-mission``): the open-water recovery region, ingress, dwell
and egress per policy, the battery budget, and the record it needs."""

from __future__ import annotations

import numpy as np
import pytest
from support import TINY_DOCUMENT, assert_user_error, icenav, write_tiny_mission

from icenav.app import full_mission
from icenav.config import Mission
from icenav.mission import resolve
from icenav.mission.resolved import FORECAST_START
from icenav.ocean.regions import open_water

pytestmark = pytest.mark.slow


POLICIES = ["uncontrolled", "depth_fraction", "mdp"]


def built_in(**legs) -> Mission:
    """The built-in scenario, 40 vehicles per policy, a month landed."""
    return Mission.model_validate({
        "experiment": {"rollouts": 40, "policies": POLICIES},
        "full_mission": {"dwell_days": 30.0, **legs}})


def test_open_water_is_the_navigable_water_outside_the_ice():
    geometry = resolve(Mission.model_validate(TINY_DOCUMENT)).cavity.geometry
    region = open_water(geometry, 50.0)
    g = geometry.grid
    yy, xx = np.meshgrid(g.yc, g.xc, indexing="ij")
    for z in (-50.0, -300.0, -900.0):
        inside = region.contains(geometry, xx, yy, np.full_like(xx, z))
        expected = geometry.navigable(xx, yy, np.full_like(xx, z)) & ~geometry.ice
        assert np.array_equal(inside, expected)
    assert region.reward == 50.0 and "not under the ice" in region.description


def test_each_policy_flies_ingress_dwell_and_egress(tmp_path):
    result = full_mission(built_in(), tmp_path / "open", progress=False)
    rows = result.results["policies"]
    assert list(rows) == POLICIES
    for row in rows.values():
        n = row["n"]
        reached = round(row["ingress_reached"]["fraction"] * n)
        completed = round(row["mission_completed"]["fraction"] * n)
        assert completed <= reached
        assert row["ran_out_ingress_or_dwell"]["fraction"] == 0.0  # no battery limit
        if reached:
            of_landed = row["egress_surfaced_of_landed"]["fraction"]
            assert completed == round(of_landed * reached)
        assert row["energy_kj"]["dwell"] == pytest.approx(0.02 * 30 * 86400 / 1000)
    # the MDP lands nearly all its vehicles and brings most of them back out
    assert rows["mdp"]["ingress_reached"]["fraction"] >= 0.9
    assert rows["mdp"]["mission_completed"]["fraction"] >= 0.8
    for name in ("full_mission.json", "full_mission.csv", "trajectories_ingress.png",
                 "trajectories_egress.png"):
        assert (tmp_path / "open" / name).stat().st_size > 0
    assert result.results["recovery"]["name"] == "open_water"
    # a battery that lasts the ingress but not the dwell: every vehicle that lands runs out
    most = max(row["energy_kj"]["ingress"] for row in rows.values())
    starved = full_mission(built_in(battery_kj=3 * most, landed_power_w=1.0), tmp_path / "b",
                           progress=False).results["policies"]
    for name, row in starved.items():
        assert row["mission_completed"]["fraction"] == 0.0
        assert row["ran_out_ingress_or_dwell"]["fraction"] == pytest.approx(
            rows[name]["ingress_reached"]["fraction"])


def test_the_forecast_start_is_chosen_before_the_ingress(tmp_path):
    document = {**TINY_DOCUMENT, "start": {"automatic": "forecast"},
                "full_mission": {"dwell_days": 1.0, "egress_horizon_days": 1.0}}
    result = full_mission(Mission.model_validate(document), tmp_path, progress=False)
    assert result.results["start"]["how"].startswith(FORECAST_START)
    assert set(result.results["policies"]) == set(TINY_DOCUMENT["experiment"]["policies"])


def test_a_record_that_does_not_loop_is_refused(tmp_path):
    write_tiny_mission(tmp_path)
    result = icenav("full-mission", "--config", "tiny.toml", "--set", "data.cyclic=false",
                    "--set", "experiment.horizon_days=0.5", "--out", str(tmp_path / "out"),
                    "--quiet", cwd=tmp_path)
    assert_user_error(result, "does not loop", "data.cyclic")
