"""A fleet over several landing zones (``icenav fleet``): the split that maximises the expected
number of zones (against every split), the coverage of independent vehicles, the release
positions, the split tuned on flights, and a whole fleet run."""

from __future__ import annotations

import csv
from itertools import product

import numpy as np
import pytest
from support import TINY_DOCUMENT

from icenav.app import fleet
from icenav.config import Mission
from icenav.experiment.fleet import (
    assign_fleet,
    baseline_assignments,
    coverage,
    expected_zones,
    spread_starts,
    tuned_assignment,
)
from icenav.mission import resolve
from icenav.mission.resolved import FORECAST_START


def every_split(vehicles: int, zones: int):
    return [np.array(c) for c in product(range(vehicles + 1), repeat=zones)
            if sum(c) == vehicles]


@pytest.mark.parametrize("seed", range(6))
def test_the_greedy_split_is_the_best_of_every_split(seed):
    rng = np.random.default_rng(seed)
    zones, vehicles = int(rng.integers(2, 5)), int(rng.integers(1, 8))
    p = rng.uniform(0.0, 1.0, zones)
    p[rng.integers(zones)] = rng.choice([0.0, 1.0])  # the edge cases
    counts = assign_fleet(p, vehicles)
    assert counts.sum() == vehicles
    best = max(expected_zones(p, c).sum() for c in every_split(vehicles, zones))
    assert expected_zones(p, counts).sum() == pytest.approx(best, abs=1e-12)


def test_coverage_of_independent_vehicles_by_hand():
    np.testing.assert_allclose(expected_zones([0.5, 0.2, 0.9], [2, 1, 0]), [0.75, 0.2, 0.0])
    splits = baseline_assignments([0.3, 0.9, 0.6], 7)
    assert splits["best zone"].tolist() == [0, 7, 0]
    assert splits["round robin"].tolist() == [2, 3, 2]  # dealt in order of forecast: 1, 2, 0
    with pytest.raises(ValueError, match="one per zone in"):
        assign_fleet([0.5, 1.2], 3)


def test_the_split_tuned_on_flights_finds_the_known_best():
    """Zone 0 is reached by any of its vehicles, zone 1 only by the second vehicle sent to it
    and later ones: 1 vehicle on zone 0 and 2 on zone 1 is the one split covering both."""
    releases, vehicles = 8, 3
    zone0 = np.ones((releases, vehicles), dtype=bool)
    zone1 = np.zeros((releases, vehicles), dtype=bool)
    zone1[:, 1:] = True
    assert tuned_assignment([zone0, zone1], vehicles).tolist() == [1, 2]
    assert coverage([zone0, zone1], [1, 2]).all()
    assert not coverage([zone0, zone1], [2, 1])[:, 1].any()
    assert tuned_assignment([zone0[:1], zone1[:1]], vehicles) is None  # one release


def test_release_positions_spread_about_the_start_in_navigable_water():
    resolved = resolve(Mission.model_validate(TINY_DOCUMENT))
    geometry, regions = resolved.cavity.geometry, resolved.regions
    x, y, z = resolved.start
    points = spread_starts((x, y, z), 400, 3000.0, geometry, regions, np.random.default_rng(1))
    assert geometry.navigable(points[:, 0], points[:, 1], points[:, 2]).all()
    for r in regions:
        assert not r.contains(geometry, points[:, 0], points[:, 1], points[:, 2]).any()
    assert np.all(points[:, 2] == z)
    moved = np.hypot(points[:, 0] - x, points[:, 1] - y)
    assert 1500.0 < np.median(moved) < 6000.0  # a Rayleigh median of 1.18 σ, less the walls
    still = spread_starts((x, y, z), 5, 0.0, geometry, regions, np.random.default_rng(1))
    assert np.all(still == np.array([x, y, z]))


@pytest.mark.slow
def test_a_fleet_over_two_zones(tmp_path):
    document = {**TINY_DOCUMENT, "experiment": {**TINY_DOCUMENT["experiment"],
                                                "horizon_days": 2.0},
                "end_regions": [{"name": "south", "box": [0.0, 1e6, 0.0, 26000.0],
                                 "grounding_zone_km": 8.0},
                                {"name": "north", "box": [0.0, 1e6, 26000.0, 1e6],
                                 "grounding_zone_km": 8.0}],
                "fleet": {"vehicles": 4, "releases": 6, "release_spread_m": 500.0}}
    mission = Mission.model_validate(document)
    result = fleet(mission, tmp_path, progress=False)
    r = result.results
    assert set(r["zones"]) == {"south", "north"}
    assert set(r["assignments"]) == {"forecast", "best zone", "round robin",
                                     "tuned on flights"}
    p = np.array([r["zones"][z]["forecast"]["reached"] for z in ("south", "north")])
    for label, a in r["assignments"].items():
        counts = np.array([a["vehicles"][z] for z in ("south", "north")])
        assert counts.sum() == 4
        assert a["expected_zones"] == pytest.approx(expected_zones(p, counts).sum())
        per_zone = sum(a["zones"][z]["simulated_covered"] for z in ("south", "north"))
        assert a["simulated_zones"] == pytest.approx(per_zone)
        assert a["simulated_releases"] == ("odd (held out)" if label == "tuned on flights"
                                           else "all")
    assert r["assignments"]["forecast"]["expected_zones"] == pytest.approx(max(
        a["expected_zones"] for a in r["assignments"].values()))
    with open(tmp_path / "fleet.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 3  # two zones and the fleet per assignment
    assert (tmp_path / "fleet.png").stat().st_size > 0
    assert "tuned on flights" in result.text
    # the forecast start, chosen on a plan over both zones
    automatic = Mission.model_validate({**document, "start": {"automatic": "forecast"}})
    chosen = fleet(automatic, tmp_path / "forecast", progress=False).results["start"]
    assert chosen["how"].startswith(FORECAST_START)
