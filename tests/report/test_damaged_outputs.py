"""``icenav report`` on a damaged or edited output folder: fault injection by category.

One tiny run is made once; each case copies its folder, damages one thing (a missing variable or
attribute, a renamed dimension, a wrong dtype or shape, an out-of-range or inconsistent code, a
NaN where a finite value is required, an unparsable attribute, a damaged file, an edited
``results.json``) and runs ``icenav report`` on the copy as a user would. Every damage must give
exit code 2 and a message naming the file and the variable or attribute, without a traceback,
and leave the copy's table and figures as they were; legitimate edits (an unrelated variable or
attribute added, a wider integer type) must still give exit 0 and the same table. The
subprocesses are the slow part: they run two at a time, at least one per category, and the other
cases call ``icenav.app.report`` in-process (an InputError is what the CLI reports with exit
code 2). Random byte corruption at a random offset is a property test.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import netCDF4
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from support import icenav, write_tiny_mission

from icenav.errors import InputError

#: Subprocesses and a tiny end-to-end run: part of the slow suite (``-m 'not slow'`` skips it).
#: One worker runs the module (``--dist loadgroup``): the reports fixture, 16 subprocesses, is
#: built once.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("damaged_outputs")]

TRAJECTORIES = "trajectories.nc"
#: The outputs ``report`` draws: a failed report must leave each as it was.
DRAWN = ("table.txt", "table.csv", "trajectories.png", "arrival_times.png",
         "estimate_errors.png", "value_map.png", "policy_map.png")


# ----------------------------------------------------------------------------- damage tools
def edit_nc(folder: Path, change: Callable[[netCDF4.Dataset], None]) -> None:
    """Apply ``change`` to the folder's trajectories.nc in place (append mode)."""
    with netCDF4.Dataset(folder / TRAJECTORIES, "a") as ds:
        ds.set_auto_mask(False)
        change(ds)


def rewrite_nc(folder: Path, *, drop: tuple[str, ...] = (), retype: dict | None = None,
               then: Callable[[netCDF4.Dataset], None] | None = None) -> None:
    """Rewrite trajectories.nc without the variables ``drop``, with the dtypes ``retype``
    (name: dtype), then apply ``then`` to the new file (netCDF4 cannot delete a variable)."""
    path = folder / TRAJECTORIES
    source = path.rename(folder / "original.nc.bak")
    with netCDF4.Dataset(source) as src, netCDF4.Dataset(path, "w") as dst:
        src.set_auto_mask(False)
        dst.setncatts({k: src.getncattr(k) for k in src.ncattrs()})
        for name, dim in src.dimensions.items():
            dst.createDimension(name, dim.size)
        for name, var in src.variables.items():
            if name in drop:
                continue
            dtype = np.dtype((retype or {}).get(name, var.dtype))
            fill = var.getncattr("_FillValue") if "_FillValue" in var.ncattrs() and \
                dtype.kind == "f" else None
            new = dst.createVariable(name, dtype, var.dimensions, fill_value=fill)
            new.setncatts({k: var.getncattr(k) for k in var.ncattrs() if k != "_FillValue"})
            new[...] = np.asarray(var[...]).astype(dtype)
        if then is not None:
            then(dst)
    source.unlink()


def set_values(name: str, index, value) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        def change(ds: netCDF4.Dataset) -> None:
            values = ds[name][...]
            values[index] = value
            ds[name][...] = values
        edit_nc(folder, change)
    return damage


def set_global(name: str, value: str | None) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        edit_nc(folder, lambda ds: ds.delncattr(name) if value is None
                else ds.setncattr(name, value))
    return damage


def edit_parameters(change: Callable[[dict], None]) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        def edit(ds: netCDF4.Dataset) -> None:
            parameters = json.loads(ds.getncattr("icenav_parameters"))
            change(parameters)
            ds.setncattr("icenav_parameters", json.dumps(parameters))
        edit_nc(folder, edit)
    return damage


