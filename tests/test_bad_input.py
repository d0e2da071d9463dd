"""Bad input never passes silently: truncated or corrupted MITgcm files end in a clear error or
a valid, finite cavity (property test on copies of real output); NaN in a record stops a run
with the variable and snapshot named; a start from which no end region can be reached is found
on the MDP graph (checked against an independent search over mdptoolbox-style matrices) and
reported in the results."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import breadth_first_order
from support import copy_run

from icenav.config import (
    DataConfig,
    EndRegionConfig,
    ExperimentConfig,
    Mission,
    PlannerConfig,
    PlausibilityConfig,
    StartConfig,
    VehicleConfig,
)
from icenav.errors import CavityDataError, MissionError
from icenav.experiment import StageCache, run_experiment
from icenav.mission import resolve
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.dataset import validate_record
from icenav.ocean.files import save_dataset
from icenav.ocean.regions import Region
from icenav.planning import FlowStatistics, GuidanceMDP, Lattice

PIG_DT = 300.0
PIG_ITERS = [77760, 77832]


# ----------------------------------------------------------------------------- damaged MITgcm
@pytest.fixture(scope="module")
def pristine(piglike_dir, tmp_path_factory) -> Path:
    """Grid files and two U/V/W snapshots of the real Pine-Island-like run (~1.7 MB)."""
    return copy_run(piglike_dir, tmp_path_factory.mktemp("pig") / "run", PIG_ITERS,
                    prefixes=("U", "V", "W"))


NAN32 = b"\x7f\xc0\x00\x00"  # big-endian float32 NaN

damage = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0, 0.999)),
    st.tuples(st.just("overwrite"), st.floats(0, 1), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("nan"), st.floats(0, 1), st.integers(1, 64)),
    st.tuples(st.just("meta_text"), st.text(max_size=80)),
    st.tuples(st.just("meta_edit"), st.floats(0, 1), st.text(max_size=6)),
    st.tuples(st.just("delete")),
)


def apply_damage(folder: Path, name: str, how: tuple) -> None:
    kind = how[0]
    data_file = folder / f"{name}.data"
    meta_file = folder / f"{name}.meta"
    if kind == "truncate":
        size = data_file.stat().st_size
        with open(data_file, "r+b") as handle:
            handle.truncate(int(how[1] * size))
    elif kind in ("overwrite", "nan"):
        size = data_file.stat().st_size
        payload = how[2] if kind == "overwrite" else NAN32 * how[2]
        offset = min(int(how[1] * size) // 4 * 4, max(size - len(payload), 0))
        with open(data_file, "r+b") as handle:
            handle.seek(offset)
            handle.write(payload[:max(size - offset, 0)])
    elif kind == "meta_text":
        meta_file.write_text(how[1])
    elif kind == "meta_edit":
        text = meta_file.read_text()
        cut = int(how[1] * len(text))
        meta_file.write_text(text[:cut] + how[2] + text[cut + 1:])
    else:
        data_file.unlink()


def damaged_names(pristine: Path) -> list[str]:
    return sorted({p.stem for p in pristine.glob("*.data")})


@pytest.mark.fault("damaged MDS files")
@pytest.mark.slow
@settings(max_examples=40,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_mitgcm_output_gives_a_clear_error_or_a_finite_cavity(pristine, tmp_path, data):
    name = data.draw(st.sampled_from(damaged_names(pristine)), label="file")
    how = data.draw(damage, label="damage")
    folder = tmp_path / "run"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(pristine, folder)
    apply_damage(folder, name, how)
    mission = Mission(data=DataConfig(path=str(folder), delta_t_s=PIG_DT))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            cavity = resolve(mission, "data").cavity
            validate_record(cavity.dataset, cavity.source)
        except MissionError as error:
            assert str(folder) in str(error) and error.problems[0].startswith("data.path")
            return
        except CavityDataError as error:  # the record scan names the file and variable
            assert str(folder) in str(error)
            return
    # accepted: then every snapshot is finite on the open faces, and the flow answers queries
    for variable in ("U", "V", "W"):
        assert np.isfinite(cavity.dataset[variable].values).all()
    x, y = cavity.grid.xc[cavity.grid.xc.size // 2], cavity.grid.yc[cavity.grid.yc.size // 2]
    u, v, w = cavity.flow.snapshot_velocity(np.array([x]), np.array([y]), np.array([-500.0]), 0)
    assert np.isfinite(u).all() and np.isfinite(v).all() and np.isfinite(w).all()


# ----------------------------------------------------------------------------- NaN in a record
@pytest.mark.fault("non-finite data")
def test_nan_in_the_record_stops_the_run_naming_variable_and_snapshot(tmp_path):
    times = np.arange(6) * 3600.0
    ds = make_dataset(shape=(4, 8, 8), spacing=(50.0, 1000.0, 1000.0), times=times,
                      u=lambda x, y, z, t: 0.01 + 0 * x)
    ds["V"].values[4, 2, 3, 5] = np.inf
    path = tmp_path / "bad.nc"
    save_dataset(ds, path)
    mission = Mission(data=DataConfig(path=str(path)))
    cavity = resolve(mission, "data").cavity  # opening reads no velocity
    with pytest.raises(CavityDataError, match=r"V holds NaN/Inf in 1 wet cell\(s\) at snapshot "
                                              r"4 \(time = 14400 s\)"):
        StageCache(tmp_path / "cache").check_record(cavity, PlausibilityConfig())
    assert not list((tmp_path / "cache").glob("record-ok-*"))
    clean = Cavity(make_dataset(shape=(4, 8, 8), spacing=(50.0, 1000.0, 1000.0), times=times))
    StageCache(tmp_path / "cache").check_record(clean, PlausibilityConfig())
    marker = next((tmp_path / "cache").glob("record-ok-*"))
    assert json.loads(marker.read_text())["fingerprint"] == clean.fingerprint


# ----------------------------------------------------------------------------- reachability
def two_basins(u_east: float = 0.0) -> Cavity:
    """Two basins split by a rock wall at column 6 (12 x 12 cells of 1 km, 4 levels of 50 m);
    a uniform eastward current ``u_east`` (m/s) in each."""
    hfac = np.ones((4, 12, 12))
    hfac[:, :, 6] = 0.0
    hfac[:, :, [0, -1]] = 0.0
    hfac[:, [0, -1], :] = 0.0
    ds = make_dataset(shape=(4, 12, 12), spacing=(50.0, 1000.0, 1000.0), hfac_c=hfac,
                      times=np.arange(4) * 6 * 3600.0, u=lambda x, y, z, t: u_east + 0 * x,
                      v=lambda x, y, z, t: 0.002 * np.sin(t / 4e4 + y / 3e3))
    return Cavity(ds, cyclic=True)


def reference_reachable(mdp: GuidanceMDP) -> np.ndarray:
    """States from which the end terminal is reachable, by a search over the union of the
    per-action matrices (``GuidanceMDP.action_matrices``, the mdptoolbox form)."""
    matrices, _ = mdp.action_matrices()
    n = mdp.n_states
    union = sum((m != 0).astype(np.int8) for m in matrices)
    reverse = sp.csr_matrix(union.T)
    order = breadth_first_order(reverse, n + 1, directed=True, return_predecessors=False)
    reachable = np.zeros(n + 2, dtype=bool)
    reachable[order] = True
    return reachable[:n]


@pytest.mark.parametrize("transition", ["paper", "dwell"])
@pytest.mark.parametrize("u_east", [0.0, 0.05, -0.05])
def test_reachability_search_matches_an_independent_graph_search(u_east, transition):
    cavity = two_basins(u_east)
    planner = PlannerConfig(stride_xy_m=1000.0, stride_z_m=50.0, decision_period_s=6 * 3600.0,
                            transition=transition)
    vehicle = VehicleConfig()
    regions = [Region("east", 100.0, box=(9000.0, 11000.0, 0.0, 12000.0))]
    lattice = Lattice.build(cavity.geometry, regions, planner.stride_xy_m, planner.stride_z_m,
                            vehicle.depth_rating_m)
    statistics = FlowStatistics.compute(lattice, cavity.flow, 1.0, progress=False)
    mdp = GuidanceMDP.build(lattice, cavity.geometry, statistics, planner, vehicle)
    expected = reference_reachable(mdp)
    found = np.array([mdp.reaches_end(s) for s in range(lattice.n_states)])
    np.testing.assert_array_equal(found, expected)
    x, _, _ = lattice.state_positions()
    assert not found[x < 6000].any()  # the western basin is walled off
    # in the eastern one the region is downstream, or the current at rest; never against it
    assert found[x > 6500].any() == (u_east >= 0)


def two_basin_mission(start: tuple[float, float, float], policies: tuple[str, ...]) -> Mission:
    return Mission(
        planner=PlannerConfig(stride_xy_m=1000.0, stride_z_m=50.0, decision_period_s=6 * 3600.0),
        end_regions=(EndRegionConfig(name="east", reward=100.0,
                                     box=(9000.0, 11000.0, 0.0, 12000.0)),),
        start=StartConfig(position=start),
        experiment=ExperimentConfig(rollouts=3, horizon_days=1.0, policies=policies))


def test_an_unreachable_end_region_is_reported_in_the_results(tmp_path):
    cavity = two_basins(0.02)
    west = resolve(two_basin_mission((3500.0, 5500.0, -75.0), ("uncontrolled", "mdp")),
                   cavity=cavity)
    result = run_experiment(west, tmp_path, progress=False)
    outlook = result.results["parameters"]["start_outlook"]
    assert outlook["reaches_end_region"] is False
    assert "warning: no end region is reachable from the start" in result.table_text
    assert result.results["policies"]["mdp"]["reached_fraction"] == 0.0
    recorded = (tmp_path / "mission.toml").read_text()
    assert "was given to icenav.resolve\n# directly, not opened from [data] below" in recorded
    # the same flow from the eastern basin does reach it
    east = resolve(two_basin_mission((7500.0, 5500.0, -75.0), ("mdp",)), cavity=cavity)
    east = run_experiment(east, tmp_path / "east", progress=False)
    assert east.results["parameters"]["start_outlook"]["reaches_end_region"] is True
    assert "warning" not in east.table_text
