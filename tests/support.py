"""Shared test helpers (one module; test modules never import each other):

- a tiny mission for fast end-to-end tests, the ``icenav`` command as a user runs it, and checks
  that output files are complete;
- small copies of real MITgcm run folders, and ways to break them, for reader tests (everything
  is copied, never linked, so breaking a copy cannot touch the shared data);
- random planning problems with a slow, obviously correct dense reference model built with
  loops (paper eqs. 2–3 and 6), and a uniform channel flow with hand-computable values;
- a cavity's record read as one larger than memory, through a small snapshot cache;
- rollout batches with chosen outcomes for the report layer.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from icenav.config import PlannerConfig, VehicleConfig
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.flow import FlowField
from icenav.ocean.geometry import Geometry
from icenav.ocean.grid import CGrid
from icenav.ocean.regions import Region
from icenav.planning.flowstats import FlowStatistics
from icenav.planning.lattice import Lattice, NodeKind
from icenav.planning.mdp import GuidanceMDP
from icenav.simulation.outcomes import Outcome, Rollouts

# ----------------------------------------------------------------------------- missions and CLI
#: A coarse, short built-in scenario: 20 x 14 cells of 4 km, 19 levels of 60 m, 16 snapshots
#: (2 days, periodic), a 4 km x 60 m lattice, 4 vehicles per policy for 1 day, the paper's four
#: policies (the particle-belief ones have tests of their own).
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
policies = ["uncontrolled", "depth_fraction", "mdp", "qmdp"]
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


#: Seconds after which a child process counts as hung: a guard against hangs, not a speed limit
#: (a loaded 2-core machine runs a tiny mission many times slower than an idle one, and once
#: missed a 180 s limit).
HANG_GUARD_S = 900.0


def icenav(*args: str, cwd: Path, timeout: float = HANG_GUARD_S) -> subprocess.CompletedProcess:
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


# ----------------------------------------------------------------------------- MITgcm copies
_SNAPSHOT = re.compile(r"^(?P<prefix>.+)\.(?P<iteration>\d{10})\.(data|meta)$")


def copy_run(source: Path, target: Path, iterations: list[int],
             prefixes: tuple[str, ...] = ("U", "V", "W", "T", "S"),
             skip: tuple[str, ...] = ()) -> Path:
    """Copy the grid files of ``source`` and the snapshots of ``prefixes`` at ``iterations``
    (those that exist) into ``target``; files whose prefix is in ``skip`` are left out."""
    target.mkdir(parents=True, exist_ok=True)
    for entry in source.iterdir():
        match = _SNAPSHOT.match(entry.name)
        prefix = match["prefix"] if match else entry.name.split(".")[0]
        if prefix in skip or entry.name == "README.txt":
            continue
        if match and not (prefix in prefixes and int(match["iteration"]) in iterations):
            continue
        shutil.copyfile(entry, target / entry.name)
    return target


def meta_sizes(meta: Path) -> tuple[int, ...]:
    """Global sizes (Fortran order: nx, ny[, nz]) of an MDS header."""
    text = meta.read_text()
    block = re.search(r"dimList\s*=\s*\[(.*?)\]", text, re.S)[1]
    numbers = [int(v) for v in re.findall(r"-?\d+", block)]
    return tuple(numbers[0::3])


def _mds_array(folder: Path, name: str) -> np.ndarray:
    """A global MDS file's array in its own precision (big-endian), C order."""
    meta = folder / f"{name}.meta"
    dtype = ">f8" if "float64" in meta.read_text() else ">f4"
    return np.fromfile(folder / f"{name}.data", dtype=dtype).reshape(meta_sizes(meta)[::-1])


def read_field(folder: Path, name: str) -> np.ndarray:
    """The array of ``name`` (``"hFacC"`` or ``"U.0000077760"``), C order, float64."""
    return _mds_array(folder, name).astype(np.float64)


