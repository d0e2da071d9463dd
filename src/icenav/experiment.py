"""The paper's Monte Carlo guidance experiment, its stage cache, and the outputs of ``icenav run``.

Protocol (Rossi et al., "Numerical Experiments"): build and solve the guidance MDP on the
record's flow statistics; release ``rollouts`` vehicles per policy at one start point, each at a
random time of the record, into the full time-varying flow; each has ``horizon_days`` to reach
the end region. The four policies share the vehicles' start times and random streams (common
random numbers), so their differences are the policies' and not the draws'.

Stage cache: the flow statistics and the solved policy are stored under ``<out>/cache`` with
names that carry a hash of everything they depend on (the data's fingerprint, the lattice, the
end regions, the planner and vehicle parameters); a rerun with the same inputs loads them, any
changed input gives a new hash and recomputes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from icenav import __version__
from icenav.config import ExperimentConfig, LocalisationConfig, PlannerConfig, VehicleConfig
from icenav.guidance.baselines import DepthFraction, Drift
from icenav.guidance.mdp import MDPController
from icenav.guidance.qmdp import QMDPController
from icenav.ocean.cavity import Cavity
from icenav.ocean.regions import Region, grounding_zone
from icenav.planning import PolicyStore, plan
from icenav.report.figures import write_figures, write_policy_maps
from icenav.report.table import format_table, read_results, summarise_all, write_results, \
    write_table
from icenav.report.trajectories import read_trajectories, write_trajectories
from icenav.simulation.montecarlo import simulate

log = logging.getLogger("icenav")


# ----------------------------------------------------------------------------- inputs
def resolve_regions(cavity: Cavity, planner: PlannerConfig,
                    target: tuple[float, ...] | None = None) -> list[Region]:
    """The end region: ``target`` (XMIN, XMAX, YMIN, YMAX[, ZMIN, ZMAX] in the dataset's own
    horizontal coordinates, z in m) or, without it, the automatic grounding zone."""
    if target is None:
        return [grounding_zone(cavity.geometry, planner.grounding_zone_km, planner.end_reward)]
    xmin, xmax, ymin, ymax = target[:4]
    zmin, zmax = (target[4], target[5]) if len(target) == 6 else (-np.inf, np.inf)
    if xmin >= xmax or ymin >= ymax or zmin >= zmax:
        raise ValueError(f"--target {','.join(f'{v:g}' for v in target)}: need XMIN < XMAX, "
                         "YMIN < YMAX (and ZMIN < ZMAX)")
    (x0, x1), (y0, y1) = cavity.grid.to_local([xmin, xmax], [ymin, ymax])
    box = (float(x0), float(x1), float(y0), float(y1))
    return [Region(name="target", reward=planner.end_reward, box=box, zmin=zmin, zmax=zmax,
                   description=f"target box {list(target)} (dataset coordinates)")]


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
        raise ValueError("this geometry has no ice front (no open water next to the ice), so no "
                         "inlet to start from: give the release point with --start X,Y,Z")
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
        raise ValueError("no navigable ice-front face with inflow found for an automatic start: "
                         "give the release point with --start X,Y,Z")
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
        raise ValueError(f"--start {start[0]:g},{start[1]:g},{z:g} is not in navigable water: "
                         f"{where}")
    if any(r.contains(geo, x, y, z) for r in regions):
        raise ValueError(f"--start {start[0]:g},{start[1]:g},{z:g} lies inside the end region")
    return x, y, z


def _hash(*parts) -> str:
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- planning
def solve_cached(cavity: Cavity, regions: list[Region], planner: PlannerConfig,
                 vehicle: VehicleConfig, cache_dir: Path,
                 progress: bool = True) -> tuple[PolicyStore, dict, bool]:
    """The solved policy for these inputs, from the stage cache when it holds it.

    Returns the store, the planning report and whether the policy came from the cache.
    """
    cache_dir.mkdir(parents=True, exist_ok=True)
    region_record = [r.describe() for r in regions]
    stats_key = _hash("flowstats", cavity.fingerprint, region_record, planner.stride_xy_m,
                      planner.stride_z_m, planner.sample_fraction, vehicle.depth_rating_m)
    policy_key = _hash("policy", stats_key, planner.model_dump(), vehicle.model_dump())
    policy_path = cache_dir / f"policy-{policy_key}.nc"
    if policy_path.exists():
        store = PolicyStore.load(policy_path)
        log.info("policy loaded from the stage cache (%s)", policy_path.name)
        return store, {"stages_s": {}, "from_cache": True, "path": str(policy_path)}, True
    store, report = plan(cavity, regions, planner, vehicle, progress=progress,
                         input_hash=policy_key,
                         flow_statistics_cache=cache_dir / f"flowstats-{stats_key}.nc")
    store.save(policy_path)
    report["path"] = str(policy_path)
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


def solve_guidance(cavity: Cavity, *, out_dir: Path, target=None,
                   planner: PlannerConfig | None = None, vehicle: VehicleConfig | None = None,
                   progress: bool = True) -> str:
    """``icenav solve``: build and solve the MDP, keep the policy store; returns a summary."""
    planner = planner or PlannerConfig()
    vehicle = vehicle or VehicleConfig()
    regions = resolve_regions(cavity, planner, target)
    for r in regions:
        log.info("end region: %s", r.description)
    store, report, _ = solve_cached(cavity, regions, planner, vehicle, Path(out_dir) / "cache",
                                    progress)
    out = Path(out_dir)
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


def run_experiment(cavity: Cavity, *, out_dir: Path, experiment: ExperimentConfig | None = None,
                   planner: PlannerConfig | None = None, vehicle: VehicleConfig | None = None,
                   localisation: LocalisationConfig | None = None,
                   start: tuple[float, float, float] | None = None,
                   target: tuple[float, ...] | None = None,
                   progress: bool = True) -> ExperimentResult:
    """Run the paper's protocol on ``cavity`` and write every output into ``out_dir``.

    Args:
        cavity: the cavity (its flow is the truth the vehicles drift in).
        out_dir: output folder (created); the stage cache lives in ``out_dir/cache``.
        experiment, planner, vehicle, localisation: parameters (defaults: ``icenav.config``).
        start: release point in the dataset's coordinates (x, y, z), or None for automatic.
        target: end-region box in the dataset's coordinates, or None for the grounding zone.
        progress: show progress bars.
    """
    experiment = experiment or ExperimentConfig()
    planner = planner or PlannerConfig()
    vehicle = vehicle or VehicleConfig()
    localisation = localisation or LocalisationConfig()
    if experiment.cyclic and not cavity.flow.cyclic:
        raise ValueError("--cyclic was given but the cavity was opened without it")
    experiment = experiment.model_copy(update={"cyclic": cavity.flow.cyclic})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    regions = resolve_regions(cavity, planner, target)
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
                                              progress)
    timings["planning"] = time.perf_counter() - clock
    log.info(_planning_summary(plan_report))

    controllers = build_controllers(cavity, store, experiment, vehicle, localisation)
    rollouts = {}
    diagnostics = {}
    for name, controller in controllers.items():
        clock = time.perf_counter()
        log.info("rollouts: %s (%d vehicles, %g days)", name, experiment.rollouts,
                 experiment.horizon_days)
        rollouts[name] = simulate(cavity, controller, start_xyz=start_local,
                                  n=experiment.rollouts, regions=regions, vehicle=vehicle,
                                  planner=planner, experiment=experiment, progress=progress)
        timings[f"rollouts_{name}"] = time.perf_counter() - clock
        if hasattr(controller, "diagnostics"):
            diagnostics[name] = controller.diagnostics()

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
        "controller_diagnostics": diagnostics,
    }
    summaries = summarise_all(rollouts)
    table_text = format_table(summaries)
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


def redraw_report(out_dir: Path) -> str:
    """``icenav report``: re-draw the table and trajectory figures of a finished run."""
    out = Path(out_dir)
    path = out / "trajectories.nc"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no trajectories here; is {out} an `icenav run` output?")
    rollouts = read_trajectories(path)
    summaries = summarise_all(rollouts)
    write_table(out, summaries)
    write_figures(out, rollouts, None)
    return format_table(summaries)
