"""The fingerprint of a whole record: every file hashed in full, cached by size, mtime and inode
(no data read the second time), a quickly rewritten file never trusted from the cache; a change
of any one snapshot in place changes the fingerprint, a time window depends on its own snapshots
only, and a rerun into the same output folder says which files changed and samples again."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import zarr
from support import copy_run

from icenav import app
from icenav.config import DataConfig, Mission, PlannerConfig
from icenav.errors import CavityDataError
from icenav.ocean import fingerprint
from icenav.ocean.analytic import make_dataset
from icenav.ocean.files import open_cavity, save_dataset
from icenav.ocean.fingerprint import RACY_S, RecordFiles, file_digests
from icenav.ocean.mitgcm import open_mitgcm

PIG_DT = 300.0
PIG_ITERS = [77760, 77832, 77904]
HOUR_AGO_NS = time.time_ns() - 3600 * 10**9

pytestmark = pytest.mark.fault("changed data")


@pytest.fixture
def hashed(monkeypatch) -> list[Path]:
    """The files whose content was read to hash them, in order."""
    calls: list[Path] = []
    original = fingerprint._hash_file

    def counting(path, bar):
        calls.append(path)
        return original(path, bar)

    monkeypatch.setattr(fingerprint, "_hash_file", counting)
    return calls


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ICENAV_CACHE_DIR", str(tmp_path / "user-cache"))


def age(*paths: Path) -> None:
    """Give files an old modification time, as files of a record written long ago."""
    for path in paths:
        os.utime(path, ns=(HOUR_AGO_NS, HOUR_AGO_NS))


def rewrite_one_value(path: Path, offset: int) -> None:
    """Change 4 bytes of ``path`` in place (same size)."""
    with open(path, "r+b") as handle:
        handle.seek(offset)
        old = handle.read(4)
        handle.seek(offset)
        handle.write(bytes(b ^ 0xFF for b in old))


# ----------------------------------------------------------------------------- file digests
def test_digests_are_the_sha256_of_the_content_and_cached_by_size_mtime_inode(tmp_path, hashed):
    import hashlib

    files = [tmp_path / f"f{k}.data" for k in range(3)]
    for k, path in enumerate(files):
        path.write_bytes(bytes(range(k, k + 50)) * 1000)
    age(*files)
    first = file_digests(files)
    assert first == {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in files}
    assert hashed == files
    hashed.clear()
    assert file_digests(files) == first and hashed == []  # nothing read the second time
    rewrite_one_value(files[1], 2000)  # same size, new mtime
    changed = file_digests(files)
    assert hashed == [files[1]] and changed[files[1]] != first[files[1]]
    assert changed[files[0]] == first[files[0]] and changed[files[2]] == first[files[2]]


def test_a_file_written_just_before_hashing_is_hashed_again(tmp_path, hashed):
    path = tmp_path / "fresh.data"
    path.write_bytes(b"\x00" * 4096)  # modified now: within RACY_S of the hashing
    assert time.time_ns() - path.stat().st_mtime_ns < RACY_S * 1e9
    first = file_digests([path])[path]
    mtime = path.stat().st_mtime_ns
    rewrite_one_value(path, 0)
    os.utime(path, ns=(mtime, mtime))  # same size and mtime: a second write in the same tick
    assert file_digests([path])[path] != first
    assert hashed == [path, path]


def test_an_unusable_cache_folder_only_costs_rehashing(tmp_path, monkeypatch, hashed):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    monkeypatch.setenv("ICENAV_CACHE_DIR", str(blocker))
    path = tmp_path / "a.data"
    path.write_bytes(b"abc" * 100)
    age(path)
    assert file_digests([path]) == file_digests([path])
    assert len(hashed) == 2


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(CavityDataError, match=r"gone\.data: cannot be read to fingerprint"):
        file_digests([tmp_path / "gone.data"])


def test_a_moved_record_keeps_its_fingerprint(tmp_path):
    ds = make_dataset(shape=(3, 4, 5), spacing=(10.0, 100.0, 100.0), times=np.arange(3) * 60.0,
                      u=lambda x, y, z, t: 0.01 + 1e-6 * t + 0 * x)
    first = save_dataset(ds, tmp_path / "a" / "cavity.nc")
    second = tmp_path / "b" / "cavity.nc"
    second.parent.mkdir()
    second.write_bytes(first.read_bytes())
    assert open_cavity(first).fingerprint == open_cavity(second).fingerprint


# ----------------------------------------------------------------------------- whole records
@pytest.mark.parametrize("suffix", [".nc", ".zarr"])
def test_changing_any_snapshot_of_a_cavity_file_changes_the_fingerprint(tmp_path, suffix):
    times = np.arange(5) * 3600.0
    ds = make_dataset(shape=(3, 4, 5), spacing=(10.0, 100.0, 100.0), times=times,
                      u=lambda x, y, z, t: 0.01 + 1e-7 * t + 0 * x)
    path = save_dataset(ds, tmp_path / f"cavity{suffix}")
    files = RecordFiles.tree(path).all()
    age(*files)
    before = open_cavity(path).fingerprint
    assert open_cavity(path).fingerprint == before
    for k in range(times.size):
        if suffix == ".nc":
            with netCDF4.Dataset(path, "r+") as nc:
                nc["U"][k, 1, 2, 2] = nc["U"][k, 1, 2, 2] + 1e-3
        else:
            array = zarr.open_array(path / "U", mode="r+")
            array[k, 1, 2, 2] = array[k, 1, 2, 2] + 1e-3
        after = open_cavity(path).fingerprint
        assert after != before, f"snapshot {k} changed in place, fingerprint kept"
        before = after


@pytest.fixture
def pig_copy(piglike_dir, tmp_path) -> Path:
    folder = copy_run(piglike_dir, tmp_path / "run", PIG_ITERS, prefixes=("U", "V", "W"))
    age(*folder.iterdir())
    return folder


@pytest.mark.parametrize("component", ["U", "V", "W"])
@pytest.mark.parametrize("snapshot", range(len(PIG_ITERS)))
def test_changing_one_mitgcm_snapshot_in_place_changes_exactly_what_depends_on_it(
        pig_copy, snapshot, component):
    def windows(cavity):
        return [cavity.time_window(k * 0.25, k * 0.25).fingerprint for k in range(3)]

    cavity = open_mitgcm(pig_copy, delta_t=PIG_DT)
    before, before_windows = cavity.fingerprint, windows(cavity)
    name = f"{component}.{PIG_ITERS[snapshot]:010d}.data"
    rewrite_one_value(pig_copy / name, 4 * 1234)
    changed = open_mitgcm(pig_copy, delta_t=PIG_DT)
    assert changed.fingerprint != before
    assert changed.manifest.keys() == cavity.manifest.keys()
    assert [k for k in changed.manifest if changed.manifest[k] != cavity.manifest[k]] == [name]
    after_windows = windows(changed)
    for k in range(3):  # a one-snapshot window depends on its own snapshot alone
        assert (after_windows[k] != before_windows[k]) == (k == snapshot)


def test_a_changed_grid_file_changes_the_fingerprint(pig_copy):
    before = open_mitgcm(pig_copy, delta_t=PIG_DT).fingerprint
    rewrite_one_value(pig_copy / "DXG.data", 8)
    assert open_mitgcm(pig_copy, delta_t=PIG_DT).fingerprint != before


@pytest.mark.slow
def test_a_rerun_after_a_snapshot_changed_says_which_and_samples_again(pig_copy, tmp_path,
                                                                      caplog):
    mission = Mission(data=DataConfig(path=str(pig_copy), delta_t_s=PIG_DT),
                      planner=PlannerConfig(stride_xy_m=6000.0, stride_z_m=90.0))
    out = tmp_path / "out"
    app.solve(mission, out, progress=False)
    caplog.set_level(logging.INFO, logger="icenav")
    app.solve(mission, out, progress=False)
    assert "flow statistics loaded from the stage cache" in caplog.text
    caplog.clear()
    path = pig_copy / "V.0000077832.data"
    values = np.fromfile(path, dtype=">f4")
    values[2000] += np.float32(1e-3)  # a plausible change of one value, in place
    with open(path, "r+b") as handle:
        handle.write(values.tobytes())
    app.solve(mission, out, progress=False)
    assert ("changed since the last run in this folder (1 file differ: V.0000077832.data)"
            in caplog.text)
    assert "flow statistics loaded from the stage cache" not in caplog.text
    assert len(list((out / "cache").glob("flowstats-*.nc"))) == 2