def write_field(folder: Path, name: str, values: np.ndarray) -> None:
    """Overwrite ``name.data`` with ``values`` in the dtype its header announces."""
    dtype = ">f8" if "float64" in (folder / f"{name}.meta").read_text() else ">f4"
    np.asarray(values, dtype=dtype).tofile(folder / f"{name}.data")


def truncate(path: Path, keep_bytes: int) -> None:
    with open(path, "r+b") as handle:
        handle.truncate(keep_bytes)


def split_into_tiles(folder: Path, tiles_x: int, tiles_y: int) -> list[str]:
    """Rewrite every global 2-D and 3-D MDS file of ``folder`` (grid files and snapshots; not
    the 1-D vertical ones, which MITgcm writes globally) as MITgcm writes it with
    ``globalFiles=.FALSE.``: tiles ``NAME.XXX.YYY.data/.meta`` (x tile, y tile, from 001),
    each header's dimList giving the global size and the tile's 1-based index range. Tiles
    are as even as the sizes allow. Returns the file bases split."""
    split = []
    for meta in sorted(folder.glob("*.meta")):
        base = meta.with_name(meta.name[:-len(".meta")])
        data = base.with_name(base.name + ".data")
        text = meta.read_text()
        sizes = meta_sizes(meta)
        if len(sizes) < 2 or sizes[:2] == (1, 1):
            continue
        nx, ny = sizes[:2]
        records = int(re.search(r"nrecords\s*=\s*\[\s*(\d+)", text)[1])
        dtype = ">f8" if "float64" in text else ">f4"
        values = np.fromfile(data, dtype=dtype).reshape(
            (records, *sizes[::-1]))
        x_edges = np.linspace(0, nx, tiles_x + 1).round().astype(int)
        y_edges = np.linspace(0, ny, tiles_y + 1).round().astype(int)
        for ti in range(tiles_x):
            for tj in range(tiles_y):
                (i0, i1), (j0, j1) = x_edges[ti:ti + 2], y_edges[tj:tj + 2]
                ranges = [(nx, i0 + 1, i1), (ny, j0 + 1, j1)] + [(n, 1, n) for n in sizes[2:]]
                rows = ",\n".join(f"{n:6d},{a:6d},{b:6d}" for n, a, b in ranges)
                tile = base.with_name(f"{base.name}.{ti + 1:03d}.{tj + 1:03d}")
                tile.with_name(tile.name + ".meta").write_text(re.sub(
                    r"dimList\s*=\s*\[(.*?)\]", f"dimList = [\n{rows}\n ]", text, flags=re.S))
                np.ascontiguousarray(values[..., j0:j1, i0:i1]).tofile(
                    tile.with_name(tile.name + ".data"))
        meta.unlink()
        data.unlink()
        split.append(base.name)
    return split


def _with_far_faces(values: np.ndarray, axis: int, extrapolate: bool) -> np.ndarray:
    """Append the east (axis −1) or north (axis −2) faces that mnc stores and MDS does not:
    extrapolated coordinates, else zeros (a closed face)."""
    edge = np.take(values, [-1], axis=axis)
    if extrapolate:
        edge = 2 * edge - np.take(values, [-2], axis=axis)
    return np.concatenate([values, edge if extrapolate else np.zeros_like(edge)], axis=axis)


