"""A tiny mission for fast end-to-end tests, the ``icenav`` command as a user runs it, and checks
that output files are complete."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

#: A coarse, short built-in scenario: 20 x 14 cells of 4 km, 19 levels of 60 m, 16 snapshots
#: (2 days, periodic), a 4 km x 60 m lattice, 4 vehicles per policy for 1 day.
TINY_MISSION = """\
[data.synthetic]
cell_size_m = 4000.0
width_m = 56000.0
duration_days = 2.0
eddy_modes = 4
levels = 19
level_thickness_m = 60.0

[planner]
stride_xy_m = 4000.0
stride_z_m = 60.0

[experiment]
rollouts = 4
horizon_days = 1.0
"""

TINY_DOCUMENT = tomllib.loads(TINY_MISSION)

#: Mission documents that break one schema rule each, and what the error must say.
RULES = [
    ({"planer": {"discount": 0.9}}, ["planer: unknown key", "did you mean 'planner'"]),
    ({"planner": {"stride_xy": 840}}, ["planner.stride_xy: unknown key",
                                       "did you mean 'stride_xy_m'"]),
    ({"planner": {"decision_period_h": 4}}, ["planner.decision_period_h", "'decision_period_s'",
                                             "keys carry their unit"]),
    ({"experiment": {"horizon_hours": 4}}, ["did you mean 'horizon_days'"]),
    ({"planner": {"discount": 1.0}}, ["planner.discount = 1.0", "less than 1",
                                      "allowed: number, > 0, < 1"]),
    ({"planner": {"discount": 0}}, ["planner.discount = 0", "greater than 0"]),
    ({"vehicle": {"ascent_rate_m_s": -0.1}}, ["vehicle.ascent_rate_m_s = -0.1",
                                              "allowed: number, > 0"]),
    ({"vehicle": {"depth_rating_m": "2000"}}, ['vehicle.depth_rating_m = "2000"',
                                               "valid number"]),
    ({"experiment": {"rollouts": 10.5}}, ["experiment.rollouts = 10.5", "valid integer"]),
    ({"experiment": {"policies": ["mdp", "greedy"]}}, ["experiment.policies[1]", "'qmdp'"]),
    ({"experiment": {"policies": ["mdp", "mdp"]}}, ["experiment", "must not repeat"]),
    ({"experiment": {"horizon_days": float("nan")}}, ["experiment.horizon_days = nan",
                                                      "finite"]),
    ({"planner": {"tolerance": float("inf")}}, ["planner.tolerance = inf", "finite"]),
    ({"experiment": {"cyclic": True}}, ["experiment.cyclic: set data.cyclic instead"]),
    ({"localisation": {"noise_model": "gaussian"}}, ["localisation.noise_model",
                                                     "'independent' or 'correlated'"]),
    ({"planner": 5}, ["planner: expected a table"]),
    ({"data": {"synthetic": {"cell_size_m": 3000.0}}}, ["data.synthetic", "whole number"]),
    ({"data": {"path": "/x.nc", "synthetic": {"seed": 1}}}, ["data.synthetic: applies only"]),
    ({"data": {"format": "netcdf"}}, ["data.format / data.delta_t_s: apply only to a data"]),
    ({"data": {"path": ""}}, ["data.path", "at least 1 character"]),
    ({"start": {"position": [1.0, 2.0]}}, ["start.position[2]: missing", "array of 3 numbers"]),
    ({"start": {"position": [1.0, 2.0, 30.0]}}, ["start.position", "z must be <= 0"]),
    ({"end_regions": []}, ["end_regions: expected an array of one or more tables"]),
    ({"end_regions": [{"box": [0, 1, 0, 1]}]}, ["end_regions[0].name: missing"]),
    ({"end_regions": [{"name": "a b"}]}, ["end_regions[0].name", "letters, digits"]),
    ({"end_regions": [{"name": "a", "box": [5, 1, 0, 1]}]}, ["end_regions[0].box",
                                                            "xmin < xmax"]),
    ({"end_regions": [{"name": "a", "polygon": [[0, 0], [1, 1]]}]},
     ["end_regions[0].polygon", "at least 3"]),
    ({"end_regions": [{"name": "a", "polygon": [[0, 0], [1, 1], [2, 2]]}]},
     ["end_regions[0].polygon: its vertices enclose no area"]),
    ({"end_regions": [{"name": "a", "box": [0, 1, 0, 1], "polygon": [[0, 0], [1, 0], [0, 1]]}]},
     ["end_regions[0]: give a box or a polygon, not both"]),
    ({"end_regions": [{"name": "a", "zmin_m": -10.0, "zmax_m": -20.0}]},
     ["end_regions[0]: need zmin_m < zmax_m"]),
    ({"end_regions": [{"name": "a", "zmin_m": 100.0}]}, ["end_regions[0].zmin_m = 100.0",
                                                         "<= 0"]),
    ({"end_regions": [{"name": "a"}, {"name": "a", "box": [0, 1, 0, 1]}]},
     ["the name 'a' is used more than once"]),
    ({"end_regions": [{"name": "a", "grounding_zone_km": -1.0}]},
     ["end_regions[0].grounding_zone_km = -1.0", "> 0"]),
]


def toml_inline(value) -> str:
    """``value`` as a TOML inline value (for ``--set``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)  # nan and inf are TOML too
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_inline(v) for v in value) + "]"
    return "{" + ", ".join(f"{k} = {toml_inline(v)}" for k, v in value.items()) + "}"


def rule_assignments(document: dict) -> list[str]:
    """``--set`` assignments that build ``document`` (one per key of each section)."""
    sets = []
    for section, content in document.items():
        if isinstance(content, dict):
            sets += [f"{section}.{key}={toml_inline(v)}" for key, v in content.items()]
        else:
            sets.append(f"{section}={toml_inline(content)}")
    return sets


def write_tiny_mission(folder: Path, extra: str = "") -> Path:
    path = folder / "tiny.toml"
    path.write_text(TINY_MISSION + extra)
    return path


def icenav_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "icenav.cli", *args]


def environment() -> dict:
    return {**os.environ, "MPLBACKEND": "Agg", "PYTHONWARNINGS": "ignore"}


def icenav(*args: str, cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess:
    """Run ``icenav ARGS`` in ``cwd`` as a user would, capturing its output."""
    return subprocess.run(icenav_command(*args), cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=environment())


def assert_user_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    """Exit code 2, a message naming every fragment, and no traceback."""
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr, result.stderr
    assert result.stderr.startswith("icenav: error:"), result.stderr
    for fragment in fragments:
        assert fragment in result.stderr, (fragment, result.stderr)


def final_files(folder: Path) -> list[Path]:
    """Files under final names (not the hidden temporaries and lock) in ``folder`` and below."""
    return sorted(p for p in folder.rglob("*") if p.is_file() and not p.name.startswith("."))


def assert_complete(path: Path) -> None:
    """``path`` reads back whole in its format (NetCDF, PNG, JSON, TOML, text)."""
    suffix = path.suffix
    if suffix == ".nc":
        import netCDF4

        with netCDF4.Dataset(path) as ds:
            for variable in ds.variables.values():
                variable[...]
    elif suffix == ".png":
        import matplotlib.image

        assert matplotlib.image.imread(path).size > 0
    elif suffix == ".json":
        json.loads(path.read_text())
    elif suffix == ".toml":
        tomllib.loads(path.read_text())
    else:
        assert path.read_text().strip(), path