def edit_results(change: Callable[[dict], object]) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        path = folder / "results.json"
        document = json.loads(path.read_text())
        path.write_text(json.dumps(change(document) or document))
    return damage


def truncate_to(fraction: float) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        path = folder / TRAJECTORIES
        path.write_bytes(path.read_bytes()[:int(fraction * path.stat().st_size)])
    return damage


def random_bytes(folder: Path) -> None:
    (folder / TRAJECTORIES).write_bytes(np.random.default_rng(0).bytes(40_000))


def replace_by_folder(folder: Path) -> None:
    (folder / TRAJECTORIES).unlink()
    (folder / TRAJECTORIES).mkdir()


def energy_on_obs(folder: Path) -> None:
    def add(ds: netCDF4.Dataset) -> None:
        ds.createVariable("energy", np.float64, ("obs",))[...] = 1.0
    rewrite_nc(folder, drop=("energy",), then=add)


def double_energy(ds: netCDF4.Dataset) -> None:
    ds["energy"][...] = 2.0 * ds["energy"][...]


def add_unrelated(ds: netCDF4.Dataset) -> None:
    ds.createVariable("salinity", np.float32, ("trajectory",))[...] = 34.5
    ds["salinity"].units = "1e-3"
    ds.setncattr("institution", "an ice-shelf lab")
    ds.setncattr("title", "edited title")
    ds["x"].setncattr("comment", "added by hand")


# ----------------------------------------------------------------------------- the cases
@dataclass(frozen=True)
class Damage:
    """One fault: its category, how to inflict it, and what the message must name."""

    name: str
    category: str
    damage: Callable[[Path], None]
    names: tuple[str, ...]  #: fragments the message must contain (the file, the object)
    cli: bool = True  #: run as ``icenav report`` (else in-process: the subprocesses are slow)