def write_mnc_copy(source: Path, target: Path, iteration_sets: list[list[int]],
                   tiles_x: int, tiles_y: int, delta_t: float) -> Path:
    """Write the grid and the U, V, W, T, S snapshots of global MDS output ``source`` as
    MITgcm's mnc package writes them: NetCDF-3, one file per tile in ``mnc_<tile>/`` folders
    (``grid.t001.nc``, ``state.<first iteration>.t001.nc``: one state set per entry of
    ``iteration_sets``, its snapshots along the unlimited record axis ``T``), every face of the
    C-grid (Xp1 = nx + 1, Yp1 = ny + 1) and MITgcm's names (HFacC, drF, Ro_surf, R_low, Temp,
    S) and tile attributes (tile_number, sNx, sNy, nSx, nPx, Nx, ...)."""
    nx, ny, nz = meta_sizes(source / "hFacC.meta")
    sx, sy = nx // tiles_x, ny // tiles_y
    assert sx * tiles_x == nx and sy * tiles_y == ny, "tiles must divide the grid"
    grid = {
        "XC": (("Y", "X"), _mds_array(source, "XC")),
        "YC": (("Y", "X"), _mds_array(source, "YC")),
        "RC": (("Z",), _mds_array(source, "RC").ravel()),
        "RF": (("Zp1",), _mds_array(source, "RF").ravel()),
        "drF": (("Z",), _mds_array(source, "DRF").ravel()),
        "HFacC": (("Z", "Y", "X"), _mds_array(source, "hFacC")),
        "HFacW": (("Z", "Y", "Xp1"), _with_far_faces(_mds_array(source, "hFacW"), -1, False)),
        "HFacS": (("Z", "Yp1", "X"), _with_far_faces(_mds_array(source, "hFacS"), -2, False)),
        "Ro_surf": (("Y", "X"), _mds_array(source, "rSurfC")),
        "R_low": (("Y", "X"), _mds_array(source, "rLowC")),
        "Depth": (("Y", "X"), _mds_array(source, "Depth")),
        "dxG": (("Yp1", "X"), _with_far_faces(_mds_array(source, "DXG"), -2, True)),
        "dyG": (("Y", "Xp1"), _with_far_faces(_mds_array(source, "DYG"), -1, True)),
    }
    for name, own in (("XG", -1), ("YG", -2)):  # corners: extrapolated along their own axis
        values = _with_far_faces(_mds_array(source, name), own, True)
        other = -1 if own == -2 else -2
        grid[name] = (("Yp1", "Xp1"), np.concatenate(
            [values, np.take(values, [-1], axis=other)], axis=other))
    staggered = {"U": (("Z", "Y", "Xp1"), -1), "V": (("Z", "Yp1", "X"), -2),
                 "W": (("Zl", "Y", "X"), None), "Temp": (("Z", "Y", "X"), None),
                 "S": (("Z", "Y", "X"), None)}
    mds = {"U": "U", "V": "V", "W": "W", "Temp": "T", "S": "S"}

    def tile_slices(dims, ti, tj):
        cut = {"X": slice(ti * sx, (ti + 1) * sx), "Xp1": slice(ti * sx, (ti + 1) * sx + 1),
               "Y": slice(tj * sy, (tj + 1) * sy), "Yp1": slice(tj * sy, (tj + 1) * sy + 1)}
        return tuple(cut.get(d, slice(None)) for d in dims)

    def write(path, variables, attrs, unlimited=()):
        path.parent.mkdir(parents=True, exist_ok=True)
        xr.Dataset(variables, attrs=attrs).to_netcdf(path, format="NETCDF3_64BIT",
                                                     engine="scipy", unlimited_dims=unlimited)

    for tj in range(tiles_y):
        for ti in range(tiles_x):
            number = tj * tiles_x + ti + 1
            attrs = {"MITgcm_version": "checkpoint68", "tile_number": number, "bi": 1, "bj": 1,
                     "sNx": sx, "sNy": sy, "OLx": 3, "OLy": 3, "nSx": 1, "nSy": 1,
                     "nPx": tiles_x, "nPy": tiles_y, "Nx": nx, "Ny": ny, "Nr": nz}
            folder = target / f"mnc_{number:04d}"
            write(folder / f"grid.t{number:03d}.nc",
                  {name: (dims, values[tile_slices(dims, ti, tj)])
                   for name, (dims, values) in grid.items()}, attrs)
            for iterations in iteration_sets:
                variables = {"T": (("T",), np.asarray(iterations, dtype=np.float64) * delta_t),
                             "iter": (("T",), np.asarray(iterations, dtype=np.int32))}
                for name, (dims, far) in staggered.items():
                    records = []
                    for iteration in iterations:
                        values = _mds_array(source, f"{mds[name]}.{iteration:010d}")
                        if far is not None:
                            values = _with_far_faces(values, far, False)
                        records.append(values[tile_slices(dims, ti, tj)])
                    variables[name] = (("T", *dims), np.stack(records))
                write(folder / f"state.{iterations[0]:010d}.t{number:03d}.nc", variables, attrs,
                      unlimited=("T",))
    return target


