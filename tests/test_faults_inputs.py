"""Fault injection on every input icenav reads, category by category: hostile MITgcm namelists,
damaged MITgcm snapshot files, damaged NetCDF/Zarr cavity files and output folders that cannot
be used. Each fault must end in a user error (exit code 2 from the CLI) whose message names the
file (and the key or variable where there is one), never a traceback; legitimate Fortran forms
must parse.

Every case is checked in-process (fast); a representative case of each category also goes
through the ``icenav`` command as a user runs it (``slow``). Faults already covered elsewhere are
not repeated here: truncated ``.data`` files, wrong dimList, unparsable ``.meta``, missing grid
files and a velocity component missing at one iteration (``tests/ocean/test_validation.py``,
``tests/test_bad_input.py``), NetCDF missing a velocity or with bad time axes
(``tests/ocean/test_validation.py``).
"""

from __future__ import annotations

import json
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from support import TINY_DOCUMENT, TINY_MISSION, assert_user_error, copy_run, icenav

from icenav.config import SyntheticConfig
from icenav.errors import CavityDataError, InputError
from icenav.ocean.dataset import validate_record
from icenav.ocean.files import read_dataset, save_dataset
from icenav.ocean.mitgcm import read_mitgcm_dataset, read_run_parameters
from icenav.ocean.synthetic import make_synthetic_dataset
from icenav.outputs import LOCK_NAME, output_lock

DT = 300.0
#: Four 6-hourly velocity snapshots (72 iterations apart) of the Pine-Island-like run.
ITERS = [77760, 77832, 77904, 77976]
#: The tiny mission's planner and experiment settings, for a run on a data file or folder.
TINY_SETTINGS = "[planner]" + TINY_MISSION.split("[planner]", 1)[1]


def fresh_copy(template: Path, target: Path) -> Path:
    if template.is_dir():
        return Path(shutil.copytree(template, target))
    return Path(shutil.copyfile(template, target))


# ============================================================================ 1. namelists
#: ``data`` contents -> fragments of the error (besides the file's path), or the delta_t read.
NAMELISTS: dict[str, tuple[str | bytes | None, list[str] | float]] = {
    "nan": (" &PARM03\n deltaT = NaN,\n &\n", ["deltaT = 'NaN'", "not finite", "deltaT=300."]),
    "negative": (" &PARM03\n deltaT = -300.,\n &\n", ["deltaT = -300.", "negative", "> 0"]),
    "zero": (" &PARM03\n deltaT = 0.,\n &\n", ["deltaT = 0.", "zero", "> 0"]),
    "overflow": (" &PARM03\n deltaT = 1e400,\n &\n", ["deltaT = '1e400'", "overflows",
                                                       "finite"]),
    "text": (" &PARM03\n deltaT = fast,\n &\n", ["deltaT = 'fast'", "not a number",
                                                  "real number"]),
    "quoted": (" &PARM03\n deltaT = '300',\n &\n", ["deltaT = '300'", "quoted string",
                                                     "real number"]),
    "duplicated": (" &PARM03\n deltaT = 300.,\n nIter0 = 0,\n deltaT = 600.,\n &\n",
                   ["deltaT is set 2 times", "300., 600.", "one setting"]),
    "bad base time": (" &PARM03\n deltaT = 300.,\n baseTime = Inf,\n &\n",
                      ["baseTime = 'Inf'", "not finite"]),
    "bad logical": (" &PARM04\n usingSphericalPolarGrid = yes,\n &\n &PARM03\n deltaT=300.,\n/\n",
                    ["usingSphericalPolarGrid = 'yes'", ".TRUE. or .FALSE."]),
    "unterminated quote": (" &PARM05\n bathyFile = 'bathy.bin,\n &\n &PARM03\n deltaT=300.\n /\n",
                           ["line 2", "unterminated string bathyFile", "closing '"]),
    "unterminated group": (" &PARM03\n deltaT = 300.,\n", ["&PARM03 (line 1) is never closed",
                                                          "/ or &end"]),
    "group in group": (" &PARM01\n tRef = 20*-1.9,\n &PARM03\n deltaT = 300.,\n &\n",
                       ["&PARM01 (line 1) is not closed before &PARM03"]),
    "binary": (bytes(range(256)) * 4, ["binary file", "deltaT=300."]),
    "non-UTF-8 value": (" &PARM03\n deltaT = 3\xe900.,\n &\n".encode("latin-1"),
                        ["deltaT = ", "not UTF-8"]),
    "empty": ("", ["is empty", "deltaT=300."]),
    "blank": ("\n   \n", ["is empty"]),
    "directory": (None, ["is a directory", "deltaT=300."]),
    # legitimate Fortran forms
    "1.D3": (" &PARM03\n deltaT = 1.D3,\n &\n", 1000.0),
    "1.E-3": (" &PARM03\n deltaT = 1.E-3,\n /\n", 1e-3),
    "300.": (" &PARM03\n deltaT = 300.,\n &end\n", 300.0),
    "repeat count": (" &PARM03\n deltaT = 1*4.5d+2,\n &\n", 450.0),
    "same value twice": (" &PARM03\n deltaT = 300.,\n deltaT = 300.,\n &\n", 300.0),
    "zero with fallback": (" &PARM03\n deltaT = 0.,\n deltaTtracer = 600.,\n &\n", 600.0),
    "MITgcm layout": (
        "# ====================\n# | Model parameters |\n# ====================\n"
        " &PARM01\n tRef = 36*-1.9,\n eosType='JMD95Z', # comment with ' and !\n"
        " rhoConst=1030.,\n &\n\n # Elliptic solver parameters\n &PARM02\n"
        " cg2dMaxIters=1000,\n &\n\n &PARM03\n nIter0=0,\n deltaT=300.0,\n"
        " pChkptFreq=0.0,\n &\n\n &PARM04\n usingCartesianGrid=.TRUE.,\n delX=50*2.E3,\n"
        " &\n\n &PARM05\n bathyFile='bathy.box',\n /\n", 300.0),
    "latin-1 comment": ("# auteur: Andr\xe9\n &PARM03\n deltaT = 300.,\n &\n".encode("latin-1"),
                        300.0),
}