TRAJ = "trajectories.nc"
DAMAGES = [
    Damage("drop-outcome", "missing variable", lambda f: rewrite_nc(f, drop=("outcome",)),
           (TRAJ, "variable 'outcome' is missing")),
    Damage("drop-x", "missing variable", lambda f: rewrite_nc(f, drop=("x",)),
           (TRAJ, "variable 'x' is missing"), cli=False),
    Damage("drop-obs-per-policy", "missing attribute", set_global("icenav_obs_per_policy", None),
           (TRAJ, "'icenav_obs_per_policy'", "is missing")),
    Damage("drop-flag-values", "missing attribute",
           lambda f: edit_nc(f, lambda ds: ds["outcome"].delncattr("flag_values")),
           (TRAJ, "variable 'outcome'", "flag_values"), cli=False),
    Damage("rename-obs", "renamed dimension",
           lambda f: edit_nc(f, lambda ds: ds.renameDimension("obs", "records")),
           (TRAJ, "dimension 'obs' is missing")),
    Damage("outcome-float", "wrong dtype", lambda f: rewrite_nc(f, retype={"outcome": "f4"}),
           (TRAJ, "variable 'outcome' has dtype float32")),
    Damage("release-time-int", "wrong dtype",
           lambda f: rewrite_nc(f, retype={"release_time": "i8"}),
           (TRAJ, "variable 'release_time' has dtype int64"), cli=False),
    Damage("energy-on-obs", "wrong shape", energy_on_obs,
           (TRAJ, "variable 'energy' has dimensions ('obs',)")),
    Damage("outcome-9", "out-of-range code", set_values("outcome", 3, 9),
           (TRAJ, "variable 'outcome' holds 9", "flag_values")),
    Damage("policy-7", "out-of-range code", set_values("policy", 0, 7),
           (TRAJ, "variable 'policy' holds 7"), cli=False),
    Damage("timeout-to-reached", "inconsistent values", set_values("outcome", 0, 1),
           (TRAJ, "variable 'arrival_time'", "'reached'")),
    Damage("x-nan", "NaN where finite", set_values("x", (2, 1), np.nan),
           (TRAJ, "variable 'x' is nan at trajectory 2, obs 1")),
    Damage("energy-nan", "NaN where finite", set_values("energy", 5, np.nan),
           (TRAJ, "variable 'energy' is nan at trajectory 5"), cli=False),
    Damage("energy-doubled", "edited values", lambda f: edit_nc(f, double_energy),
           (TRAJ, "'icenav_checksum'", "does not match")),
    Damage("parameters-unparsable", "unparsable attribute",
           set_global("icenav_parameters", '{"data": {"source": '),
           (TRAJ, "'icenav_parameters'", "does not parse as JSON")),
    Damage("parameters-without-store", "unparsable attribute",
           edit_parameters(lambda p: p.pop("policy_store")),
           (TRAJ, "'icenav_parameters'", "policy_store.path"), cli=False),
    Damage("obs-per-policy-wrong", "unparsable attribute",
           set_global("icenav_obs_per_policy", '{"mdp": 7}'),
           (TRAJ, "'icenav_obs_per_policy'"), cli=False),
    Damage("truncated", "damaged file", truncate_to(0.5), (TRAJ, "cannot be read")),
    Damage("zero-bytes", "damaged file", truncate_to(0.0), (TRAJ, "cannot be read"), cli=False),
    Damage("random-bytes", "damaged file", random_bytes, (TRAJ, "cannot be read")),
    Damage("a-folder", "damaged file", replace_by_folder, ("no trajectories.nc here",)),
    Damage("missing", "missing file", lambda f: (f / TRAJECTORIES).unlink(),
           ("no trajectories.nc here",)),
    Damage("results-truncated", "results.json damaged",
           lambda f: (f / "results.json").write_text('{"policies": {"mdp"'),
           ("results.json", "does not parse as JSON"), cli=False),
    Damage("results-counts-edited", "results.json damaged",
           edit_results(lambda d: d["policies"]["mdp"]["counts"].update(timeout=1)),
           ("results.json", "policies.mdp", "as the run's trajectories give")),
    Damage("oracle-times-cut", "results.json damaged",
           edit_results(lambda d: d["oracle"]["arrival_time_h"].__delitem__(-1)),
           ("results.json", "oracle.arrival_time_h", "one per vehicle"), cli=False),
    Damage("oracle-resolution-dropped", "results.json damaged",
           edit_results(lambda d: d["oracle"].__delitem__("resolution")),
           ("results.json", "oracle.resolution", "decision_period_s"), cli=False),
    Damage("oracle-flown-edited", "results.json damaged",
           edit_results(lambda d: d["oracle"]["flown"].update(median_time_h="soon")),
           ("results.json", "oracle.flown", "median_time_h"), cli=False),
]