def set_meta_sizes(meta: Path, sizes: tuple[int, ...]) -> None:
    """Rewrite the dimList of a header to global sizes ``sizes`` (Fortran order)."""
    rows = ",\n".join(f"{s:6d},{1:6d},{s:6d}" for s in sizes)
    text = re.sub(r"dimList\s*=\s*\[(.*?)\]", f"dimList = [\n{rows}\n ]", meta.read_text(),
                  flags=re.S)
    meta.write_text(text)


def write_diagnostics_file(folder: Path, prefix: str, iteration: int,
                           fields: dict[str, np.ndarray]) -> None:
    """Write several 3-D (nz, ny, nx) fields as one multi-record MDS file, as MITgcm's
    diagnostics package does (``fldList`` in the header)."""
    arrays = list(fields.values())
    nz, ny, nx = arrays[0].shape
    names = " ".join(f"'{name:<8s}'" for name in fields)
    (folder / f"{prefix}.{iteration:010d}.meta").write_text(
        f" nDims = [   3 ];\n dimList = [\n{nx:6d},{1:6d},{nx:6d},\n{ny:6d},{1:6d},{ny:6d},\n"
        f"{nz:6d},{1:6d},{nz:6d}\n ];\n dataprec = [ 'float32' ];\n"
        f" nrecords = [ {len(arrays):5d} ];\n timeStepNumber = [ {iteration:10d} ];\n"
        f" nFlds = [ {len(arrays):4d} ];\n fldList = {{\n {names}\n }};\n"
    )
    np.stack(arrays).astype(">f4").tofile(folder / f"{prefix}.{iteration:010d}.data")


# ----------------------------------------------------------------------------- planning problems
@dataclass
class Problem:
    lattice: Lattice
    geometry: Geometry
    statistics: FlowStatistics
    planner: PlannerConfig
    vehicle: VehicleConfig
    mdp: GuidanceMDP


def random_problem(seed: int, *, end_reward: float = 20.0, n_samples: int = 5,
                   discount: float = 0.9, **planner_overrides) -> Problem:
    """A small random cavity (ice draft, sea bed, a dry column, partial cells), a lattice that
    does not match the model grid (700 m x 7 m on 1 km x 10 m cells) and random flow samples."""
    rng = np.random.default_rng(seed)
    nz, ny, nx = 6, 5, 7
    hfac = np.ones((nz, ny, nx))
    top = rng.integers(0, 2, size=(ny, nx))
    bottom = nz - 1 - rng.integers(0, 2, size=(ny, nx))
    for j in range(ny):
        for i in range(nx):
            hfac[:top[j, i], j, i] = 0.0
            hfac[top[j, i], j, i] = rng.uniform(0.3, 1.0) if top[j, i] else 1.0
            hfac[bottom[j, i] + 1:, j, i] = 0.0
            hfac[bottom[j, i], j, i] = rng.uniform(0.3, 1.0)
    hfac[:, rng.integers(1, ny - 1), rng.integers(1, nx - 2)] = 0.0
    ds = make_dataset(shape=(nz, ny, nx), spacing=(10.0, 1000.0, 1000.0), hfac_c=hfac)
    geometry = Geometry(CGrid.from_dataset(ds))
    planner = PlannerConfig(decision_period_s=3600.0, discount=discount, stride_xy_m=700.0,
                            stride_z_m=7.0, failure_penalty=-30.0, energy_weight_per_kj=0.5,
                            **planner_overrides)
    vehicle = VehicleConfig(ascent_rate_m_s=0.004, descent_rate_m_s=0.003, depth_rating_m=55.0)
    lattice = Lattice.build(geometry, [Region("east", end_reward, box=(5200.0, 1e9, -1e9, 1e9))],
                            planner.stride_xy_m, planner.stride_z_m, vehicle.depth_rating_m)
    n = lattice.n_states
    x, y, z = lattice.state_positions()
    statistics = FlowStatistics(
        u=rng.normal(0.15, 0.12, size=(n, n_samples)), v=rng.normal(0.0, 0.1, size=(n, n_samples)),
        snapshot_index=np.arange(n_samples), snapshot_time=3600.0 * np.arange(n_samples),
        state_x=x, state_y=y, state_z=z, sample_fraction=1.0)
    mdp = GuidanceMDP.build(lattice, geometry, statistics, planner, vehicle)
    return Problem(lattice, geometry, statistics, planner, vehicle, mdp)