def write_namelist(folder: Path, name: str, content: str | bytes | None) -> Path:
    path = folder / name
    if content is None:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


@pytest.mark.fault("hostile namelists")
@pytest.mark.parametrize("case", NAMELISTS, ids=str)
def test_hostile_data_namelist(tmp_path, case):
    content, expected = NAMELISTS[case]
    path = write_namelist(tmp_path, "data", content)
    if isinstance(expected, float):
        assert read_run_parameters(tmp_path).delta_t == pytest.approx(expected, rel=1e-12)
        return
    with pytest.raises(CavityDataError) as caught:
        read_run_parameters(tmp_path)
    assert str(caught.value).startswith(f"{path}:"), caught.value
    for fragment in expected:
        assert fragment in str(caught.value), (fragment, str(caught.value))


@pytest.mark.fault("hostile namelists")
def test_dangling_data_link_is_named(tmp_path):
    (tmp_path / "data").symlink_to(tmp_path / "nowhere")
    with pytest.raises(CavityDataError, match="dangling link"):
        read_run_parameters(tmp_path)


@pytest.fixture(scope="module")
def pig_template(piglike_dir, tmp_path_factory) -> Path:
    """Grid files and four U/V/W snapshots of the real Pine-Island-like run (~3 MB)."""
    return copy_run(piglike_dir, tmp_path_factory.mktemp("faults") / "pig", ITERS,
                    prefixes=("U", "V", "W"))


@pytest.fixture
def pig(pig_template, tmp_path) -> Path:
    return fresh_copy(pig_template, tmp_path / "run")


SHELFICE = {
    "directory": (None, ["data.shelfice: is a directory", "SHELFICEtopoFile"]),
    "binary": (b"\x00\x01\x02" * 50, ["data.shelfice: byte", "binary file"]),
    "unterminated quote": (" &SHELFICE_PARM01\n SHELFICEtopoFile='ice.bin,\n &\n",
                           ["data.shelfice: line 2", "unterminated string SHELFICEtopoFile"]),
    "duplicated": (" &SHELFICE_PARM01\n SHELFICEtopoFile='a.bin',\n"
                   " SHELFICEtopoFile='b.bin',\n &\n",
                   ["data.shelfice: SHELFICEtopoFile is set 2 times"]),
    "topography is a directory": (" &SHELFICE_PARM01\n SHELFICEtopoFile='ice.bin',\n &\n",
                                  ["ice.bin: SHELFICEtopoFile", "not a regular file"]),
}


