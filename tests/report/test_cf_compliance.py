"""The trajectory file (``trajectories.nc``) passes a real CF checker: the IOOS compliance
checker's CF-1.8 suite (``compliance-checker`` on PyPI; pure-Python wheels, no system UDUNITS
needed, unlike ``cfchecker``), on Cartesian and spherical-polar grids, with and without end
regions. No errors (high priority) and no warnings (medium priority) are allowed."""

from __future__ import annotations

import json
from pathlib import Path

import netCDF4
import numpy as np
import pytest
from support import make_rollouts

from icenav.ocean.analytic import make_dataset
from icenav.ocean.grid import CGrid
from icenav.ocean.regions import Region
from icenav.report.trajectories import write_trajectories
from icenav.simulation.outcomes import Outcome

runner = pytest.importorskip("compliance_checker.runner")
pytestmark = pytest.mark.filterwarnings(
    "ignore:The ioos_sos checker is deprecated:DeprecationWarning")

R, S, G, T = Outcome.REACHED, Outcome.SWEPT, Outcome.GROUNDED, Outcome.TIMEOUT
#: Checker messages tolerated, each with its reason (none so far).
ALLOWED_WARNINGS: dict[str, str] = {}


def cf_findings(path: Path, out: Path) -> dict[str, list[str]]:
    """Messages of the CF-1.8 checks by priority (``high``: errors, ``medium``: warnings)."""
    runner.CheckSuite.load_all_available_checkers()
    report = out / "cf.json"
    runner.ComplianceChecker.run_checker(str(path), ["cf:1.8"], 0, "normal",
                                         output_filename=str(report), output_format="json")
    result = json.loads(report.read_text())["cf:1.8"]
    return {level: [f"{check['name']}: {message}" for check in result[f"{level}_priorities"]
                    for message in check["msgs"]]
            for level in ("high", "medium", "low")}


GRIDS = {
    "cartesian": {"spacing": (50.0, 1000.0, 1000.0), "attrs": {}},
    "sphericalpolar": {"spacing": (50.0, 0.02, 0.05), "origin": (-100.8, -75.2),
                       "attrs": {"icenav_geometry": "sphericalpolar"}},
}


def write_file(tmp_path: Path, geometry: str = "cartesian", regions: bool = True) -> Path:
    grid = CGrid.from_dataset(make_dataset(shape=(4, 6, 8), **GRIDS[geometry]))
    batches = [make_rollouts("mdp", [R, S, R, T], [10.0, np.nan, 30.0, np.nan], seed=1),
               make_rollouts("qmdp", [G, R], [np.nan, 5.0], n_obs=4, seed=2),
               make_rollouts("uncontrolled", [S], [np.nan], seed=3)]
    ends = [Region(name="grounding zone", reward=100.0, box=(0, 1e5, 3000, 1e5))] if regions \
        else []
    return write_trajectories(tmp_path / "trajectories.nc", batches,
                              parameters={"seed": 0, "rollouts": 4}, grid=grid, regions=ends)


@pytest.mark.parametrize("regions", [True, False], ids=["regions", "no-regions"])
@pytest.mark.parametrize("geometry", GRIDS)
def test_trajectory_file_passes_the_cf_checker(tmp_path, geometry, regions):
    path = write_file(tmp_path, geometry, regions)
    found = cf_findings(path, tmp_path)
    assert found["high"] == [], "CF errors:\n" + "\n".join(found["high"])
    unexpected = [m for m in found["medium"] if m not in ALLOWED_WARNINGS]
    assert unexpected == [], "CF warnings:\n" + "\n".join(unexpected)


def test_the_checker_finds_a_planted_cf_error(tmp_path):
    """Not a vacuous pass: without ``z:positive`` the vertical coordinate is a CF error."""
    path = write_file(tmp_path)
    with netCDF4.Dataset(path, "a") as ds:
        ds["z"].delncattr("positive")
    assert any("positive" in message for message in cf_findings(path, tmp_path)["high"])
