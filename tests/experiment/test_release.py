"""Release planning (``icenav release``): the candidates over open water, their ranking by the
forecast, the flights that confirm it, the outcomes by release time, and the mission
problems it reports."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from scipy.stats import spearmanr
from support import TINY_DOCUMENT, assert_user_error, icenav, write_tiny_mission

from icenav.app import release, run
from icenav.config import Mission
from icenav.experiment.release import CONFIRMED, RELEASE_TIME_BINS, SWEEP_VEHICLES
from icenav.mission import resolve
from icenav.mission.resolved import FORECAST_START
from icenav.planning import plan
from icenav.planning.reach import (
    ReachForecast,
    flow_model_operator,
    forecast_reach,
    rank_candidates,
    release_candidates,
)
from icenav.simulation import decision_count

pytestmark = pytest.mark.slow


def tiny(start: dict | None = None, **experiment) -> Mission:
    document = {**TINY_DOCUMENT, "experiment": {**TINY_DOCUMENT["experiment"], **experiment},
                "start": start or {}}
    return Mission.model_validate(document)


@pytest.fixture(scope="module")
def released(tmp_path_factory):
    mission = tiny(rollouts=60, horizon_days=2.0)
    out = tmp_path_factory.mktemp("release")
    return mission, release(mission, out, progress=False)


def test_candidates_are_the_states_over_open_water():
    resolved = resolve(tiny())
    lattice, geometry = resolved.lattice, resolved.cavity.geometry
    candidates = release_candidates(lattice, geometry)
    x, y, _ = lattice.state_positions()
    j, i = geometry.column_of(x, y)
    open_water = geometry.wet[j, i] & ~geometry.ice[j, i]
    assert candidates.size and np.array_equal(candidates, np.flatnonzero(open_water))
    assert open_water.sum() < lattice.n_states  # the rest lie under the ice


def test_candidates_rank_by_reach_then_by_mean_arrival():
    reach = np.array([[0.2], [0.9], [0.9], [0.0], [0.9]])
    forecast = ReachForecast(
        reach=reach, lost=1 - reach[:, 0], mean_arrival_decisions=np.array(
            [3.0, 7.0, 5.0, np.nan, np.nan]), tracked_states=np.array([], dtype=np.int64),
        arrival_cdf=np.zeros((11, 0)), decisions=10, decision_period_s=3600.0,
        region_names=("gz",), method="by hand")
    assert rank_candidates(forecast, np.arange(5)).tolist() == [2, 1, 4, 0, 3]
    assert rank_candidates(forecast, np.array([0, 3, 4])).tolist() == [4, 0, 3]


def test_release_ranks_every_candidate_and_confirms_the_best_by_flights(released, tmp_path):
    mission, result = released
    out = result.out_dir
    for name in ("release.csv", "release.json", "release_map.png", "release_times.png",
                 "release_sweep.csv", "release_sweep.png"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "release.json").read_text()) == result.results
    # the CSV is the forecast of every candidate, best first
    resolved = resolve(mission)
    planner = mission.planner
    planned = plan(resolved.cavity, resolved.lattice, planner, mission.vehicle, progress=False)
    forecast = forecast_reach(flow_model_operator(
        planned.store, planned.flow_statistics.as_planned(planned.store.lattice, planner),
        resolved.cavity.geometry, resolved.regions,
        decision_period_s=planner.decision_period_s,
        sea_margin_m=planner.sea_margin_km * 1000.0,
        refinement=mission.experiment.forecast_refinement),
        decision_count(mission.experiment, planner))
    with open(out / "release.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    candidates = release_candidates(planned.store.lattice, resolved.cavity.geometry)
    assert len(rows) == candidates.size == result.results["candidates"]["count"]
    reached = np.array([float(r["reached"]) for r in rows])
    assert np.all(np.diff(reached) <= 0)
    np.testing.assert_allclose(np.sort(reached), np.sort(forecast.reach_any[candidates]),
                               atol=1e-6)
    points = result.results["points"]
    labels = [p["label"] for p in points]
    assert labels[:CONFIRMED] == [f"candidate {k}" for k in range(1, CONFIRMED + 1)]
    assert labels[CONFIRMED:] in (["start"], ["sweep best", "start"])
    # the sweep's best flown column is flown in full unless it is already
    assert result.results["sweep"]["best_flown"]["state"] in {p["state"] for p in points}
    for p in points[:-1]:
        assert p["forecast"]["reached"] == pytest.approx(forecast.reach_any[p["state"]])
    assert reached[0] == pytest.approx(points[0]["forecast"]["reached"], abs=1e-6)
    # the recommendation is the flown point that delivered the most vehicles
    flown = {p["label"]: p["monte_carlo"]["reached_fraction"] for p in points}
    assert flown[result.results["recommended"]] == max(flown.values())
    # every flight has all its vehicles in the release-time bins
    rows = result.results["by_release_time"]
    assert len(rows) == RELEASE_TIME_BINS
    for p in points:
        assert sum(r[p["label"]]["n"] for r in rows) == p["monte_carlo"]["n"] == 60
    assert result.results["recommended"] in result.text and "start" in result.text
    # a rerun into the same folder gives the same plan
    again = release(mission, out, progress=False)
    assert again.results["points"] == points


def test_the_sweep_flies_the_best_depth_of_every_candidate_column(released):
    """Every candidate column appears once, at its depth of best forecast, with
    ``SWEEP_VEHICLES`` flights shared out over the release-time bins; the CSV is the JSON, and
    the rank correlation and the best column are those of the rows."""
    mission, result = released
    sweep = result.results["sweep"]
    resolved = resolve(mission)
    lattice = resolved.lattice
    candidates = release_candidates(lattice, resolved.cavity.geometry)
    rows = sweep["rows"]
    assert sweep["vehicles_per_column"] == SWEEP_VEHICLES
    assert sweep["columns"] == len(rows) == np.unique(lattice.state_column[candidates]).size
    states = np.array([r["state"] for r in rows])
    assert np.unique(lattice.state_column[states]).size == len(rows)
    with open(result.out_dir / "release.csv", newline="") as f:
        best_in_column: dict[tuple[str, str], float] = {}
        for c in csv.DictReader(f):
            key = (c["x"], c["y"])
            best_in_column[key] = max(best_in_column.get(key, 0.0), float(c["reached"]))
    by_state = {int(p["state"]): p for p in result.results["points"][:-1]}
    for row in rows:
        key = tuple(f"{v:.6g}" for v in row["native"][:2])
        assert row["forecast_reached"] == pytest.approx(best_in_column[key], abs=1e-6)
        flown = np.array([np.nan if v is None else v for v in row["flown_by_bin"]])
        assert len(flown) == RELEASE_TIME_BINS and np.all((flown >= 0) | np.isnan(flown))
        assert np.nanmin(flown) <= row["flown_reached"] <= np.nanmax(flown)
        if row["state"] in by_state:  # a confirmed candidate: the same forecast
            assert row["forecast_reached"] == pytest.approx(
                by_state[row["state"]]["forecast"]["reached"])
    forecasts = [r["forecast_reached"] for r in rows]
    assert forecasts == sorted(forecasts, reverse=True)  # best column first
    flown = np.array([r["flown_reached"] for r in rows])
    assert sweep["best_flown"] == rows[int(np.argmax(flown))]
    rho = sweep["spearman_forecast_flown"]
    assert rho is None or rho == pytest.approx(spearmanr(forecasts, flown).statistic)
    with open(result.out_dir / "release_sweep.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [float(t["flown_reached"]) for t in table] == pytest.approx(flown, abs=1e-4)
    assert "Release sweep:" in result.text


def test_release_flies_the_chosen_policy(tmp_path):
    """With ``experiment.release_policy = "qmdp"`` every flight is QMDP's (with the mission's
    sensing): the start's flight is the QMDP row of a run from the same start and seed."""
    mission = tiny(rollouts=40, horizon_days=2.0, release_policy="qmdp")
    result = release(mission, tmp_path / "release", progress=False)
    assert result.results["flown_policy"] == "qmdp" == result.results["sweep"]["policy"]
    assert "QMDP vehicles in the truth" in result.text
    flown = run(tiny(rollouts=40, horizon_days=2.0, policies=["qmdp"]), tmp_path / "run",
                progress=False).results["policies"]["qmdp"]
    start = result.results["points"][-1]["monte_carlo"]
    assert start["policy"] == "qmdp"
    assert start["counts"] == flown["counts"] and start["reached_fraction"] == pytest.approx(
        flown["reached_fraction"])