@pytest.mark.fault("hostile namelists")
@pytest.mark.parametrize("case", SHELFICE, ids=str)
def test_hostile_shelfice_namelist(pig, case):
    for name in ("rSurfC.data", "rSurfC.meta"):  # so that the ice draft comes from SHELFICE
        (pig / name).unlink()
    content, fragments = SHELFICE[case]
    write_namelist(pig, "data.shelfice", content)
    if case == "topography is a directory":
        (pig / "ice.bin").mkdir()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(CavityDataError) as caught:
            read_mitgcm_dataset(pig, delta_t=DT)
    for fragment in fragments:
        assert fragment in str(caught.value), (fragment, str(caught.value))


@pytest.mark.fault("hostile namelists")
@pytest.mark.slow
def test_hostile_namelist_through_the_cli(pig, tmp_path):
    (pig / "data").write_text(" &PARM03\n deltaT = NaN,\n &\n")
    assert_user_error(icenav("inspect", str(pig), cwd=tmp_path),
                      f"{pig / 'data'}: deltaT = 'NaN' is not finite")


# ============================================================================ 2. MITgcm files
def _extend(folder: Path) -> None:
    with open(folder / "U.0000077832.data", "ab") as handle:
        handle.write(b"\0" * 16)


def _declare_float64(folder: Path) -> None:
    meta = folder / "V.0000077832.meta"
    meta.write_text(meta.read_text().replace("float32", "float64"))


def _extra_u(piglike_dir: Path) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        for suffix in ("data", "meta"):
            name = f"U.0000078048.{suffix}"
            shutil.copyfile(piglike_dir / name, folder / name)
    return damage


def _gap(folder: Path) -> None:
    for prefix in "UVW":
        for suffix in ("data", "meta"):
            (folder / f"{prefix}.0000077904.{suffix}").unlink()


def _replace_by_directory(name: str) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        (folder / name).unlink()
        (folder / name).mkdir()
    return damage


#: name -> (damage, fragments of the message; the first is the file, relative to the folder).
SNAPSHOT_FAULTS = {
    "extended data": (_extend, ["U.0000077832.data", "180016 bytes", "180000 bytes"]),
    "meta declares float64": (_declare_float64, ["V.0000077832.data", "float64 = 360000"]),
    "missing meta": (lambda f: (f / "W.0000077832.meta").unlink(),
                     ["W.0000077832.meta", "missing"]),
    "missing data": (lambda f: (f / "V.0000077832.data").unlink(),
                     ["V.0000077832.data", "missing, although there are U, W files"]),
    "extra U iteration": (None, ["V.0000078048.data", "missing, although there are U files"]),
    "missing iteration in the middle": (_gap, ["U.0000077904.data", "every 72 iterations",
                                               "77904"]),
    "data is a directory": (_replace_by_directory("U.0000077832.data"),
                            ["U.0000077832.data", "is a directory"]),
    "meta is a directory": (_replace_by_directory("W.0000077760.meta"),
                            ["W.0000077760.meta", "is a directory"]),
}


def damage_snapshots(folder: Path, case: str, piglike_dir: Path) -> list[str]:
    damage, fragments = SNAPSHOT_FAULTS[case]
    (damage or _extra_u(piglike_dir))(folder)
    return [str(folder / fragments[0]), *fragments[1:]]


@pytest.mark.fault("damaged MDS files")
@pytest.mark.parametrize("case", SNAPSHOT_FAULTS, ids=str)
def test_damaged_snapshot_files(pig, piglike_dir, case):
    fragments = damage_snapshots(pig, case, piglike_dir)
    with pytest.raises(CavityDataError) as caught:
        read_mitgcm_dataset(pig, delta_t=DT)
    for fragment in fragments:
        assert fragment in str(caught.value), (fragment, str(caught.value))


def test_an_explicit_irregular_subset_is_not_a_gap(pig):
    assert read_mitgcm_dataset(pig, delta_t=DT, iters=[77760, 77832, 77976]).sizes["time"] == 3


@pytest.mark.fault("damaged MDS files")
@pytest.mark.slow
@pytest.mark.parametrize("case", ["data is a directory", "missing iteration in the middle",
                                  "extra U iteration"])
def test_damaged_snapshot_files_through_inspect(pig, piglike_dir, tmp_path, case):
    fragments = damage_snapshots(pig, case, piglike_dir)
    assert_user_error(icenav("inspect", str(pig), "--delta-t", "300", cwd=tmp_path), *fragments)


