"""MITgcm's mnc NetCDF output (one file per tile, in ``mnc_*`` folders, several snapshots per
state file): an mnc copy of real output reads to the cavity its global MDS files give, lazily,
and damaged sets are named. The copy is written here from ../shared/data/piglike
(``support.write_mnc_copy``) at daily iterations, where velocities and tracers coincide."""

from __future__ import annotations

import shutil
import time

import dask
import numpy as np
import pytest
from support import copy_run, write_mnc_copy

from icenav.errors import CavityDataError
from icenav.ocean.mitgcm import mitgcm_record_files, open_mitgcm, read_mitgcm_dataset

DT = 300.0
SETS = [[77760, 78048], [78336], [78624]]  # three state sets: the first holds two snapshots
ITERS = [it for its in SETS for it in its]


@pytest.fixture(scope="module")
def global_run(piglike_dir, tmp_path_factory):
    return copy_run(piglike_dir, tmp_path_factory.mktemp("global") / "run", ITERS)


@pytest.fixture(scope="module")
def mnc_template(global_run, tmp_path_factory):
    return write_mnc_copy(global_run, tmp_path_factory.mktemp("mnc") / "run", SETS, 2, 5, DT)


@pytest.fixture
def mnc_run(mnc_template, tmp_path):
    """A fresh copy of the mnc run, to break."""
    return shutil.copytree(mnc_template, tmp_path / "run")


def test_an_mnc_copy_gives_the_cavity_of_the_global_files(global_run, mnc_template):
    whole = read_mitgcm_dataset(global_run, delta_t=DT)
    mnc = read_mitgcm_dataset(mnc_template)  # the times are in the files
    assert set(mnc.variables) == set(whole.variables)
    for name, variable in whole.variables.items():
        other = mnc[name]
        assert other.dims == variable.dims and other.dtype == variable.dtype, name
        np.testing.assert_array_equal(other.values, variable.values, err_msg=name)
    assert mnc.sizes["time"] == 4 and mnc["U"].chunks[0] == (1,) * 4  # a chunk a snapshot
    assert mnc.attrs["mitgcm_output"] == "mnc" and "mitgcm_delta_t" not in mnc.attrs
    assert {k: v for k, v in mnc.attrs.items() if not k.startswith(("mitgcm", "icenav_source"))} \
        == {k: v for k, v in whole.attrs.items() if not k.startswith(("mitgcm", "icenav_source"))}
    a, b = open_mitgcm(global_run, delta_t=DT), open_mitgcm(mnc_template)
    np.testing.assert_array_equal(b.geometry.ceiling, a.geometry.ceiling)
    rng = np.random.default_rng(1)
    x = rng.uniform(a.grid.xg[0], a.grid.x_east, 200)
    y = rng.uniform(a.grid.yg[0], a.grid.y_north, 200)
    z = rng.uniform(-400.0, 0.0, 200)
    t = rng.uniform(a.flow.times[0], a.flow.times[-1], 200)
    for left, right in zip(a.flow.velocity(x, y, z, t), b.flow.velocity(x, y, z, t),
                           strict=True):
        np.testing.assert_array_equal(right, left)


def test_a_subset_of_iterations_is_read(mnc_template):
    assert list(read_mitgcm_dataset(mnc_template, iters=[78048, 78336])["iter"]) == \
        [78048, 78336]
    with pytest.raises(CavityDataError, match=r"no mnc snapshot at requested iteration.*77832"):
        read_mitgcm_dataset(mnc_template, iters=[77832])


def test_each_snapshot_is_fingerprinted_by_its_state_files(mnc_run):
    ds = read_mitgcm_dataset(mnc_run)
    files = mitgcm_record_files(mnc_run, ds)
    assert [len(f) for f in files.snapshots] == [10, 10, 10, 10]
    assert {p.name for p in files.snapshots[2]} >= {"state.0000078336.t001.nc",
                                                    "state.0000078336.t010.nc"}
    assert "grid.t007.nc" in {p.name for p in files.shared}
    before = open_mitgcm(mnc_run).manifest
    path = mnc_run / "mnc_0004" / "state.0000078336.t004.nc"
    path.write_bytes(path.read_bytes()[:-4] + b"\x3f\x80\x00\x00")  # the last value: 1.0
    changed = [name for name, digest in open_mitgcm(mnc_run).manifest.items()
               if before[name] != digest]
    assert changed == ["mnc_0004/state.0000078336.t004.nc"]


@pytest.mark.fault("damaged NetCDF/Zarr")
def test_a_lost_tile_file_is_named(mnc_run):
    (mnc_run / "mnc_0003" / "state.0000077760.t003.nc").unlink()
    with pytest.raises(CavityDataError, match=r"state\.0000077760\.t001\.nc .*missing: \[3\]"):
        read_mitgcm_dataset(mnc_run)


@pytest.mark.fault("damaged NetCDF/Zarr")
def test_a_lost_state_set_is_named(mnc_run):
    for path in mnc_run.glob("mnc_*/state.0000078336.*"):
        path.unlink()
    with pytest.raises(CavityDataError, match=r"state\.0000078336\.t\*\.nc: missing .*every "
                                              r"288 iterations"):
        read_mitgcm_dataset(mnc_run)


@pytest.mark.fault("damaged NetCDF/Zarr")
def test_a_corrupt_tile_file_is_named(mnc_run):
    path = mnc_run / "mnc_0002" / "grid.t002.nc"
    path.write_bytes(b"CDF\x09" + path.read_bytes()[4:64])
    with pytest.raises(CavityDataError, match=r"cannot read the mnc NetCDF files grid\.t001"):
        read_mitgcm_dataset(mnc_run)


@pytest.mark.fault("damaged NetCDF/Zarr")
def test_state_files_without_velocities_are_named(mnc_run, tmp_path):
    import xarray as xr

    for path in mnc_run.glob("mnc_*/state.0000078336.*"):
        with xr.open_dataset(path, engine="scipy") as ds:
            stripped = ds.drop_vars("W").load()
        stripped.to_netcdf(path, format="NETCDF3_64BIT", engine="scipy", unlimited_dims=["T"])
    with pytest.raises(CavityDataError, match=r"state\.0000078336\.t001\.nc: mnc state "
                                              r"variable\(s\) W missing"):
        read_mitgcm_dataset(mnc_run)


def test_tile_sets_are_opened_one_thread_at_a_time(mnc_template, monkeypatch):
    """dask reads the snapshots on a thread pool; opening a tile set parses numpy dtype strings
    with ``ast``, which CPython 3.11 cannot do in two threads at once (python/cpython#106905)."""
    import icenav.ocean.mitgcm as mitgcm

    inside, most = [0], [0]
    opener = mitgcm.mnc_files

    def counting_opener(pattern):
        inside[0] += 1
        most[0] = max(most[0], inside[0])
        try:
            time.sleep(0.02)  # long enough for the other threads to arrive
            return opener(pattern)
        finally:
            inside[0] -= 1

    monkeypatch.setattr(mitgcm, "mnc_files", counting_opener)
    record = read_mitgcm_dataset(mnc_template)
    with dask.config.set(scheduler="threads", num_workers=4):
        u = record["U"].values
    assert most[0] == 1 and u.shape[0] == 4