def test_no_open_water_is_a_mission_problem(tmp_path):
    write_tiny_mission(tmp_path)
    result = icenav("release", "--config", "tiny.toml", "--set", "planner.sea_margin_km=0",
                    "--out", str(tmp_path / "out"), "--quiet", cwd=tmp_path)
    assert_user_error(result, "no lattice state lies over open water", "sea_margin_km")


def test_the_forecast_start_is_the_best_candidate_and_release_flies_it(released, tmp_path):
    mission, result = released
    automatic = tiny({"automatic": "forecast"}, rollouts=60, horizon_days=2.0)
    assert resolve(automatic).start is None  # chosen once the plan is made
    finished = run(automatic, tmp_path / "run", progress=False)
    start = finished.results["parameters"]["start"]
    best = result.results["points"][0]  # candidate 1: the best forecast
    assert start["local_m"] == pytest.approx(best["local_m"])
    assert start["how"].startswith(FORECAST_START)
    outlook = finished.results["parameters"]["start_outlook"]
    assert outlook["start_state"] == best["state"]
    assert outlook["mdp_forecast"]["reached"] == pytest.approx(best["forecast"]["reached"])
    assert f"{100 * best['forecast']['reached']:.1f} %" in finished.table_text
    # release planning with that start flies it as the mission's start
    again = release(automatic, tmp_path / "release", progress=False)
    assert again.results["points"][-1]["local_m"] == pytest.approx(best["local_m"])