def sample_outcomes(problem: Problem):
    """(outcomes, feasible) by a slow obvious loop over states, actions, samples and vertices.

    ``outcomes[s][a]`` (feasible actions only) lists, per flow sample (each 1 / n_samples), the
    vertices its s' weighs: (kind, index, λ) with kind "state" (index: the state), "end"
    (index: the region) or "fail" (index −1); a sample outside navigable water is one "fail"
    of weight 1.
    """
    lat, geometry = problem.lattice, problem.geometry
    planner, vehicle, stats = problem.planner, problem.vehicle, problem.statistics
    delta = planner.decision_period_s
    n, n_levels, k_samples = lat.n_states, lat.n_levels, stats.n_samples
    xs, ys, zs = lat.state_positions()
    feasible = np.zeros((n, n_levels), dtype=bool)
    outcomes: list[dict[int, list]] = [{} for _ in range(n)]
    for s in range(n):
        i_s = int(np.argmin(np.abs(lat.x - xs[s])))
        j_s = int(np.argmin(np.abs(lat.y - ys[s])))
        for a in range(n_levels):
            change = lat.z[a] - zs[s]
            ok = (-delta * vehicle.descent_rate_m_s <= change < delta * vehicle.ascent_rate_m_s
                  and lat.kind[a, j_s, i_s] != NodeKind.OUTSIDE)
            feasible[s, a] = ok
            if not ok:
                continue
            samples = outcomes[s][a] = []
            for k in range(k_samples):
                x1 = xs[s] + float(stats.u[s, k]) * delta
                y1 = ys[s] + float(stats.v[s, k]) * delta
                inside = lat.x[0] <= x1 <= lat.x[-1] and lat.y[0] <= y1 <= lat.y[-1]
                if not (inside and geometry.navigable(x1, y1, lat.z[a])):
                    samples.append([("fail", -1, 1.0)])
                    continue
                i = min(int(np.searchsorted(lat.x, x1, side="right")) - 1, lat.x.size - 2)
                j = min(int(np.searchsorted(lat.y, y1, side="right")) - 1, lat.y.size - 2)
                vertices = [(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)]
                dist = [np.hypot(x1 - lat.x[vi], y1 - lat.y[vj]) for vi, vj in vertices]
                if min(dist) < 1e-6:
                    lam = [1.0 if d == min(dist) else 0.0 for d in dist]
                else:
                    lam = [(1.0 / d) / sum(1.0 / e for e in dist) for d in dist]
                vertex_list = []
                for (vi, vj), weight in zip(vertices, lam, strict=True):
                    kind = lat.kind[a, vj, vi]
                    if kind == NodeKind.STATE:
                        vertex_list.append(("state", int(lat.state_index[a, vj, vi]), weight))
                    elif kind == NodeKind.END:
                        vertex_list.append(("end", int(lat.region[a, vj, vi]), weight))
                    else:
                        vertex_list.append(("fail", -1, weight))
                samples.append(vertex_list)
    return outcomes, feasible