def legitimate_edits(folder: Path) -> None:
    """Edits that keep the folder valid: an unrelated variable and attributes added, the title
    changed, ``outcome`` widened to int16."""
    rewrite_nc(folder, retype={"outcome": "i2"})
    edit_nc(folder, add_unrelated)


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished tiny run (its cavity the mission's synthetic one), with the oracle."""
    folder = tmp_path_factory.mktemp("damaged")
    write_tiny_mission(folder, "oracle = true\n")  # into the mission's last table, [experiment]
    result = icenav("run", "--config", "tiny.toml", "--out", str(folder / "finished"), "--quiet",
                    cwd=folder)
    assert result.returncode == 0, result.stderr
    return folder / "finished"


def drawn(folder: Path) -> dict[str, bytes | None]:
    """The content of each output ``report`` draws (None: absent)."""
    return {name: (folder / name).read_bytes() if (folder / name).is_file() else None
            for name in DRAWN}


def damaged_copy(finished: Path, name: str, damage: Callable[[Path], None]) -> Path:
    copy = finished.parent / name
    shutil.copytree(finished, copy)
    damage(copy)
    return copy


@pytest.fixture(scope="module")
def reports(finished) -> dict[str, tuple[subprocess.CompletedProcess, Path]]:
    """``icenav report`` on a damaged copy for every CLI case and the legitimate edits, two
    at a time."""
    copies = {d.name: damaged_copy(finished, d.name, d.damage) for d in DAMAGES if d.cli}
    copies["legitimate"] = damaged_copy(finished, "legitimate", legitimate_edits)

    def report(name: str) -> subprocess.CompletedProcess:
        return icenav("report", str(copies[name]), cwd=finished.parent)

    with ThreadPoolExecutor(max_workers=2) as pool:
        results = dict(zip(copies, pool.map(report, copies), strict=True))
    return {name: (results[name], copies[name]) for name in copies}


# ----------------------------------------------------------------------------- tests
def test_the_cases_cover_every_category():
    assert len(DAMAGES) >= 15 and sum(d.cli for d in DAMAGES) >= 15
    assert len({d.category for d in DAMAGES}) >= 10
    assert {d.category for d in DAMAGES} == {d.category for d in DAMAGES if d.cli}


@pytest.mark.fault("damaged outputs fed to report")
@pytest.mark.parametrize("case", DAMAGES, ids=[f"{d.category}:{d.name}" for d in DAMAGES])
def test_damage_is_reported_and_draws_nothing(case, request, finished, tmp_path):
    if case.cli:
        result, copy = request.getfixturevalue("reports")[case.name]
        assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
        assert "Traceback" not in result.stderr, result.stderr
        assert result.stderr.startswith("icenav: error:"), result.stderr
        message = result.stderr
    else:
        from icenav import app

        copy = tmp_path / case.name
        shutil.copytree(finished, copy)
        case.damage(copy)
        with pytest.raises(InputError) as raised:  # what the CLI reports with exit code 2
            app.report(copy)
        message = str(raised.value)
    for fragment in case.names:
        assert fragment in message, (fragment, message)
    assert drawn(copy) == drawn(finished)  # nothing re-drawn from the damaged folder
    assert not (copy / "INCOMPLETE").exists()


@pytest.mark.fault("damaged outputs fed to report")
def test_legitimate_edits_still_report_the_same_table(reports, finished):
    result, copy = reports["legitimate"]
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    assert (copy / "table.txt").read_text() == (finished / "table.txt").read_text()
    assert (copy / "table.txt").read_text() in result.stdout


@pytest.mark.fault("damaged outputs fed to report")
@settings(max_examples=5, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 1.0, exclude_max=True), flips=st.binary(min_size=1, max_size=16))
@example(where=0.1875, flips=b"\x00")  # once: netCDF4's AttributeError from ncattrs() escaped
@example(where=0.6, flips=b"\x5a" * 16)
def test_corrupted_bytes_give_the_same_table_or_a_named_error(finished, where, flips):
    """Bytes XOR-ed at a random offset of trajectories.nc: the report (in-process, which is
    what the CLI calls) either draws the same table, when the bytes held nothing it reads, or
    raises InputError naming the file and leaves the outputs alone; never a wrong table."""
    from icenav import app

    with tempfile.TemporaryDirectory(dir=finished.parent) as scratch:
        copy = Path(scratch) / "copy"
        shutil.copytree(finished, copy)
        path = copy / TRAJECTORIES
        data = bytearray(path.read_bytes())
        start = int(where * len(data))
        for k, byte in enumerate(flips[:len(data) - start]):
            data[start + k] ^= byte or 0xFF
        path.write_bytes(bytes(data))
        before = drawn(copy)
        try:
            app.report(copy)
        except InputError as error:
            assert TRAJECTORIES in str(error), str(error)
            assert drawn(copy) == before
        else:
            assert (copy / "table.txt").read_text() == (finished / "table.txt").read_text()
