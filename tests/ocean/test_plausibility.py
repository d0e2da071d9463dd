"""Plausibility bounds: data an ocean model cannot have (byte-swapped speeds of 1e38 m/s, a time
step that makes the record 0 s long, degrees read as metres, an absurd depth) stop with an error
naming the source, variable, snapshot and cell and the ``data.plausible`` key; a user who knows
better raises the bound or turns the check into a warning."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from support import copy_run

from icenav.config import DataConfig, Mission, PlausibilityConfig
from icenav.errors import CavityDataError, MissionError
from icenav.experiment import StageCache
from icenav.mission import resolve
from icenav.ocean.analytic import make_dataset
from icenav.ocean.dataset import validate_record
from icenav.ocean.files import save_dataset
from icenav.ocean.plausibility import check_plausible

PIG_DT = 300.0
PIG_ITERS = [77760, 77832, 77904]

pytestmark = pytest.mark.fault("implausible data")


def cavity_file(tmp_path, *, spacing=(30.0, 2000.0, 2000.0), times=None, u=0.05):
    times = np.arange(4) * 3600.0 if times is None else times
    ds = make_dataset(shape=(4, 6, 7), spacing=spacing, times=times,
                      u=lambda x, y, z, t: u + 0 * x)
    return save_dataset(ds, tmp_path / "cavity.nc")


def opened(path, **bounds):
    mission = Mission(data=DataConfig(path=str(path), plausible=PlausibilityConfig(**bounds)))
    return resolve(mission, "data").cavity


@pytest.mark.parametrize(("spacing", "times", "fragments"), [
    ((30.0, 0.1, 2000.0), None, ["0.1 m wide along y", "data.plausible.min_cell_m"]),
    ((30.0, 2000.0, 5e6), None, ["5e+06 m wide along x", "max_cell_m"]),
    ((0.001, 2000.0, 2000.0), None, ["level 0 is 0.001 m thick", "min_level_m"]),
    ((9000.0, 2000.0, 2000.0), None, ["36000 m below the sea surface", "max_depth_m"]),
    ((30.0, 2000.0, 2000.0), np.arange(4) * 1e-3, ["snapshots 0 and 1 are 0.001 s apart",
                                                   "min_snapshot_interval_s"]),
    ((30.0, 2000.0, 2000.0), np.arange(4) * 1e9, ["1e+09 s apart", "max_snapshot_interval_s"]),
])
def test_an_implausible_grid_or_record_is_refused_naming_the_bound(tmp_path, spacing, times,
                                                                   fragments):
    path = cavity_file(tmp_path, spacing=spacing, times=times)
    with pytest.raises(MissionError) as caught:
        opened(path)
    for fragment in [str(path), *fragments]:
        assert fragment in str(caught.value)


def test_a_user_who_knows_better_raises_the_bound_or_is_only_warned(tmp_path, caplog):
    path = cavity_file(tmp_path, spacing=(30.0, 0.5, 2000.0))
    assert opened(path, min_cell_m=0.1).grid.xc.size == 7
    with caplog.at_level(logging.WARNING, logger="icenav"):
        cavity = opened(path, enforce=False)
    assert "0.5 m wide along y" in caplog.text and "going on" in caplog.text
    check_plausible(cavity.grid, cavity.flow.times, cavity.source,
                    PlausibilityConfig(min_cell_m=0.1))


def test_the_record_scan_refuses_speeds_beyond_the_bound(tmp_path, caplog):
    path = cavity_file(tmp_path, u=0.05)
    cavity = opened(path)
    validate_record(cavity.dataset, cavity.source)  # 5 cm/s: plausible
    with pytest.raises(CavityDataError, match=r"U is faster than 0\.01 m/s \(data\.plausible"
                                              r"\.max_speed_m_s\) in \d+ wet cell\(s\) at "
                                              r"snapshot 0 .*value 0\.05"):
        validate_record(cavity.dataset, cavity.source, PlausibilityConfig(max_speed_m_s=0.01))
    with caplog.at_level(logging.WARNING, logger="icenav"):
        validate_record(cavity.dataset, cavity.source,
                        PlausibilityConfig(max_speed_m_s=0.01, enforce=False))
    assert "U is faster than 0.01 m/s" in caplog.text


def test_a_record_scanned_under_looser_bounds_is_scanned_again(tmp_path):
    cavity = opened(cavity_file(tmp_path, u=0.05))
    cache = StageCache(tmp_path / "cache")
    cache.check_record(cavity, PlausibilityConfig())
    with pytest.raises(CavityDataError, match="faster than 0.01 m/s"):
        cache.check_record(cavity, PlausibilityConfig(max_speed_m_s=0.01))


@pytest.fixture
def pig_copy(piglike_dir, tmp_path):
    return copy_run(piglike_dir, tmp_path / "run", PIG_ITERS, prefixes=("U", "V", "W"))


def test_a_byte_swapped_mitgcm_snapshot_is_named_by_variable_and_iteration(pig_copy):
    path = pig_copy / "V.0000077832.data"
    values = np.fromfile(path, dtype=">f4")
    swapped = values.byteswap()  # the same bytes read the other way round: mostly finite
    swapped = np.where(np.isfinite(swapped), swapped, values)  # finite nonsense throughout
    swapped.astype(">f4").tofile(path)
    assert np.isfinite(swapped).all() and np.abs(swapped).max() > 1e6
    cavity = resolve(Mission(data=DataConfig(path=str(pig_copy), delta_t_s=PIG_DT)),
                     "data").cavity
    with pytest.raises(CavityDataError) as caught:
        validate_record(cavity.dataset, cavity.source)
    message = str(caught.value)
    for fragment in (str(pig_copy), "V is faster than 5 m/s", "snapshot 1",
                     "iteration 77832", "first at Z="):
        assert fragment in message, message


def test_a_time_step_that_shrinks_the_record_to_nothing_names_delta_t(pig_copy):
    with pytest.raises(MissionError) as caught:
        resolve(Mission(data=DataConfig(path=str(pig_copy), delta_t_s=1e-300)), "data")
    message = str(caught.value)
    assert "apart (iteration numbers x the model time step deltaT = 1e-300 s" in message
    assert "min_snapshot_interval_s" in message


@pytest.mark.slow
def test_inspect_refuses_a_byte_swapped_record(pig_copy, tmp_path):
    from support import assert_user_error, icenav

    path = pig_copy / "U.0000077904.data"
    values = np.fromfile(path, dtype=">f4")
    swapped = values.byteswap()
    np.where(np.isfinite(swapped), swapped, values).astype(">f4").tofile(path)
    result = icenav("inspect", str(pig_copy), "--delta-t", str(PIG_DT), cwd=tmp_path)
    assert_user_error(result, str(pig_copy), "U is faster than 5 m/s", "iteration 77904",
                      "data.plausible.max_speed_m_s")