def step_reward(problem: Problem, s: int, a: int) -> float:
    """r(s, a) = −e_h − α_b · max(z_a − z, 0), from the planner and vehicle settings."""
    planner, vehicle, lat = problem.planner, problem.vehicle, problem.lattice
    hotel = vehicle.hotel_power_w * planner.decision_period_s / 1000.0 * \
        planner.energy_weight_per_kj
    ascent = vehicle.ascent_energy_j_per_m / 1000.0 * planner.energy_weight_per_kj
    return -hotel - ascent * max(lat.z[a] - lat.state_positions()[2][s], 0.0)


def failure_worth(planner: PlannerConfig, vehicle: VehicleConfig) -> float:
    """The lump reward of failure: the penalty, less the hotel cost of an infinite discounted
    horizon, e_h / (1 − γ), where the planner charges it (``failure_pays_hotel``)."""
    hotel = vehicle.hotel_power_w * planner.decision_period_s / 1000.0 * \
        planner.energy_weight_per_kj
    return planner.failure_penalty - (hotel / (1.0 - planner.discount)
                                      if planner.failure_pays_hotel else 0.0)


def dense_model(problem: Problem):
    """(P, R, feasible) from ``sample_outcomes``, each sample weighing 1 / n_samples.

    P: (n_levels, n, n + 2) with column n the failure terminal and n + 1 the end terminal;
    R: (n, n_levels) immediate reward plus the discounted expected lump reward of the step.
    """
    lat, planner = problem.lattice, problem.planner
    gamma = planner.discount
    n, n_levels = lat.n_states, lat.n_levels
    outcomes, feasible = sample_outcomes(problem)
    fail, end = n, n + 1
    P = np.zeros((n_levels, n, n + 2))
    R = np.zeros((n, n_levels))
    for s in range(n):
        for a, samples in outcomes[s].items():
            lump = 0.0
            for vertices in samples:
                for kind, index, weight in vertices:
                    p = weight / len(samples)
                    if kind == "state":
                        P[a, s, index] += p
                    elif kind == "end":
                        P[a, s, end] += p
                        lump += p * lat.region_rewards[index]
                    else:
                        P[a, s, fail] += p
                        lump += p * failure_worth(planner, problem.vehicle)
            R[s, a] = step_reward(problem, s, a) + gamma * lump
    return P, R, feasible


def depth_law_progress(distance_m: float, rate_m_s: float, time_constant_s: float,
                       period_s: float, steps: int = 200_000) -> float:
    """Mean fraction of the way to a target ``distance_m`` away covered over ``period_s``, by
    integrating the depth law dz/dt = clip((target − z)/τ, ±rate) (no current) with the
    midpoint rule on ``steps`` steps."""
    h = period_s / steps
    remaining, covered = distance_m, 0.0
    for _ in range(steps):
        half = remaining - 0.5 * h * min(remaining / time_constant_s, rate_m_s)
        step = h * min(half / time_constant_s, rate_m_s)
        covered += h * (distance_m - (remaining - 0.5 * step))
        remaining -= step
    return covered / (period_s * distance_m)


