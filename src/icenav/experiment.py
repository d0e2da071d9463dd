"""The paper's Monte Carlo guidance experiment, its stage cache, and the outputs of ``icenav run``.

Protocol (Rossi et al., "Numerical Experiments"): build and solve the guidance MDP on the
record's flow statistics; release ``rollouts`` vehicles per policy at one start point, each at a
random time of the record, into the full time-varying flow; each has ``horizon_days`` to reach
the end region. The four policies share the vehicles' start times and random streams (common
random numbers), so their differences are the policies' and not the draws'.

Stage cache: the flow statistics and the solved policy are stored under ``<out>/cache`` with
names that carry a hash of everything they depend on (the data's fingerprint, the lattice, the
end regions, the planner and vehicle parameters); a rerun with the same inputs loads them, any
changed input gives a new hash and recomputes. So a run stopped by Ctrl-C or a kill resumes
from its last finished stage when rerun; every output is written under a temporary name and
renamed into place, so no final name ever holds a truncated file.

Output folder: a run holds the folder's exclusive lock (``.icenav.lock``, ``fcntl.flock``) from
start to end, so a second run into the same folder stops with :class:`OutputFolderBusy`
instead of mixing its files with the first's; the lock dies with its process. Each run records
``provenance.json`` (icenav version, data source and fingerprint) and, given the mission text,
the resolved mission as ``mission.toml``.
"""

from __future__ import annotations

import fcntl
import functools
import hashlib
import inspect
import json
import logging
import os
import socket
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import xarray as xr

from icenav import __version__
from icenav.atomic import write_text
from icenav.config import ExperimentConfig, LocalisationConfig, PlannerConfig, VehicleConfig
from icenav.errors import InputError, MissionError, OutputFolderBusy
from icenav.guidance.baselines import DepthFraction, Drift
from icenav.guidance.mdp import MDPController
from icenav.guidance.qmdp import QMDPController
from icenav.ocean.cavity import Cavity
from icenav.ocean.files import validate_record
from icenav.ocean.regions import Region, grounding_zone
from icenav.planning import FlowStatistics, GuidanceMDP, PolicyStore, plan
from icenav.report.figures import write_figures, write_policy_maps
from icenav.report.table import (
    format_table,
    read_results,
    summarise_all,
    write_results,
    write_table,
)
from icenav.report.trajectories import (
    read_trajectories,
    read_trajectory_parameters,
    write_trajectories,
)
from icenav.simulation.montecarlo import simulate

log = logging.getLogger("icenav")


# ----------------------------------------------------------------------------- inputs
def default_regions(cavity: Cavity, planner: PlannerConfig) -> list[Region]:
    """The automatic end region: the grounding zone (``PlannerConfig.grounding_zone_km``, reward
    ``PlannerConfig.end_reward``); missions give theirs with ``icenav.mission.build_region``."""
    return [grounding_zone(cavity.geometry, planner.grounding_zone_km, planner.end_reward)]


