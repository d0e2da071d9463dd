"""The report layer: summary statistics, results/CSV/text tables, CF trajectories, figures."""

from __future__ import annotations

import csv
import io
import json
import math
import struct
from dataclasses import fields
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr
from support import make_rollouts

from icenav.atomic import atomic_path, write_text
from icenav.ocean.analytic import make_dataset
from icenav.ocean.geometry import Geometry
from icenav.ocean.grid import CGrid
from icenav.ocean.regions import Region, grounding_zone
from icenav.report.figures import (
    depth_change_class,
    figure_arrival_times,
    figure_estimate_errors,
    figure_policy_map,
    figure_trajectories,
    figure_value_map,
    lattice_maps,
    nearest_level,
    region_footprint,
    save_figure,
    trajectory_segments,
    write_figures,
    write_policy_maps,
)
from icenav.report.table import (
    format_table,
    oracle_summary,
    read_results,
    summarise,
    summarise_all,
    table_csv,
    wilson_interval,
    with_regret,
    write_results,
    write_table,
)
from icenav.report.trajectories import (
    read_trajectories,
    read_trajectory_parameters,
    write_trajectories,
)
from icenav.simulation.oracle import OracleArrivals
from icenav.simulation.outcomes import OUTCOME_MEANINGS, Outcome, Rollouts

R, S, G, T = Outcome.REACHED, Outcome.SWEPT, Outcome.GROUNDED, Outcome.TIMEOUT


# ---------------------------------------------------------------------- builders
def shelf_geometry(nz=8, ny=14, nx=12, dz=50.0, d=1000.0) -> Geometry:
    """An ice shelf over a flat bed: open water in the south, ice deepening to a grounding line
    along the north wall, rock on the east and west edges."""
    zf = -dz * np.arange(nz + 1)
    yc = d * (np.arange(ny) + 0.5)
    xc = d * (np.arange(nx) + 0.5)
    ceiling = np.where(yc < 3000, 0.0, -60 - (yc - 3000) / 9500 * 270)
    floor = -380.0
    top = np.minimum(zf[:-1, None], ceiling[None, :])
    bottom = np.maximum(zf[1:, None], floor)
    fraction = np.clip((top - bottom) / dz, 0, 1)
    hfac = np.repeat(fraction[:, :, None], nx, axis=2)
    hfac[:, yc > 12500, :] = 0
    hfac[:, :, (xc < 1000) | (xc > 11000)] = 0
    ds = make_dataset(shape=hfac.shape, spacing=(dz, d, d), hfac_c=hfac)
    return Geometry(CGrid.from_dataset(ds))


@pytest.fixture(scope="module")
def geometry() -> Geometry:
    return shelf_geometry()


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def assert_rollouts_equal(a: Rollouts, b: Rollouts) -> None:
    for f in fields(Rollouts):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape, f.name
            assert np.array_equal(x, y, equal_nan=np.issubdtype(x.dtype, np.floating)), f.name
        else:
            assert x == y, f.name


# ---------------------------------------------------------------------- Wilson interval
@pytest.mark.parametrize("k, n, low, high", [
    # by hand: z = 1.959964, centre = (p + z²/2n)/(1 + z²/n), half = z/(1+z²/n)·√(p(1−p)/n + z²/4n²)
    (5, 10, 0.2365930905, 0.7634069095),
    (0, 10, 0.0, 0.2775327999),
    (10, 10, 0.7224672001, 1.0),
    (169, 500, 0.2979130, 0.3805573),  # the paper's uncontrolled 33.8 % of 500
])
def test_wilson_interval_hand_values(k, n, low, high):
    got = wilson_interval(k, n)
    assert got == pytest.approx((low, high), abs=1e-6)


