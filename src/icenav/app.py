"""The commands of ``icenav`` as library calls: init, inspect, solve, run, sweep, report.

Each command takes a checked :class:`~icenav.config.Mission` (``icenav.mission.load_mission``),
takes the output folder's lock once (before it loads anything, so a second run into the same
folder stops at once), opens the dask cluster when asked, resolves the mission against its data
once, and hands the resolved mission to :mod:`icenav.experiment`. ``icenav.cli`` only parses
arguments and calls these.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from icenav.config import DataConfig, Mission
from icenav.errors import InputError, MissionError
from icenav.experiment import (
    ExperimentResult,
    FleetPlan,
    FullMissionResult,
    ReleasePlan,
    fly_full_mission,
    plan_fleet,
    plan_release,
    redraw_report,
    run_experiment,
    solve_guidance,
)
from icenav.mission import load_mission, resolve, write_mission
from icenav.mission.keys import parse_value
from icenav.ocean.dataset import validate_record
from icenav.ocean.summary import describe
from icenav.outputs import (
    output_folder,
    output_lock,
    outputs_in_progress,
    recorded_fingerprints,
    refuse_unfinished,
)
from icenav.report.sweep import SweepPoint, format_sweep, value_text, write_sweep


@contextlib.contextmanager
def open_client(scheduler: str | None, workers: int | None, worker_memory: str
                ) -> Iterator[Any]:
    """A dask client of ``scheduler`` or of a local cluster of ``workers`` processes
    (``worker_memory`` each), or None (in-process) when neither is given."""
    if scheduler is None and workers is None:
        yield None
        return
    from icenav.parallel import connect

    with connect(scheduler, workers, memory_limit=worker_memory) as client:
        yield client


def cluster_for(client: Any, data: DataConfig) -> Any:
    """The ``icenav.parallel.Cluster`` of ``client`` that opens ``data`` (None without one)."""
    if client is None:
        return None
    from icenav.parallel import CavityRecipe, Cluster, worker_cache_bytes

    return Cluster(client, CavityRecipe(data=data, cache_bytes=worker_cache_bytes(client)))


@contextlib.contextmanager
def open_cluster(data: DataConfig, scheduler: str | None, workers: int | None,
                 worker_memory: str) -> Iterator[Any]:
    """An ``icenav.parallel.Cluster`` on ``scheduler`` or a local cluster of ``workers``
    processes (``worker_memory`` each), or None (in-process) when neither is given."""
    with open_client(scheduler, workers, worker_memory) as client:
        yield cluster_for(client, data)


def init(path: str | Path, mission: Mission | None = None, *, overwrite: bool = False) -> Path:
    """``icenav init``: write ``mission`` (default: all defaults) as a commented mission file."""
    return write_mission(path, mission, overwrite=overwrite)


def inspect_data(mission: Mission, source: str = "mission") -> dict:
    """``icenav inspect``: the summary of the mission's data source, after the same scan of
    the whole record (NaN/Inf, implausible speeds) as ``run``.

    Raises:
        MissionError: the source cannot be opened, or holds NaN/Inf in a wet cell (naming the
            variable, snapshot and cell).
    """
    cavity = resolve(mission, "data", source).cavity
    try:
        validate_record(cavity.dataset, cavity.source, mission.data.plausible)
    except InputError as error:
        raise MissionError([f"data.path: {error}"], source) from None
    return describe(cavity)


def solve(mission: Mission, out_dir: str | Path, *, progress: bool = True,
          source: str = "mission", scheduler: str | None = None, workers: int | None = None,
          worker_memory: str = "2GB") -> str:
    """``icenav solve``: check the mission, then build and solve the MDP in ``out_dir`` (the
    flow statistics on dask workers with ``scheduler`` / ``workers``, as in ``run``)."""
    with output_lock(out_dir):
        resolved = resolve(mission, "solve", source)
        with open_cluster(mission.data, scheduler, workers, worker_memory) as dask_cluster:
            return solve_guidance(resolved, out_dir, progress=progress, cluster=dask_cluster)


def run(mission: Mission, out_dir: str | Path, *, progress: bool = True,
        source: str = "mission", scheduler: str | None = None, workers: int | None = None,
        worker_memory: str = "2GB") -> ExperimentResult:
    """``icenav run``: check the mission, then run the experiment into ``out_dir``.

    The output folder's lock is taken first, so a second run into the same folder stops
    before it loads anything; the stages cached in ``<out>/cache`` make a rerun resume.
    ``scheduler`` (a dask scheduler address or scheduler file) or ``workers`` (a local cluster
    of that many processes, ``worker_memory`` each) run the flow statistics and the rollouts
    on dask workers (``icenav.parallel``), with the same results; these are run options, not
    mission keys, since they do not change any result.
    """
    with output_lock(out_dir):
        resolved = resolve(mission, "run", source)
        with open_cluster(mission.data, scheduler, workers, worker_memory) as dask_cluster:
            return run_experiment(resolved, out_dir, progress=progress, cluster=dask_cluster)


def release(mission: Mission, out_dir: str | Path, *, progress: bool = True,
            source: str = "mission") -> ReleasePlan:
    """``icenav release``: check the mission, then plan where to release the floats into
    ``out_dir`` (``icenav.experiment.release``; the stage cache in ``<out>/cache``)."""
    with output_lock(out_dir):
        resolved = resolve(mission, "run", source)
        return plan_release(resolved, out_dir, progress=progress)


def fleet(mission: Mission, out_dir: str | Path, *, progress: bool = True,
          source: str = "mission") -> FleetPlan:
    """``icenav fleet``: check the mission, then split a fleet over its end regions and fly it
    into ``out_dir`` (``icenav.experiment.fleet``; the stage cache in ``<out>/cache``)."""
    with output_lock(out_dir):
        resolved = resolve(mission, "run", source)
        return plan_fleet(resolved, out_dir, progress=progress)


def full_mission(mission: Mission, out_dir: str | Path, *, progress: bool = True,
                 source: str = "mission") -> FullMissionResult:
    """``icenav full-mission``: check the mission, then fly ingress, dwell and egress into
    ``out_dir`` (``icenav.experiment.full_mission``; the stage cache in ``<out>/cache``)."""
    with output_lock(out_dir):
        resolved = resolve(mission, "run", source)
        return fly_full_mission(resolved, out_dir, progress=progress)


@dataclass(frozen=True)
class SweepResult:
    """What ``icenav sweep`` made.

    Attributes:
        keys: the mission keys swept (each set to every value).
        points: (value, per-policy summaries) of each run, in sweep order.
        runs: each run's folder, relative to ``out_dir``.
        table_text: the sweep table (``sweep.txt``).
        out_dir: the sweep's folder.
    """

    keys: tuple[str, ...]
    points: tuple[SweepPoint, ...]
    runs: tuple[str, ...]
    table_text: str
    out_dir: Path


def sweep_folder_name(keys: Sequence[str], value: Any) -> str:
    """The run folder of one value: the keys' last names and the value, e.g.
    ``sigma_x_m,sigma_y_m=500``."""
    text = f"{','.join(k.split('.')[-1] for k in keys)}={value_text(value)}"
    return re.sub(r"[^A-Za-z0-9_.,=+\-]", "_", text)


def sweep(keys: Sequence[str], values: Sequence[str], out_dir: str | Path, *,
          config: str | Path | None = None, sets: Sequence[str] = (),
          overrides: Mapping[str, Any] | None = None, progress: bool = True,
          source: str = "mission", scheduler: str | None = None, workers: int | None = None,
          worker_memory: str = "2GB") -> SweepResult:
    """``icenav sweep``: ``icenav run`` for each value (a TOML value) of the mission keys
    ``keys`` (all set to it), each into its own folder of ``out_dir``, then one table and figure
    of the reached fractions against the value (``icenav.report.sweep``).

    Every mission is checked, against its data too, before anything runs. The runs share one
    stage cache (``out_dir/cache``; each run's ``cache`` links to it), so the flow statistics
    and the policy are computed once for all values of keys they do not depend on (the
    localisation, the rollouts, the seed) and once per value otherwise. ``out_dir`` is marked
    incomplete until the sweep's table is written.

    Raises:
        MissionError: listing every problem of every value (a swept key also given by
            ``sets`` or ``overrides``, a repeated value, a value a key does not allow, data that
            do not fit).
    """
    keys = tuple(k.strip() for k in keys)
    problems = []
    given = {s.partition("=")[0].strip() for s in sets} | set(overrides or {})
    problems += [f"{key}: swept, so it cannot also be set by --set or an option"
                 for key in keys if key in given]
    if not keys or not values:
        problems.append("sweep: give the mission key(s) and at least one value")
    parsed = []
    for text in values:
        try:
            parsed.append(parse_value(text))
        except MissionError as error:
            problems += [f"value {text}: {p}" for p in error.problems]
    texts = [value_text(v) for v in parsed]
    problems += [f"value {t}: given twice" for k, t in enumerate(texts) if t in texts[:k]]
    missions = []
    for text in values:
        try:
            missions.append(load_mission(config, sets=[*sets, *(f"{k}={text}" for k in keys)],
                                         overrides=overrides))
        except MissionError as error:
            problems += [f"{' = '.join(keys)} = {text}: {p}" for p in error.problems]
    if problems:
        raise MissionError(problems, source)
    out = output_folder(out_dir)
    names = [sweep_folder_name(keys, v) for v in parsed]
    with output_lock(out):
        resolved = []
        for mission, text in zip(missions, values, strict=True):
            try:
                resolved.append(resolve(mission, "run", source))
            except MissionError as error:
                problems += [f"{' = '.join(keys)} = {text}: {p}" for p in error.problems]
        if problems:
            raise MissionError(problems, source)
        (out / "cache").mkdir(exist_ok=True)
        points: list[SweepPoint] = []
        with open_client(scheduler, workers, worker_memory) as client, \
                outputs_in_progress(out, "sweep") as outputs:
            for value, name, checked in zip(parsed, names, resolved, strict=True):
                run_dir = output_folder(out / name)
                link = run_dir / "cache"
                if not link.is_symlink():
                    link.symlink_to(Path("..") / "cache", target_is_directory=True)
                with output_lock(run_dir):
                    result = run_experiment(checked, run_dir, progress=progress,
                                            cluster=cluster_for(client, checked.mission.data))
                points.append((value, result.results["policies"]))
            outputs.add(*write_sweep(out, keys, points, names))
    return SweepResult(keys, tuple(points), tuple(names), format_sweep(keys, points), out)


def report(out_dir: str | Path, *, config: str | Path | None = None, sets: Sequence[str] = (),
           overrides: Mapping[str, Any] | None = None) -> str:
    """``icenav report``: re-draw the table and figures of a finished run without recomputing.

    The cavity background (and the end-region outlines) come from the data source of the
    folder's ``mission.toml`` (or ``config``, with ``sets`` and ``overrides``), provided it
    still opens and has the fingerprint the run recorded; otherwise the figures are drawn
    without it and the returned text says why.
    """
    out = Path(out_dir)
    refuse_unfinished(out, "report")
    if not (out / "trajectories.nc").is_file():
        raise InputError(f"{out}: no trajectories.nc here; is it the output folder of a "
                         "finished `icenav run`?")
    mission_file = Path(config) if config is not None else out / "mission.toml"
    notes = []
    cavity, regions, model, model_regions = None, (), None, None
    with output_lock(out):
        if not mission_file.is_file() and config is None:
            notes.append(f"no {mission_file.name} in {out}, so the data source is unknown: "
                         "figures drawn without the cavity background")
        else:
            try:
                mission = load_mission(mission_file, sets=sets, overrides=overrides)
                resolved = resolve(mission, "regions", str(mission_file))
            except MissionError as error:
                notes.append(f"the data source is unavailable ({error}): figures drawn without "
                             "the cavity background")
            else:
                recorded = recorded_fingerprints(out).get("data")
                if recorded is not None and recorded != resolved.cavity.fingerprint:
                    notes.append(f"the data at {resolved.cavity.source} changed since the run "
                                 "(its fingerprint differs): figures drawn without the cavity "
                                 "background")
                else:
                    cavity, regions = resolved.cavity, resolved.regions
                    model, model_regions = resolved.model, resolved.model_regions
        text = redraw_report(out, cavity=cavity, regions=regions, model=model,
                             model_regions=model_regions)
    return "\n".join([text, *notes])