def choose_start(cavity: Cavity, regions: list[Region],
                 planner: PlannerConfig) -> tuple[tuple[float, float, float], str]:
    """The release point: on the ice-front face with the strongest time-mean inflow.

    Every face between an ice-covered column and an open-water column is a candidate at each of
    its open levels; the inflow is the velocity through the face toward the ice, averaged over
    the same evenly spaced subsample of snapshots the planner uses. The vehicle starts on the
    best face (half a cell seaward of the ice-covered column's centre) at that level's centre.
    """
    from icenav.planning import sample_indices

    geo, g = cavity.geometry, cavity.grid
    if not geo.ice_front.any():
        raise MissionError(["start.position: this geometry has no ice front (no open water "
                            "next to the ice), so no inlet to start from: give the release "
                            "point (start.position = [x, y, z], or --start X,Y,Z)"])
    open_water = geo.wet & ~geo.ice
    faces = []  # (variable, j, i, sign, x, y): sign turns the face velocity into inflow
    jj, ii = np.nonzero(geo.ice_front)
    ny, nx = geo.wet.shape
    for j, i in zip(jj, ii, strict=True):
        if i > 0 and open_water[j, i - 1]:
            faces.append(("U", j, i, +1.0, g.xg[i], g.yc[j]))
        if i + 1 < nx and open_water[j, i + 1]:
            faces.append(("U", j, i + 1, -1.0, g.xg[i + 1], g.yc[j]))
        if j > 0 and open_water[j - 1, i]:
            faces.append(("V", j, i, +1.0, g.xc[i], g.yg[j]))
        if j + 1 < ny and open_water[j + 1, i]:
            faces.append(("V", j + 1, i, -1.0, g.xc[i], g.yg[j + 1]))
    snapshots = sample_indices(cavity.flow.times.size, planner.sample_fraction)
    ds = cavity.dataset
    candidates = []  # rows of (inflow m/s, x, y, z)
    for name, hfac, ydim, xdim in (("U", g.hfac_w, "YC", "XG"), ("V", g.hfac_s, "YG", "XC")):
        chosen = [f for f in faces if f[0] == name]
        if not chosen:
            continue
        js = np.array([f[1] for f in chosen])
        is_ = np.array([f[2] for f in chosen])
        mean = np.asarray(
            ds[name].isel(time=snapshots, **{ydim: xr.DataArray(js, dims="face"),
                                            xdim: xr.DataArray(is_, dims="face")})
            .mean("time").transpose("Z", "face").values, dtype=np.float64)
        inflow = mean * np.array([f[3] for f in chosen])[None, :]
        k, f = np.nonzero(hfac[:, js, is_] > 0)
        candidates.append(np.column_stack([
            inflow[k, f], [chosen[m][4] for m in f], [chosen[m][5] for m in f], g.zc[k]]))
    candidates = np.concatenate(candidates) if candidates else np.empty((0, 4))
    candidates = candidates[np.argsort(-candidates[:, 0], kind="stable")]
    candidates = candidates[candidates[:, 0] > 0]
    usable = cavity.geometry.navigable(candidates[:, 1], candidates[:, 2], candidates[:, 3])
    for r in regions:
        usable &= ~r.contains(geo, candidates[:, 1], candidates[:, 2], candidates[:, 3])
    if not usable.any():
        raise MissionError(["start.position: no navigable ice-front face with inflow found "
                            "for an automatic start: give the release point (start.position "
                            "= [x, y, z], or --start X,Y,Z)"])
    best = candidates[np.argmax(usable)]
    speed, x, y, z = (float(v) for v in best)
    xn, yn = cavity.grid.to_native(x, y)
    text = (f"automatic start at the strongest ice-front inflow ({speed * 100:.2f} cm/s "
            f"time-mean): x = {float(xn):.6g}, y = {float(yn):.6g}, z = {z:.1f} m")
    return (x, y, z), text


def _start_from_native(cavity: Cavity, start: tuple[float, float, float],
                       regions: list[Region]) -> tuple[float, float, float]:
    x, y = (float(v) for v in cavity.grid.to_local(start[0], start[1]))
    z = float(start[2])
    geo = cavity.geometry
    if not geo.navigable(x, y, z):
        ok, ceiling, floor = geo.bounds_at(x, y)
        where = (f"the water column there spans z = {float(floor):.1f} .. {float(ceiling):.1f} m"
                 if ok else "that column is outside the navigable domain (rock, or within half "
                            "a cell of the model's edge)")
        raise MissionError([f"start.position = [{start[0]:g}, {start[1]:g}, {z:g}] is not in "
                            f"navigable water: {where}"])
    if any(r.contains(geo, x, y, z) for r in regions):
        raise MissionError([f"start.position = [{start[0]:g}, {start[1]:g}, {z:g}] lies inside "
                            "an end region"])
    return x, y, z


def _hash(*parts) -> str:
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- output folder
LOCK_NAME = ".icenav.lock"
_held_locks: dict[Path, list] = {}  # folder -> [open lock file, nesting depth]


