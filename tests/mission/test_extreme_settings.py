"""Extreme settings are refused before any work: every numeric key of the mission schema, set
to an absurdly large, absurdly negative or vanishingly small value on the tiny mission, either
fails the checks with a MissionError naming the key (or the keys of the pre-flight estimate),
or resolves into a mission whose pre-flight estimate fits in memory. Nothing else may escape
``load_mission`` + ``resolve`` (no OverflowError, MemoryError, TypeError), and the values that
once passed the checks but failed or hung after planning are now refused up front (CLI)."""

from __future__ import annotations

import types
import typing
from typing import Literal

import pytest
from pydantic import BaseModel
from support import assert_user_error, icenav, write_tiny_mission

from icenav.config import Mission
from icenav.errors import MissionError
from icenav.mission import load_mission, resolve
from icenav.mission.keys import sub_model
from icenav.mission.preflight import memory_limit_bytes


def numeric_keys(model: type[BaseModel] = Mission, prefix: str = "",
                 kinds_wanted: frozenset = frozenset({int, float})) -> list[str]:
    """Key paths of every setting of a kind in ``kinds_wanted`` (sub-tables followed, arrays
    not; a number with a keyword alternative, such as ``float | "grid"``, counts as a number)."""
    keys = []
    for name, field in model.model_fields.items():
        annotation = field.annotation
        nested, is_array = sub_model(annotation)
        if nested is not None and not is_array:
            keys += numeric_keys(nested, f"{prefix}{name}.", kinds_wanted)
            continue
        union = typing.get_origin(annotation) in (typing.Union, types.UnionType)
        args = typing.get_args(annotation) if union else ()
        kinds = {typing.get_args(a)[0] if typing.get_origin(a) is typing.Annotated else a
                 for a in args if a is not type(None) and typing.get_origin(a) is not Literal
                 } if args else {annotation}
        if kinds and kinds <= kinds_wanted and bool not in kinds:
            keys.append(f"{prefix}{name}")
    return keys


#: An overflow that slips through as inf/NaN (a numpy RuntimeWarning) is a failure too.
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

KEYS = numeric_keys()
EXTREMES = {"huge": "1e300", "very negative": "-1e300", "vanishing": "1e-300"}
CASES = [(key, extreme) for key in KEYS for extreme in EXTREMES] + [
    (key, "huge integer") for key in numeric_keys(kinds_wanted=frozenset({int}))]
EXTREMES["huge integer"] = str(2**70)


def test_the_schema_walk_finds_the_numeric_keys():
    assert {"experiment.rollouts", "experiment.seed", "planner.stride_xy_m",
            "vehicle.depth_time_constant_s", "data.plausible.max_speed_m_s",
            "data.synthetic.cell_size_m", "localisation.sigma_x_m"} <= set(KEYS)
    assert len(KEYS) > 60


@pytest.mark.fault("extreme settings")
@pytest.mark.parametrize(("key", "extreme"), CASES)
def test_an_extreme_setting_is_refused_or_fits(tmp_path, key, extreme):
    path = write_tiny_mission(tmp_path)
    try:
        mission = load_mission(path, sets=[f"{key}={EXTREMES[extreme]}"])
        resolved = resolve(mission, "run", str(path))
    except MissionError as error:
        # the key, its table (a rule across keys), or what the value makes impossible
        named = [key, key.rsplit(".", 1)[0], "start.position", "end_regions"]
        assert any(name in str(error) for name in named), str(error)
        return
    assert sum(resolved.estimate.memory.values()) <= memory_limit_bytes()


@pytest.mark.slow
@pytest.mark.fault("extreme settings")
@pytest.mark.parametrize(("setting", "fragments"), [
    ("experiment.rollouts=1000000000000", ["experiment.rollouts", "of memory"]),
    ("experiment.horizon_days=1e12", ["experiment.horizon_days", "of memory"]),
    ("experiment.seed=-1", ["experiment.seed = -1", ">= 0"]),
    ("planner.decision_period_s=0.001", ["planner.decision_period_s", "of memory"]),
    ("planner.stride_xy_m=0.001", ["planner.stride_xy_m", "of memory"]),
    ("planner.stride_z_m=0.001", ["stride_z_m", "of memory"]),
    ("vehicle.depth_time_constant_s=1e-30", ["vehicle.depth_time_constant_s", ">= 1"]),
    ("experiment.max_cell_fraction=1e-12", ["experiment.max_cell_fraction", ">= 0.01"]),
    ("planner.failure_penalty=-1e308", ["planner.failure_penalty", ">= -1e+09"]),
])
def test_settings_that_once_failed_after_planning_are_refused_up_front(tmp_path, setting,
                                                                       fragments):
    write_tiny_mission(tmp_path)
    result = icenav("run", "--config", "tiny.toml", "--set", setting, "--out",
                    str(tmp_path / "out"), "--quiet", cwd=tmp_path)
    assert_user_error(result, *fragments)
    assert not (tmp_path / "out" / "cache").exists(), "work started before the refusal"