def dwell_reference(problem: Problem, P: np.ndarray, R: np.ndarray, phi_by_offset: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(P, R) of the dwell transition from the paper's dense model: for action a at s, the
    rows of s weigh 1 − φ and those of the state t of s's column at level a (staying there)
    weigh φ, where t exists; φ by level offset a − level (index n_levels − 1 + offset)."""
    lat, gamma = problem.lattice, problem.planner.discount
    n, n_levels = lat.n_states, lat.n_levels
    index = lat.column_states()
    P_mix, R_mix = P.copy(), R.copy()
    for s in range(n):
        for a in range(n_levels):
            t = index[lat.state_column[s], a]
            phi = phi_by_offset[n_levels - 1 + a - lat.state_level[s]]
            if t < 0 or phi == 0.0:
                continue
            lump_s = (R[s, a] - step_reward(problem, s, a)) / gamma
            lump_t = (R[t, a] - step_reward(problem, t, a)) / gamma
            P_mix[a, s] = (1 - phi) * P[a, s] + phi * P[a, t]
            R_mix[s, a] = step_reward(problem, s, a) + gamma * ((1 - phi) * lump_s
                                                                + phi * lump_t)
    return P_mix, R_mix


def with_snapshot_cache(cavity: Cavity, snapshots: int) -> Cavity:
    """The same record read as one larger than memory: dask-backed, one snapshot a chunk,
    behind a cache of ``snapshots`` snapshots."""
    chunked = Cavity(cavity.dataset.chunk({"time": 1}), cyclic=cavity.flow.cyclic)
    itemsize = chunked.dataset["U"].dtype.itemsize
    chunked.flow = FlowField(chunked.dataset, chunked.grid, cyclic=chunked.flow.cyclic,
                             cache_bytes=snapshots * 3 * chunked.grid.hfac_c.size * itemsize)
    return chunked


def channel_cavity(stride: float, delta: float) -> Cavity:
    """A 12 km x 3 km x 100 m open channel with uniform eastward u such that u·δ = one stride."""
    speed = stride / delta
    ds = make_dataset(shape=(4, 3, 12), spacing=(25.0, 1000.0, 1000.0),
                      times=3600.0 * np.arange(6),
                      u=lambda x, y, z, t: speed + 0 * x, mask_closed_faces=False)
    return Cavity(ds)


def make_rollouts(policy: str, status, arrival_h, energy_j=None, n_obs: int = 6,
                  seed: int = 0, diagnostics=None) -> Rollouts:
    """A batch with the given outcomes and arrival times (h); tracks end at random records."""
    rng = np.random.default_rng(seed)
    status = np.asarray(status, dtype=np.int8)
    n = status.size
    arrival = np.asarray(arrival_h, dtype=np.float64) * 3600.0
    start = rng.uniform(0.0, 1e6, n)
    length = rng.integers(1, n_obs + 1, n)
    valid = np.arange(n_obs)[None, :] < length[:, None]
    elapsed = np.where(valid, 3600.0 * np.arange(n_obs)[None, :], np.nan)

    def track(scale):
        return np.where(valid, np.cumsum(rng.normal(0, scale, (n, n_obs)), axis=1), np.nan)

    return Rollouts(
        policy=policy, status=status, start_time_s=start,
        end_time_s=start + np.nanmax(elapsed, axis=1), arrival_time_s=arrival,
        region_index=np.where(status == Outcome.REACHED, 0, -1).astype(np.int64),
        energy_j=(rng.uniform(1e3, 5e3, n) if energy_j is None
                  else np.asarray(energy_j, dtype=np.float64)),
        track_time_s=elapsed, track_x=6000.0 + track(300.0), track_y=1500.0 + np.abs(track(600.0)),
        track_z=-200.0 + track(10.0), track_target_z=np.where(valid, -200.0, np.nan),
        track_estimate_x=np.where(valid, 6000.0 + track(300.0), np.nan),
        track_estimate_y=np.where(valid, 1500.0 + track(300.0), np.nan),
        diagnostics=dict(diagnostics or {}),
    )


def rk4_step(f, t: np.ndarray, state: tuple[np.ndarray, ...],
             dt: float) -> tuple[np.ndarray, ...]:
    """One classical Runge–Kutta step of length dt (s) of ``f(t, *state) -> rates``, stages in
    space and time: the reference integrator that tests check the simulator's kernel against."""
    half = 0.5 * dt
    k1 = f(t, *state)
    k2 = f(t + half, *(s + half * d for s, d in zip(state, k1, strict=True)))
    k3 = f(t + half, *(s + half * d for s, d in zip(state, k2, strict=True)))
    k4 = f(t + dt, *(s + dt * d for s, d in zip(state, k3, strict=True)))
    sixth = dt / 6.0
    return tuple(s + sixth * (a + 2.0 * b + 2.0 * c + d)
                 for s, a, b, c, d in zip(state, k1, k2, k3, k4, strict=True))