@contextmanager
def output_lock(out_dir: str | Path) -> Iterator[Path]:
    """Hold the exclusive lock of output folder ``out_dir`` (created) for the block.

    Re-entrant within a process. The lock is ``fcntl.flock`` on ``<out>/.icenav.lock``, which
    names its holder; the operating system drops it when the holder exits, killed or not.

    Raises:
        OutputFolderBusy: another process holds the lock.
        InputError: the folder cannot be created.
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"cannot use {out} as the output folder: {error.strerror}") from None
    key = out.resolve()
    if key in _held_locks:
        _held_locks[key][1] += 1
        try:
            yield out
        finally:
            _held_locks[key][1] -= 1
        return
    handle = open(out / LOCK_NAME, "a+", encoding="utf-8")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise OutputFolderBusy(
            f"{out} is in use by another icenav run ({holder}); wait for it to finish or "
            "choose another output folder (--out)") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} on {socket.gethostname()} since "
                 f"{datetime.now(timezone.utc).isoformat(timespec='seconds')}\n")
    handle.flush()
    _held_locks[key] = [handle, 1]
    try:
        yield out
    finally:
        del _held_locks[key]
        handle.close()


def write_provenance(out_dir: Path, cavity: Cavity, mission_text: str | None) -> None:
    """Record what a run is made of: ``provenance.json`` (icenav version, data source and
    fingerprint, time) and, when given, the resolved mission as ``mission.toml``."""
    out = Path(out_dir)
    data = {"source": cavity.source, "fingerprint": cavity.fingerprint,
            "geometry": cavity.grid.geometry, "cyclic": cavity.flow.cyclic,
            "snapshots": int(cavity.flow.times.size)}
    record = {"icenav_version": __version__, "data": data,
              "written": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    write_text(out / "provenance.json", json.dumps(record, indent=2) + "\n")
    if mission_text is not None:
        header = (f"# The mission of this output folder, as run by icenav {__version__} on data "
                  f"{cavity.source}\n# (fingerprint sha256 {cavity.fingerprint}).\n"
                  "# Rerun it with: icenav run --config mission.toml --out <folder>\n\n")
        write_text(out / "mission.toml", header + mission_text)


def recorded_fingerprint(out_dir: Path) -> str | None:
    """The data fingerprint an output folder recorded (``provenance.json``), if any."""
    path = Path(out_dir) / "provenance.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))["data"]["fingerprint"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def check_record(cavity: Cavity, cache_dir: Path) -> None:
    """Scan the whole record for NaN or Inf in wet cells (``validate_record``, chunk by chunk,
    so memory stays bounded), once per data fingerprint: a marker in the stage cache skips the
    scan on reruns.

    Raises:
        CavityDataError: naming the variable, snapshot and cell.
    """
    marker = Path(cache_dir) / f"record-ok-{cavity.fingerprint[:16]}.json"
    if marker.exists():
        return
    clock = time.perf_counter()
    validate_record(cavity)
    log.info("record scanned for NaN/Inf: clean (%d snapshots, %.1f s)",
             cavity.flow.times.size, time.perf_counter() - clock)
    marker.parent.mkdir(parents=True, exist_ok=True)
    write_text(marker, json.dumps({"source": cavity.source, "fingerprint": cavity.fingerprint,
                                   "snapshots": int(cavity.flow.times.size)}) + "\n")


def start_outlook(cavity: Cavity, store: PolicyStore, statistics_path: Path,
                  start_local: tuple[float, float, float], planner: PlannerConfig,
                  vehicle: VehicleConfig) -> dict:
    """Whether an end region is reachable from the lattice state nearest the start (see
    ``GuidanceMDP.reaches_end``; the MDP is rebuilt from the cached flow statistics), with V*
    there.
    """
    state, distance = store.nearest_state(*start_local)
    statistics = FlowStatistics.load(statistics_path)
    mdp = GuidanceMDP.build(store.lattice, cavity.geometry, statistics, planner, vehicle)
    return {"start_state": int(state[0]), "nearest_state_distance_m": float(distance[0]),
            "v_star_at_start": float(store.value[int(state[0])]),
            "reaches_end_region": mdp.reaches_end(int(state[0]))}


def _holding_output_lock(function):
    """Run ``function`` holding the lock of its ``out_dir`` argument (see ``output_lock``)."""
    signature = inspect.signature(function)

    @functools.wraps(function)
    def locked(*args, **kwargs):
        with output_lock(signature.bind(*args, **kwargs).arguments["out_dir"]):
            return function(*args, **kwargs)

    return locked


# ----------------------------------------------------------------------------- planning
def solve_cached(cavity: Cavity, regions: list[Region], planner: PlannerConfig,
                 vehicle: VehicleConfig, cache_dir: Path,
                 progress: bool = True, cluster=None) -> tuple[PolicyStore, dict, bool]:
    """The solved policy for these inputs, from the stage cache when it holds it.

    ``cluster``: an ``icenav.parallel.Cluster`` to sample the flow statistics on (None:
    in-process; the same bits either way, so the cache keys do not depend on it).
    Returns the store, the planning report and whether the policy came from the cache.
    """
    cache_dir.mkdir(parents=True, exist_ok=True)
    region_record = [r.describe() for r in regions]
    stats_key = _hash("flowstats", cavity.fingerprint, region_record, planner.stride_xy_m,
                      planner.stride_z_m, planner.sample_fraction, planner.sea_margin_km,
                      vehicle.depth_rating_m)
    policy_key = _hash("policy", stats_key, planner.model_dump(), vehicle.model_dump())
    policy_path = cache_dir / f"policy-{policy_key}.nc"
    statistics_path = cache_dir / f"flowstats-{stats_key}.nc"
    if policy_path.exists() and statistics_path.exists():
        try:
            store = PolicyStore.load(policy_path)
        except (OSError, ValueError, KeyError) as error:
            log.warning("the cached policy %s cannot be used (%s); solving again",
                        policy_path, error)
        else:
            log.info("policy loaded from the stage cache (%s)", policy_path.name)
            return store, {"stages_s": {}, "from_cache": True, "path": str(policy_path),
                           "flow_statistics_path": str(statistics_path)}, True
    store, report = plan(cavity, regions, planner, vehicle, progress=progress,
                         input_hash=policy_key,
                         flow_statistics_cache=statistics_path,
                         sampler=None if cluster is None else cluster.flow_statistics)
    store.save(policy_path)
    report["path"] = str(policy_path)
    report["flow_statistics_path"] = str(statistics_path)
    return store, report, False


def _planning_summary(report: dict) -> str:
    if report.get("from_cache"):
        return f"policy: loaded from cache {report['path']}"
    lat, mdp, sol = report["lattice"], report["mdp"], report["solver"]
    stages = ", ".join(f"{k} {v:.1f} s" for k, v in report["stages_s"].items())
    return (
        f"MDP: {json.dumps(lat, default=str)}\n"
        f"     {json.dumps(mdp, default=str)}\n"
        f"solver: {json.dumps(sol, default=str)}\n"
        f"stages: {stages}\n"
        f"policy store: {report['path']}"
    )


@_holding_output_lock
def solve_guidance(cavity: Cavity, *, out_dir: Path, regions: Sequence[Region] | None = None,
                   planner: PlannerConfig | None = None, vehicle: VehicleConfig | None = None,
                   mission_text: str | None = None, progress: bool = True,
                   cluster=None) -> str:
    """``icenav solve``: build and solve the MDP, keep the policy store; returns a summary.

    ``regions``: the end regions (None: the grounding zone); ``mission_text``: the resolved
    mission, recorded as ``mission.toml``; ``cluster``: an ``icenav.parallel.Cluster`` for
    the flow statistics. Holds the output folder's lock.
    """
    planner = planner or PlannerConfig()
    vehicle = vehicle or VehicleConfig()
    regions = list(regions) if regions is not None else default_regions(cavity, planner)
    for r in regions:
        log.info("end region: %s", r.description)
    out = Path(out_dir)
    write_provenance(out, cavity, mission_text)
    check_record(cavity, out / "cache")
    store, report, _ = solve_cached(cavity, regions, planner, vehicle, out / "cache", progress,
                                    cluster=cluster)
    write_policy_maps(out, store, cavity, regions=regions)
    return _planning_summary(report) + f"\nmaps: {out / 'value_map.png'}, {out / 'policy_map.png'}"


# ----------------------------------------------------------------------------- the experiment
@dataclass
class ExperimentResult:
    """What ``run_experiment`` produced.

    Attributes:
        results: the content of ``results.json``.
        table_text: the results as a readable text table.
        out_dir: the output folder.
    """

    results: dict
    table_text: str
    out_dir: Path


def build_controllers(cavity: Cavity, store: PolicyStore, experiment: ExperimentConfig,
                      vehicle: VehicleConfig, localisation: LocalisationConfig) -> dict:
    """The policies to compare, by name (``ExperimentConfig.policies``)."""
    factories = {
        "uncontrolled": lambda: Drift(),
        "depth_fraction": lambda: DepthFraction(cavity.geometry, experiment.depth_fraction),
        "mdp": lambda: MDPController(store),
        "qmdp": lambda: QMDPController(store, cavity.geometry, localisation,
                                       depth_rating_m=vehicle.depth_rating_m),
    }
    return {name: factories[name]() for name in experiment.policies}


@_holding_output_lock
def run_experiment(cavity: Cavity, *, out_dir: Path, experiment: ExperimentConfig | None = None,
                   planner: PlannerConfig | None = None, vehicle: VehicleConfig | None = None,
                   localisation: LocalisationConfig | None = None,
                   start: tuple[float, float, float] | None = None,
                   regions: Sequence[Region] | None = None,
                   mission_text: str | None = None,
                   progress: bool = True, cluster=None) -> ExperimentResult:
    """Run the paper's protocol on ``cavity`` and write every output into ``out_dir``.

    Args:
        cavity: the cavity (its flow is the truth the vehicles drift in).
        out_dir: output folder (created); the stage cache lives in ``out_dir/cache``.
        experiment, planner, vehicle, localisation: parameters (defaults: ``icenav.config``).
        start: release point in the dataset's coordinates (x, y, z), or None for automatic.
        regions: the end regions (local metres), or None for the grounding zone.
        mission_text: the resolved mission, recorded as ``mission.toml``.
        progress: show progress bars.
        cluster: an ``icenav.parallel.Cluster``: flow statistics and rollouts run on its dask
            workers (None: in-process); the results are identical.

    Holds the output folder's lock throughout; scans the record for NaN/Inf once per data
    fingerprint; warns (and records in ``results.json``) when the solved policy expects no
    arrival from the start (``start_outlook``).
    """
    experiment = experiment or ExperimentConfig()
    planner = planner or PlannerConfig()
    vehicle = vehicle or VehicleConfig()
    localisation = localisation or LocalisationConfig()
    if experiment.cyclic and not cavity.flow.cyclic:
        raise ValueError("--cyclic was given but the cavity was opened without it")
    experiment = experiment.model_copy(update={"cyclic": cavity.flow.cyclic})
    out = Path(out_dir)
    timings: dict[str, float] = {}
    clock = time.perf_counter()
    write_provenance(out, cavity, mission_text)
    check_record(cavity, out / "cache")

    regions = list(regions) if regions is not None else default_regions(cavity, planner)
    for r in regions:
        log.info("end region: %s", r.description)
    if start is None:
        start_local, start_text = choose_start(cavity, regions, planner)
        log.info(start_text)
    else:
        start_local = _start_from_native(cavity, start, regions)
        start_text = f"given start {list(start)}"
    timings["inputs"] = time.perf_counter() - clock

    clock = time.perf_counter()
    store, plan_report, cached = solve_cached(cavity, regions, planner, vehicle, out / "cache",
                                              progress, cluster)
    timings["planning"] = time.perf_counter() - clock
    log.info(_planning_summary(plan_report))
    outlook = start_outlook(cavity, store, Path(plan_report["flow_statistics_path"]),
                            start_local, planner, vehicle)
    warning = None
    if not outlook["reaches_end_region"]:
        warning = (f"warning: no end region is reachable from the start: on this lattice no "
                   f"sequence of depth commands leads from the state nearest the start (V* = "
                   f"{outlook['v_star_at_start']:.4g}, the value of never arriving) to an end "
                   "region; every vehicle will time out or fail")
        log.warning(warning)

    controllers = build_controllers(cavity, store, experiment, vehicle, localisation)
    rollouts = {}
    diagnostics = {}
    for name, controller in controllers.items():
        clock = time.perf_counter()
        log.info("rollouts: %s (%d vehicles, %g days)", name, experiment.rollouts,
                 experiment.horizon_days)
        if cluster is None:
            rollouts[name] = simulate(cavity, controller, start_xyz=start_local,
                                      n=experiment.rollouts, regions=regions, vehicle=vehicle,
                                      planner=planner, experiment=experiment, progress=progress)
        else:
            rollouts[name] = cluster.simulate(name, store, start_xyz=start_local,
                                              n=experiment.rollouts, regions=regions,
                                              vehicle=vehicle, planner=planner,
                                              experiment=experiment, localisation=localisation,
                                              progress=progress)
        timings[f"rollouts_{name}"] = time.perf_counter() - clock
        if hasattr(controller, "diagnostics"):
            diagnostics[name] = controller.diagnostics() if cluster is None else {
                key.removeprefix("controller_"): value
                for key, value in rollouts[name].diagnostics.items()
                if key.startswith("controller_")}

    clock = time.perf_counter()
    native_start = [float(v) for v in cavity.grid.to_native(start_local[0], start_local[1])]
    parameters = {
        "icenav_version": __version__,
        "data": {"source": cavity.source, "fingerprint": cavity.fingerprint,
                 "geometry": cavity.grid.geometry, "cyclic": cavity.flow.cyclic},
        "start": {"local_m": list(start_local), "native": native_start + [start_local[2]],
                  "how": start_text},
        "end_regions": [r.describe() for r in regions],
        "experiment": experiment.model_dump(),
        "planner": planner.model_dump(),
        "vehicle": vehicle.model_dump(),
        "localisation": localisation.model_dump(),
        "policy_store": {"path": plan_report["path"], "from_cache": cached,
                         "input_hash": store.input_hash, "array_hash": store.array_hash,
                         "solver": store.solver},
        "stages_from_cache": {
            "flow_statistics": cached or plan_report["flow_statistics"]["from_cache"],
            "policy": cached},
        "start_outlook": outlook,
        "controller_diagnostics": diagnostics,
    }
    summaries = summarise_all(rollouts)
    table_text = format_table(summaries) + (f"\n\n{warning}" if warning else "")
    write_trajectories(out / "trajectories.nc", rollouts, parameters=parameters,
                       grid=cavity.grid, regions=regions)
    write_table(out, summaries)
    write_policy_maps(out, store, cavity, regions=regions, start_xy=start_local[:2])
    write_figures(out, rollouts, cavity, regions=regions)
    timings["report"] = time.perf_counter() - clock
    timings["total"] = sum(timings.values())
    write_results(out / "results.json", rollouts, parameters=parameters, timings_s=timings)
    return ExperimentResult(results=read_results(out / "results.json"), table_text=table_text,
                            out_dir=out)


@_holding_output_lock
def redraw_report(out_dir: Path, *, cavity: Cavity | None = None,
                  regions: Sequence[Region] = ()) -> str:
    """``icenav report``: re-draw the table, the trajectory figures and, from the cached policy
    store, the value and policy maps of a finished run, without recomputing anything.

    ``cavity`` draws the cavity background (None: tracks and maps alone) and ``regions`` the
    end-region outlines. Returns the table, with a note when the maps could not be re-drawn.
    """
    out = Path(out_dir)
    path = out / "trajectories.nc"
    if not path.exists():
        raise InputError(f"{path}: no trajectories here; is {out} an `icenav run` output?")
    rollouts = read_trajectories(path)
    summaries = summarise_all(rollouts)
    write_table(out, summaries)
    write_figures(out, rollouts, cavity, regions=regions)
    lines = [format_table(summaries)]
    parameters = read_trajectory_parameters(path)
    store_path = out / "cache" / Path(parameters["policy_store"]["path"]).name
    try:
        store = PolicyStore.load(store_path)
    except (OSError, ValueError, KeyError) as error:
        lines.append(f"value and policy maps not re-drawn: the policy store {store_path} "
                     f"cannot be read ({error})")
    else:
        write_policy_maps(out, store, cavity, regions=regions,
                          start_xy=tuple(parameters["start"]["local_m"][:2]))
    return "\n".join(lines)