@pytest.mark.fault("damaged MDS files")
@pytest.mark.slow
def test_damaged_snapshot_file_through_run(pig, piglike_dir, tmp_path):
    fragments = damage_snapshots(pig, "meta declares float64", piglike_dir)
    mission = tmp_path / "settings.toml"
    mission.write_text(TINY_SETTINGS)
    result = icenav("run", "--config", str(mission), "--data", str(pig), "--delta-t", "300",
                    "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert_user_error(result, *fragments)


# ============================================================================ 3. NetCDF / Zarr
@pytest.fixture(scope="module")
def cavity_files(tmp_path_factory) -> dict[str, Path]:
    """The tiny mission's synthetic cavity saved as NetCDF and as Zarr (``save_dataset``)."""
    folder = tmp_path_factory.mktemp("cavity")
    ds = make_synthetic_dataset(SyntheticConfig(**TINY_DOCUMENT["data"]["synthetic"]))
    return {suffix: save_dataset(ds, folder / f"good{suffix}") for suffix in (".nc", ".zarr")}


def _last_chunk_of(store: Path, name: str) -> Path:
    """The chunk file of variable ``name`` holding its last snapshots."""
    return sorted(p for p in (store / name / "c").rglob("*") if p.is_file())[-1]


def _truncate_half(path: Path) -> None:
    with open(path, "r+b") as handle:
        handle.truncate(path.stat().st_size // 2)


def _random_bytes(path: Path) -> None:
    path.write_bytes(np.random.default_rng(1).bytes(4096))


def _delete_chunk(store: Path) -> None:
    _last_chunk_of(store, "U").unlink()


def _corrupt_chunk(store: Path) -> None:
    chunk = _last_chunk_of(store, "U")
    chunk.write_bytes(np.random.default_rng(2).bytes(chunk.stat().st_size))


def _edit_metadata(**changes) -> Callable[[Path], None]:
    def damage(store: Path) -> None:
        path = store / "U" / "zarr.json"
        meta = json.loads(path.read_text())
        if "extra_levels" in changes:
            meta["shape"][1] += changes["extra_levels"]
        if "data_type" in changes:
            meta["data_type"] = changes["data_type"]
        path.write_text(json.dumps(meta))
    return damage


#: name -> (suffix, damage, fragments after the file's path, where the fault shows: "open" in
#: read_dataset, "scan" in the record scan).
FILE_FAULTS = {
    "truncated nc": (".nc", _truncate_half, ["cannot be read as NetCDF"], "open"),
    "nc of random bytes": (".nc", _random_bytes, ["cannot be read as NetCDF"], "open"),
    "zarr chunk deleted": (".zarr", _delete_chunk, ["U holds NaN/Inf", "snapshot"], "scan"),
    "zarr chunk corrupt": (".zarr", _corrupt_chunk, ["variable U cannot be read at time="],
                           "scan"),
    "zarr.json wrong shape": (".zarr", _edit_metadata(extra_levels=3),
                              ["cannot be read as Zarr", "'U'"], "open"),
    "zarr.json wrong dtype": (".zarr", _edit_metadata(data_type="int64"),
                              ["cannot be read as Zarr", "variable U", "U/zarr.json"], "open"),
    "zarr.json unknown dtype": (".zarr", _edit_metadata(data_type="float33"),
                                ["cannot be read as Zarr", "float33"], "open"),
    "zarr variable missing": (".zarr", lambda s: shutil.rmtree(s / "V"),
                              ["variable(s) V missing"], "open"),
}


def damaged_file(cavity_files: dict[str, Path], tmp_path: Path, case: str) -> Path:
    suffix, damage, _, _ = FILE_FAULTS[case]
    path = fresh_copy(cavity_files[suffix], tmp_path / f"cavity{suffix}")
    damage(path)
    return path


@pytest.mark.fault("damaged NetCDF/Zarr")
@pytest.mark.parametrize("case", FILE_FAULTS, ids=str)
def test_damaged_cavity_files(cavity_files, tmp_path, case):
    path = damaged_file(cavity_files, tmp_path, case)
    _, _, fragments, stage = FILE_FAULTS[case]
    with pytest.raises(CavityDataError) as caught:
        ds = read_dataset(path)
        assert stage == "scan", "the damage went unnoticed when opening"
        validate_record(ds, str(path))  # as the application names the source
    assert str(path) in str(caught.value)
    for fragment in fragments:
        assert fragment in str(caught.value), (fragment, str(caught.value))


@pytest.mark.fault("damaged NetCDF/Zarr")
def test_a_corrupt_chunk_is_named_wherever_the_record_is_read(cavity_files, tmp_path):
    """Not only the record scan: any computation on the record (the start choice's time mean,
    the flow statistics, the rollouts) meets the damaged chunk as a CavityDataError."""
    path = damaged_file(cavity_files, tmp_path, "zarr chunk corrupt")
    ds = read_dataset(path)
    with pytest.raises(CavityDataError, match=r"variable U cannot be read at time=\d+:\d+"):
        _ = ds["U"].mean("time").values
    np.testing.assert_array_equal(ds["V"].values, read_dataset(cavity_files[".zarr"])["V"].values)


@pytest.mark.fault("damaged NetCDF/Zarr")
@pytest.mark.slow
@pytest.mark.parametrize(("case", "command"), [
    ("zarr chunk corrupt", "inspect"), ("zarr chunk corrupt", "run"),
    ("truncated nc", "inspect"), ("zarr.json wrong dtype", "run"),
])
def test_damaged_cavity_files_through_the_cli(cavity_files, tmp_path, case, command):
    path = damaged_file(cavity_files, tmp_path, case)
    if command == "inspect":
        result = icenav("inspect", str(path), cwd=tmp_path)
    else:
        mission = tmp_path / "settings.toml"
        mission.write_text(TINY_SETTINGS)
        result = icenav("run", "--config", str(mission), "--data", str(path), "--out",
                        str(tmp_path / "out"), cwd=tmp_path)
    assert_user_error(result, str(path), *FILE_FAULTS[case][2])


# ============================================================================ 4. output folders
def _out_is_a_file(tmp: Path) -> tuple[Path, list[str]]:
    (tmp / "taken").write_text("not a folder\n")
    return tmp / "taken", [f"cannot use {tmp / 'taken'} as the output folder", "not a folder"]


def _parent_is_a_file(tmp: Path) -> tuple[Path, list[str]]:
    (tmp / "taken").write_text("not a folder\n")
    return tmp / "taken" / "out", [f"{tmp / 'taken'} is a regular file"]


def _lock_is_a_directory(tmp: Path) -> tuple[Path, list[str]]:
    (tmp / "out" / LOCK_NAME).mkdir(parents=True)
    return tmp / "out", [f"lock file {tmp / 'out' / LOCK_NAME}", "is a directory"]


def _lock_cannot_be_opened(tmp: Path) -> tuple[Path, list[str]]:
    """As root, permissions do not block: a lock that is a link to a path under a regular
    file cannot be opened (ENOTDIR), like an unwritable one."""
    (tmp / "taken").write_text("not a folder\n")
    (tmp / "out").mkdir()
    (tmp / "out" / LOCK_NAME).symlink_to(tmp / "taken" / "lock")
    return tmp / "out", [f"lock file {tmp / 'out' / LOCK_NAME}", "Not a directory"]


OUTPUT_FAULTS = {
    "out is a regular file": _out_is_a_file,
    "parent of out is a regular file": _parent_is_a_file,
    "lock is a directory": _lock_is_a_directory,
    "lock cannot be opened": _lock_cannot_be_opened,
}


@pytest.mark.fault("odd output locations")
@pytest.mark.parametrize("case", OUTPUT_FAULTS, ids=str)
def test_unusable_output_folder(tmp_path, case):
    out, fragments = OUTPUT_FAULTS[case](tmp_path)
    with pytest.raises(InputError) as caught, output_lock(out):
        pytest.fail("the lock was taken")
    for fragment in fragments:
        assert fragment in str(caught.value), (fragment, str(caught.value))


@pytest.mark.fault("odd output locations")
@pytest.mark.slow
@pytest.mark.parametrize("case", ["parent of out is a regular file", "lock is a directory"])
def test_unusable_output_folder_through_run(cavity_files, tmp_path, case):
    out, fragments = OUTPUT_FAULTS[case](tmp_path)
    mission = tmp_path / "settings.toml"
    mission.write_text(TINY_SETTINGS)
    result = icenav("run", "--config", str(mission), "--data", str(cavity_files[".zarr"]),
                    "--out", str(out), cwd=tmp_path)
    assert_user_error(result, *fragments)