def test_wilson_interval_rejects_bad_counts():
    with pytest.raises(ValueError, match="n must be at least 1"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(4, 3)


# ---------------------------------------------------------------------- summaries
def test_summary_of_hand_built_rollouts():
    nan = np.nan
    batch = make_rollouts("mdp", [R, R, S, R, G, T, T, R], [10, 20, nan, 40, nan, nan, nan, 30],
                          energy_j=[1000, 2000, 3000, 4000, 5000, 6000, 7000, 8000])
    s = summarise(batch)
    assert s["n"] == 8
    assert s["counts"] == {"running": 0, "reached": 4, "swept": 1, "grounded": 1, "timeout": 2}
    assert s["reached_fraction"] == 0.5
    assert s["swept_fraction"] == 0.125 and s["grounded_fraction"] == 0.125
    assert s["timeout_fraction"] == 0.25
    assert s["median_time_h"] == pytest.approx(25.0)
    # deviations from the mean 25 h: -15, -5, 15, 5 -> sample variance 500 / 3
    assert s["std_time_h"] == pytest.approx(math.sqrt(500 / 3))
    assert s["mean_energy_kj"] == pytest.approx(4.5)
    assert s["reached_ci95"] == pytest.approx(list(wilson_interval(4, 8)))
    assert type(s["median_time_h"]) is float and type(s["reached_ci95"][0]) is float
    json.dumps(s, allow_nan=False)


def test_summary_is_none_where_undefined():
    nothing = summarise(make_rollouts("uncontrolled", [S, G, T], [np.nan] * 3))
    assert nothing["reached_fraction"] == 0.0
    assert nothing["median_time_h"] is None and nothing["std_time_h"] is None
    assert nothing["reached_ci95"][0] == 0.0
    one = summarise(make_rollouts("qmdp", [R, S], [12.0, np.nan]))
    assert one["median_time_h"] == 12.0 and one["std_time_h"] is None
    empty = summarise(make_rollouts("mdp", [], []))
    assert empty["n"] == 0
    for key in ("reached_fraction", "reached_ci95", "median_time_h", "std_time_h",
                "swept_fraction", "mean_energy_kj"):
        assert empty[key] is None, key
    json.dumps([nothing, one, empty], allow_nan=False)


def test_summary_rejects_inconsistent_records():
    with pytest.raises(ValueError, match="REACHED without a finite arrival_time_s"):
        summarise(make_rollouts("mdp", [R, R], [1.0, np.nan]))
    bad = make_rollouts("mdp", [R], [1.0])
    bad.status[:] = 9
    with pytest.raises(ValueError, match="status codes"):
        summarise(bad)
    with pytest.raises(ValueError, match="appears twice"):
        summarise_all([make_rollouts("mdp", [R], [1.0]), make_rollouts("mdp", [S], [np.nan])])


# ---------------------------------------------------------------------- results.json, tables
@pytest.fixture
def four_policies() -> dict[str, Rollouts]:
    nan = np.nan
    return {
        "uncontrolled": make_rollouts("uncontrolled", [S, G, T, R], [nan, nan, nan, 700], seed=1),
        "depth_fraction": make_rollouts("depth_fraction", [R, R, G], [800, 900, nan], seed=2),
        "mdp": make_rollouts("mdp", [R, R, R, S], [500, 510, 530, nan], seed=3,
                             diagnostics={"integrator": "rk4", "internal_step_s": 600.0}),
        "qmdp": make_rollouts("qmdp", [S, S], [nan, nan], seed=4),
    }


def test_results_json_round_trip(tmp_path, four_policies):
    parameters = {"experiment": {"rollouts": np.int64(4), "horizon_days": np.float64(90.0),
                                 "policies": ("uncontrolled", "mdp")},
                  "region": {"zmin": -np.inf}, "source": tmp_path / "data"}
    timings = {"plan": 1.5, "simulate": np.float32(2.25)}
    path = write_results(tmp_path / "results.json", four_policies, parameters=parameters,
                         timings_s=timings)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    document = read_results(path)
    assert list(document["policies"]) == ["uncontrolled", "depth_fraction", "mdp", "qmdp"]
    assert document["policies"] == json.loads(json.dumps(summarise_all(four_policies)))
    assert document["policies"]["qmdp"]["median_time_h"] is None
    assert document["policies"]["mdp"]["diagnostics"] == {"integrator": "rk4",
                                                          "internal_step_s": 600.0}
    assert document["parameters"] == {
        "experiment": {"rollouts": 4, "horizon_days": 90.0, "policies": ["uncontrolled", "mdp"]},
        "region": {"zmin": None}, "source": str(tmp_path / "data")}
    assert document["timings_s"] == {"plan": 1.5, "simulate": 2.25}
    (tmp_path / "other.json").write_text('{"policies": {}}')
    with pytest.raises(ValueError, match="not an icenav results file"):
        read_results(tmp_path / "other.json")


def test_csv_and_text_table(tmp_path, four_policies):
    summaries = summarise_all(four_policies)
    rows = list(csv.DictReader(io.StringIO(table_csv(summaries))))
    assert [r["policy"] for r in rows] == list(four_policies)
    mdp = rows[2]
    assert mdp["n"] == "4" and mdp["reached"] == "3" and mdp["swept"] == "1"
    assert float(mdp["reached_fraction"]) == 0.75
    assert float(mdp["median_time_h"]) == 510.0
    assert float(mdp["std_time_h"]) == pytest.approx(np.std([500, 510, 530], ddof=1))
    low, high = wilson_interval(3, 4)
    assert float(mdp["reached_ci95_low"]) == low and float(mdp["reached_ci95_high"]) == high
    assert rows[3]["median_time_h"] == "" and rows[3]["std_time_h"] == ""
    assert rows[0]["std_time_h"] == ""  # one vehicle reached: no std
    text = format_table(summaries)
    lines = text.splitlines()
    assert lines[0].split()[:3] == ["Policy", "n", "Reached"]
    assert any(line.startswith("MDP") and "75.0%" in line and "510" in line for line in lines)
    assert any(line.startswith("Const. depth fraction") and "66.7%" in line for line in lines)
    assert any(line.startswith("QMDP") and "—" in line for line in lines)
    txt, csv_path = write_table(tmp_path, summaries)
    assert txt.read_text() == text and csv_path.read_text() == table_csv(summaries)


def test_the_oracle_block_and_the_regret_columns(tmp_path):
    """The oracle's block of results.json (estimate and flown plan) and each policy's regret,
    in the JSON, the text table and the CSV."""
    nan = np.nan
    batches = {"depth_fraction": make_rollouts("depth_fraction", [R, G, R, T],
                                               [300, nan, 90, nan], seed=1),
               "mdp": make_rollouts("mdp", [R, R, R, G], [200, 110, 60, nan], seed=2)}
    hour = 3600.0
    oracle = oracle_summary(OracleArrivals(
        arrival_time_s=np.array([100.0, 100.0, 50.0, nan]) * hour,
        flown_arrival_time_s=np.array([110.0, nan, 50.0, nan]) * hour,
        resolution={"stride_xy_m": 1000.0, "stride_z_m": 25.0, "decision_period_s": 4 * hour,
                    "states": 10, "time_slots": 5}, seconds=1.5))
    assert oracle["reached_fraction"] == 0.75 and oracle["median_time_h"] == 100.0
    assert oracle["arrival_time_h"] == [100.0, 100.0, 50.0, None]
    assert oracle["flown"]["reached_fraction"] == 0.5
    assert oracle["flown"]["time_ratio_median"] == pytest.approx(np.median([1.1, 1.0]))
    path = write_results(tmp_path / "results.json", batches, parameters={}, timings_s={},
                         oracle=oracle)
    document = read_results(path)
    assert document["oracle"] == json.loads(json.dumps(oracle))
    mdp = document["policies"]["mdp"]["regret"]
    assert mdp["missed_fraction"] == 0.0 and mdp["beats_oracle"] == 0
    assert mdp["time_ratio_median"] == pytest.approx(np.median([2.0, 1.1, 1.2]))
    follower = document["policies"]["depth_fraction"]["regret"]
    assert follower["missed_fraction"] == 0.25  # vehicle 1: the oracle delivers it
    summaries = with_regret(summarise_all(batches), batches, document["oracle"])
    assert summaries == document["policies"]
    lines = format_table(summaries, document["oracle"]).splitlines()
    assert lines[0].split()[-2:] == ["Missed", "T/oracle"]
    assert any(line.startswith("MDP") and line.split()[-2:] == ["0.0%", "1.20"]
               for line in lines)
    assert "Clairvoyant oracle: reaches 75.0%" in lines[4]
    assert "flown in the simulator reaches 50.0%, median 80 h" in lines[5]
    rows = list(csv.DictReader(io.StringIO(table_csv(summaries))))
    assert float(rows[0]["missed_fraction"]) == 0.25 and float(rows[1]["time_ratio_median"]) \
        == pytest.approx(1.2)
    assert "Missed" not in format_table(summarise_all(batches))  # no oracle, no columns


# ---------------------------------------------------------------------- atomic writes
def test_atomic_store_replaces_a_directory_store_whole_or_not_at_all(tmp_path):
    """A directory store (as Zarr writes one) replaces the old one only when complete; a
    failed write leaves the old store and no temporary behind."""
    from icenav.atomic import atomic_store

    target = tmp_path / "record.zarr"
    target.mkdir()
    (target / "old").write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_store(target) as temporary:
            temporary.mkdir()
            (temporary / "half").write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == [target] and (target / "old").read_text() == "old"
    with atomic_store(target) as temporary:
        temporary.mkdir()
        (temporary / "new").write_text("new")
    assert list(tmp_path.iterdir()) == [target]
    assert [p.name for p in target.iterdir()] == ["new"]


def test_atomic_write_leaves_nothing_when_the_writer_raises(tmp_path):
    target = tmp_path / "results.json"
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(target) as temporary:
            temporary.write_text('{"partial": ')
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as temporary:
            temporary.write_text("new but truncated")
            raise RuntimeError("boom")
    assert target.read_text() == "old" and list(tmp_path.iterdir()) == [target]
    write_text(target, "new")
    assert target.read_text() == "new" and list(tmp_path.iterdir()) == [target]
    with atomic_path(tmp_path / "figure.png") as temporary:
        assert temporary.parent == tmp_path and temporary.suffix == ".png"
        temporary.write_bytes(b"png")
    assert (tmp_path / "figure.png").read_bytes() == b"png"
    with pytest.raises(FileNotFoundError, match="nothing was written"):
        with atomic_path(tmp_path / "never.txt"):
            pass
    with pytest.raises(FileNotFoundError, match="does not exist"):
        with atomic_path(tmp_path / "missing" / "x.txt"):
            pass


# ---------------------------------------------------------------------- CF trajectories
def test_trajectory_file_is_cf_and_round_trips_exactly(tmp_path, four_policies, geometry):
    four_policies["mdp"] = make_rollouts("mdp", [R, S, T], [400, np.nan, np.nan], n_obs=9,
                                         seed=7, diagnostics={"controller_fallbacks": 3})
    regions = [Region(name="grounding zone", reward=100.0, box=(0, 1e5, 9000, 1e5))]
    parameters = {"seed": 0, "rollouts": 4, "horizon_days": 90.0}
    path = write_trajectories(tmp_path / "trajectories.nc", four_policies,
                              parameters=parameters, grid=geometry.grid, regions=regions)
    with netCDF4.Dataset(path) as ds:
        assert ds.Conventions == "CF-1.8" and ds.featureType == "trajectory"
        assert ds.dimensions["trajectory"].size == 4 + 3 + 3 + 2
        assert ds.dimensions["obs"].size == 9
        assert ds["trajectory"].cf_role == "trajectory_id"
        assert ds["trajectory"].dimensions == ("trajectory",)
        outcome = ds["outcome"]
        assert list(outcome.flag_values) == [int(o) for o in Outcome]
        assert outcome.flag_meanings.split() == [OUTCOME_MEANINGS[o] for o in Outcome]
        assert outcome.flag_meanings.split() == ["running", "reached", "swept", "grounded",
                                                 "timeout"]
        assert ds["policy"].flag_meanings.split() == list(four_policies)
        assert list(ds["policy"].flag_values) == [0, 1, 2, 3]
        assert ds["region_index"].flag_meanings.split() == ["none", "grounding_zone"]
        for name in ("x", "y", "z", "time"):
            assert ds[name].dimensions == ("trajectory", "obs")
            assert ds[name].units
            assert ds[name].standard_name
        assert ds["z"].positive == "up"
        assert ds["time"].units.startswith("seconds since ")
        assert ds["time_since_release"].units == "s"
        assert ds["target_z"].coordinates == "time y x z"
        assert "lon" not in ds.variables  # Cartesian grid
        assert json.loads(ds.icenav_parameters) == parameters
        x = ds["x"][...]
        assert np.ma.is_masked(x)  # NaN fill after each rollout's end
    assert read_trajectory_parameters(path) == parameters
    back = read_trajectories(path)
    assert list(back) == list(four_policies)
    for name, batch in four_policies.items():
        assert_rollouts_equal(back[name], batch)
    with xr.open_dataset(path) as ds:  # CF decoding by a generic reader
        assert ds["time"].dtype.kind == "M"
        elapsed = (ds["time"] - ds["release_time"]).values / np.timedelta64(1, "s")
        np.testing.assert_allclose(elapsed, ds["time_since_release"].values, atol=1e-3)


def test_trajectory_file_covers_every_rollouts_field():
    from icenav.report.trajectories import _PER_RECORD, _PER_VEHICLE

    assert {f.name for f in fields(Rollouts)} == {"policy", "diagnostics", *_PER_VEHICLE,
                                                  *_PER_RECORD}


def test_a_trajectory_file_without_estimates_reads_with_none_recorded(tmp_path, monkeypatch):
    """Files written before the estimates were recorded lack estimate_x/estimate_y: they read,
    checksum included, with NaN estimates."""
    from icenav.report import trajectories

    batch = make_rollouts("qmdp", [R, S, T], [100.0, np.nan, np.nan], seed=4)
    older = tuple(v for v in trajectories.VARIABLES if not v.name.startswith("estimate_"))
    monkeypatch.setattr(trajectories, "VARIABLES", older)
    path = write_trajectories(tmp_path / "older.nc", [batch])
    monkeypatch.undo()
    with netCDF4.Dataset(path) as nc:
        assert "estimate_x" not in nc.variables and nc.icenav_checksum
    back = read_trajectories(path)["qmdp"]
    assert np.isnan(back.track_estimate_x).all() and np.isnan(back.track_estimate_y).all()
    np.testing.assert_array_equal(back.track_x, batch.track_x)
    assert summarise(back)["estimate_error_m"] is None


def test_estimate_error_summary_by_hand():
    """Two vehicles, three decisions: errors 3, 4, 5 m and 0, 0 (its last decision NaN: no
    command); the second vehicle was lost, last steered with error 0."""
    batch = make_rollouts("qmdp", [R, S], [10.0, np.nan], n_obs=4, seed=1)
    batch.track_time_s[:] = [0.0, 3600.0, 7200.0, 9000.0]
    batch.track_x[:] = 0.0
    batch.track_y[:] = 0.0
    batch.track_estimate_x[:] = [[3.0, 0.0, 3.0, np.nan], [0.0, 0.0, np.nan, np.nan]]
    batch.track_estimate_y[:] = [[0.0, 4.0, 4.0, np.nan], [0.0, 0.0, np.nan, np.nan]]
    errors = summarise(batch)["estimate_error_m"]
    assert errors["median"] == 3.0 and errors["p90"] == pytest.approx(4.6)
    assert errors["median_at_loss"] == 0.0
    fig = figure_estimate_errors([batch])
    (line,) = fig.axes[0].get_lines()
    np.testing.assert_allclose(line.get_xdata(), [0.0, 1 / 24, 2 / 24])
    np.testing.assert_allclose(line.get_ydata(), [1.5, 2.0, 5.0])


def test_trajectories_on_a_spherical_grid_carry_lon_lat(tmp_path):
    ds = make_dataset(shape=(4, 6, 8), spacing=(50.0, 0.02, 0.05), origin=(-100.8, -75.2),
                      attrs={"icenav_geometry": "sphericalpolar"})
    grid = CGrid.from_dataset(ds)
    batch = make_rollouts("mdp", [R, S], [100.0, np.nan], seed=3)
    path = write_trajectories(tmp_path / "t.nc", [batch], grid=grid)
    with netCDF4.Dataset(path) as nc:
        nc.set_auto_mask(False)
        lon, lat = grid.to_native(batch.track_x, batch.track_y)
        np.testing.assert_array_equal(nc["lon"][...], lon)
        np.testing.assert_array_equal(nc["lat"][...], lat)
        assert nc["lon"].units == "degrees_east" and nc["lat"].standard_name == "latitude"
        assert nc["target_z"].coordinates == "time lat lon z y x"
    assert_rollouts_equal(read_trajectories(path)["mdp"], batch)


def test_trajectory_writer_rejects_bad_batches(tmp_path):
    batch = make_rollouts("my policy", [R], [1.0])
    with pytest.raises(ValueError, match="CF flag meaning"):
        write_trajectories(tmp_path / "t.nc", [batch])
    batch = make_rollouts("mdp", [R, S], [1.0, np.nan])
    batch.track_z = batch.track_z[:, :-1]
    with pytest.raises(ValueError, match="track_z has shape"):
        write_trajectories(tmp_path / "t.nc", [batch])
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------------- depth-change colouring
def test_depth_change_class():
    dz = np.array([-10.0, -2.51, -2.5, -1.0, 0.0, 1.0, 2.5, 2.51, 30.0, np.nan])
    np.testing.assert_array_equal(depth_change_class(dz, 2.5),
                                  [-1, -1, 0, 0, 0, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(depth_change_class(dz, 0.0),
                                  [-1, -1, -1, -1, 0, 1, 1, 1, 1, 0])
    with pytest.raises(ValueError, match="tolerance_m"):
        depth_change_class(dz, -1.0)


def test_trajectory_segments_by_hand():
    nan = np.nan
    batch = make_rollouts("mdp", [R, S], [1.0, nan], n_obs=4)
    batch.track_x = np.array([[0.0, 1.0, 2.0, 3.0], [10.0, 11.0, nan, nan]])
    batch.track_y = np.array([[0.0, 0.0, 1.0, 1.0], [5.0, 6.0, nan, nan]])
    batch.track_z = np.array([[-100.0, -90.0, -90.0, -120.0], [-50.0, -50.5, nan, nan]])
    xy, dz = trajectory_segments(batch, max_segments=None)
    np.testing.assert_array_equal(xy, [[[0, 0], [1, 0]], [[1, 0], [2, 1]], [[2, 1], [3, 1]],
                                       [[10, 5], [11, 6]]])
    np.testing.assert_array_equal(dz, [10.0, 0.0, -30.0, -0.5])
    np.testing.assert_array_equal(depth_change_class(dz), [1, 0, -1, 0])


def test_trajectory_segments_thinning_keeps_final_positions():
    n_obs = 11
    batch = make_rollouts("mdp", [R, S, T], [1.0, np.nan, np.nan], n_obs=n_obs)
    ends = np.array([11, 8, 1])  # valid records per vehicle
    valid = np.arange(n_obs)[None, :] < ends[:, None]
    k = np.arange(n_obs, dtype=np.float64)
    batch.track_x = np.where(valid, k[None, :] + 100 * np.arange(3)[:, None], np.nan)
    batch.track_y = np.where(valid, 0.0, np.nan)
    batch.track_z = np.where(valid, -k[None, :] ** 2, np.nan)
    # 17 pairs on 2 moving vehicles, room for 9 - 2 -> every ceil(17 / 7) = 3rd record
    xy, dz = trajectory_segments(batch, max_segments=9)
    assert len(dz) <= 9
    # vehicle 0 keeps records 0, 3, 6, 9 and its final 10; vehicle 1 keeps 0, 3, 6 and final 7
    np.testing.assert_array_equal(xy[:, 0, 0], [0, 3, 6, 9, 100, 103, 106])
    np.testing.assert_array_equal(xy[:, 1, 0], [3, 6, 9, 10, 103, 106, 107])
    np.testing.assert_array_equal(dz, [-9, -27, -45, -19, -9, -27, -13])


def test_region_footprint_and_nearest_level(geometry):
    g = geometry.grid
    box = Region(name="box", reward=1.0, box=(3000.0, 6000.0, 4000.0, 8000.0))
    footprint = region_footprint(geometry, box)
    yy, xx = np.meshgrid(g.yc, g.xc, indexing="ij")
    expected = ((xx >= 3000) & (xx <= 6000) & (yy >= 4000) & (yy <= 8000))
    np.testing.assert_array_equal(footprint, expected)
    assert nearest_level([-0.0, -25.0, -50.0], -30.0) == 1
    assert nearest_level([-0.0, -25.0, -50.0], -62.0) == 2
    with pytest.raises(ValueError, match="outside the lattice levels"):
        nearest_level([-0.0, -25.0, -50.0], -80.0)


# ---------------------------------------------------------------------- figures
def test_trajectory_and_histogram_figures(tmp_path, four_policies, geometry):
    regions = [grounding_zone(geometry, 3.0, 100.0)]
    fig = figure_trajectories(four_policies, geometry, regions=regions)
    assert [ax.get_title() for ax in fig.axes[:4]] == [
        "Uncontrolled: 25.0% reached (n = 4)", "Const. depth fraction: 66.7% reached (n = 3)",
        "MDP: 75.0% reached (n = 4)", "QMDP: 0.0% reached (n = 2)"]
    assert fig.axes[2].get_xlabel() == "x [km]" and fig.axes[0].get_ylabel() == "y [km]"
    width, height = fig.get_size_inches()
    paths = write_figures(tmp_path, four_policies, geometry, regions=regions, dpi=100)
    assert png_size(paths["trajectories"]) == (round(width * 100), round(height * 100))
    for name in ("trajectories", "arrival_times", "estimate_errors"):
        assert paths[name] == tmp_path / f"{name}.png" and paths[name].stat().st_size > 10_000
    bare = figure_trajectories(four_policies, None)  # no cavity at hand: tracks alone
    assert bare.axes[0].get_xlim()[0] < 6.0 < bare.axes[0].get_xlim()[1]
    assert png_size(save_figure(bare, tmp_path / "bare.png", dpi=60))[0] > 0
    hist = figure_arrival_times(four_policies)
    assert [ax.get_title() for ax in hist.axes] == [
        "Uncontrolled", "Const. depth fraction", "MDP", "QMDP"]
    counts = [sum(p.get_height() for p in ax.patches) for ax in hist.axes]
    assert counts == [1, 2, 3, 0]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def _hand_built_store(geometry):
    from icenav.planning.lattice import Lattice, NodeKind
    from icenav.planning.store import PolicyStore

    x = np.arange(500.0, 12000.0, 1000.0)
    y = np.arange(500.0, 13000.0, 1000.0)
    z = np.array([-100.0, -150.0, -200.0])
    zz, yy, xx = np.meshgrid(z, y, x, indexing="ij")
    kind = np.where(geometry.navigable(xx, yy, zz), NodeKind.STATE, NodeKind.OUTSIDE)
    lattice = Lattice(x=x, y=y, z=z, kind=kind, region=np.full(kind.shape, -1),
                      region_names=(), region_rewards=np.zeros(0), region_descriptions=(),
                      stride_z_m=50.0, depth_rating_m=2000.0)
    px, py, pz = lattice.state_positions()
    n = lattice.n_states
    action = np.arange(n) % 3
    q = np.zeros((n, 3))
    return PolicyStore(lattice=lattice, value=py / 1000.0, q=q, action=action,
                       failure_penalty=-100.0, discount=0.99, parameters={}, solver={},
                       residuals=np.zeros(1)), (px, py, pz, action)


def test_value_and_policy_maps(tmp_path, geometry):
    store, (px, py, pz, action) = _hand_built_store(geometry)
    x, y, z, value, change = lattice_maps(store)
    i = np.searchsorted(x, px)
    j = np.searchsorted(y, py)
    k = np.searchsorted(-z, -pz)
    np.testing.assert_array_equal(value[k, j, i], py / 1000.0)
    np.testing.assert_array_equal(change[k, j, i], z[action] - pz)
    assert np.isfinite(value).sum() == store.lattice.n_states
    assert np.isnan(change[~np.isfinite(value)]).all()
    fig = figure_policy_map(x, y, z, change, z_m=-160.0, cavity=geometry, start_xy=(6000, 1500))
    assert fig.axes[0].get_title() == "Policy: depth change a* − z at z = -150 m"
    ticks = [t.get_text() for t in fig.axes[1].get_yticklabels()]
    assert ticks == ["-50", "+0", "+50"]
    fig = figure_value_map(x, y, z, value, z_m=-100.0)
    width, height = fig.get_size_inches()
    assert png_size(save_figure(fig, tmp_path / "v.png", dpi=120)) == (round(width * 120),
                                                                        round(height * 120))
    with pytest.raises(ValueError, match=r"expected \(nz, ny, nx\)"):
        figure_value_map(x, y, z, value[:, :-1], z_m=-100.0)
    paths = write_policy_maps(tmp_path, store, geometry, dpi=100)
    for name in ("value_map", "policy_map"):
        assert paths[name].stat().st_size > 10_000
