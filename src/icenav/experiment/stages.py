"""The stage cache of an output folder (``<out>/cache``): the one owner of every cached stage.

Each stage is stored under a name that carries a hash of exactly what it depends on, and is
checked against that hash when loaded:

- the record scan (NaN/Inf in wet cells, implausible speeds): once per data fingerprint and
  plausibility bounds (``record-ok-*.json``);
- the flow statistics: the data fingerprint, the extent of the end regions (not their rewards),
  the lattice strides, the sample fraction, the sea margin and the depth rating
  (``flowstats-<statistics key>.nc``);
- the policy: the statistics key, the regions' rewards, every planner and vehicle parameter
  (``policy-<policy key>.nc``); the worst case of one plan per record (``plan.combine =
  "worst"``): the keys of those plans, each cached as a policy of its own; their persistent
  regimes (``"switching"``): those keys, the records' leaving probabilities and weights;
- the clairvoyant oracle: its method's version, the truth's fingerprint and cyclicity, the end
  regions' extent, the release points and times, the oracle's lattice strides, the sea margin,
  the decision period, the vehicle's rates, time constant and rating, the horizon, and the
  integrator and step of its plan's flight (``oracle-<key>.json``, with the arrivals of that
  flight).

So a change that only the policy depends on (the discount, a reward, the ascent energy, ...)
reuses the flow statistics, the costliest planning stage, and solves again; any changed input
of the statistics samples them again. A run stopped by Ctrl-C or a kill resumes from its last
finished stage when rerun; every file is written under a temporary name and renamed into place,
so no final name ever holds a truncated file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from icenav.atomic import write_text
from icenav.config import ExperimentConfig, PlannerConfig, PlausibilityConfig, VehicleConfig
from icenav.ocean.cavity import Cavity
from icenav.ocean.dataset import validate_record
from icenav.ocean.fingerprint import changed_files
from icenav.ocean.regions import Region
from icenav.planning import (
    FlowStatistics,
    GuidanceMDP,
    Lattice,
    PolicyStore,
    plan,
    regime_switching,
    worst_case,
)
from icenav.simulation.montecarlo import SECONDS_PER_DAY
from icenav.simulation.oracle import ORACLE_METHOD, OracleArrivals, clairvoyant_arrivals

log = logging.getLogger("icenav")


def _hash(*parts) -> str:
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class PlanningStages:
    """The planning stages of a run, from the cache or computed.

    Attributes:
        store: the solved policy.
        flow_statistics: the velocity samples it was built on.
        report: ``planning.plan``'s report (empty ``stages_s`` when the policy was cached),
            with the paths of both files.
        statistics_from_cache: the flow statistics were loaded, not sampled.
        policy_from_cache: the policy was loaded, not solved.
    """

    store: PolicyStore
    flow_statistics: FlowStatistics
    report: dict
    statistics_from_cache: bool
    policy_from_cache: bool


class StageCache:
    """The stage cache in ``folder`` (see the module docstring).

    Attributes:
        folder: the cache folder (``<out>/cache``), created on first use.
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    # ------------------------------------------------------------------ keys
    @staticmethod
    def statistics_key(cavity: Cavity, regions: list[Region] | tuple[Region, ...],
                       planner: PlannerConfig, vehicle: VehicleConfig) -> str:
        """Hash of everything the flow statistics depend on."""
        return _hash("flowstats", cavity.fingerprint, [r.extent_record() for r in regions],
                     planner.stride_xy_m, planner.stride_z_m, planner.sample_fraction,
                     planner.sea_margin_km, vehicle.depth_rating_m)

    @staticmethod
    def policy_key(statistics_key: str, regions: list[Region] | tuple[Region, ...],
                   planner: PlannerConfig, vehicle: VehicleConfig) -> str:
        """Hash of everything the policy depends on."""
        return _hash("policy", statistics_key, [r.reward for r in regions], planner.model_dump(),
                     vehicle.model_dump())

    # ------------------------------------------------------------------ stages
    def check_record(self, cavity: Cavity, bounds: PlausibilityConfig) -> None:
        """Scan the whole record for NaN or Inf in wet cells and for implausible speeds
        (``validate_record``, chunk by chunk, so memory stays bounded), once per data
        fingerprint and bounds; the marker it leaves (``record-ok-*.json``) keeps the record's
        manifest, so a later run can say which files changed (:meth:`changed_files`).

        Raises:
            CavityDataError: naming the variable, snapshot and cell.
        """
        marker = self._record_marker(cavity.fingerprint)
        try:
            if json.loads(marker.read_text())["bounds"] == bounds.model_dump():
                return
        except (OSError, ValueError, KeyError, TypeError):
            pass
        clock = time.perf_counter()
        validate_record(cavity.dataset, cavity.source, bounds)
        log.info("record scanned for NaN/Inf and implausible speeds: clean (%d snapshots, "
                 "%.1f s)", cavity.flow.times.size, time.perf_counter() - clock)
        self.folder.mkdir(parents=True, exist_ok=True)
        write_text(marker, json.dumps({"source": cavity.source, "fingerprint": cavity.fingerprint,
                                       "snapshots": int(cavity.flow.times.size),
                                       "bounds": bounds.model_dump(),
                                       "files": cavity.manifest}) + "\n")

    def _record_marker(self, fingerprint: str) -> Path:
        return self.folder / f"record-ok-{fingerprint[:16]}.json"

    def changed_files(self, cavity: Cavity, previous_fingerprint: str | None) -> list[str] | None:
        """The files of ``cavity``'s record that differ from those of the record scanned under
        ``previous_fingerprint`` in this cache (None: the same record, or no manifest of the
        earlier one is kept)."""
        if previous_fingerprint is None or previous_fingerprint == cavity.fingerprint:
            return None
        try:
            before = json.loads(self._record_marker(previous_fingerprint).read_text())["files"]
        except (OSError, ValueError, KeyError, TypeError):
            return None
        return changed_files(before, cavity.manifest)

    def _cached_statistics(self, path: Path, key: str, lattice: Lattice,
                           planner: PlannerConfig) -> FlowStatistics | None:
        if not path.exists():
            return None
        try:
            cached = FlowStatistics.load(path)
            cached.check_matches(lattice)
        except (OSError, ValueError, KeyError) as error:
            log.warning("the cached flow statistics %s cannot be used (%s); sampling again",
                        path, error)
            return None
        if cached.input_hash != key or cached.sample_fraction != planner.sample_fraction:
            log.warning("the cached flow statistics %s were made from other inputs; sampling "
                        "again", path)
            return None
        return cached

    def _cached_policy(self, path: Path, key: str) -> PolicyStore | None:
        if not path.exists():
            return None
        try:
            store = PolicyStore.load(path)
        except (OSError, ValueError, KeyError) as error:
            log.warning("the cached policy %s cannot be used (%s); solving again", path, error)
            return None
        if store.input_hash != key:
            log.warning("the cached policy %s was made from other inputs; solving again", path)
            return None
        return store

    def _statistics(self, record: Cavity, lattice: Lattice, regions, planner: PlannerConfig,
                    vehicle: VehicleConfig, progress: bool, sampler
                    ) -> tuple[FlowStatistics, str, Path, bool, float]:
        """One record's flow statistics: (statistics, key, path, from the cache, seconds)."""
        key = self.statistics_key(record, regions, planner, vehicle)
        path = self.folder / f"flowstats-{key}.nc"
        statistics = self._cached_statistics(path, key, lattice, planner)
        if statistics is not None:
            log.info("flow statistics loaded from the stage cache (%s)", path.name)
            return statistics, key, path, True, 0.0
        clock = time.perf_counter()
        compute = FlowStatistics.compute if sampler is None else sampler
        statistics = compute(lattice, record.flow, planner.sample_fraction, progress=progress,
                             input_hash=key)
        statistics.save(path)
        return statistics, key, path, False, time.perf_counter() - clock

    def _policy(self, cavity: Cavity, lattice: Lattice, regions, planner: PlannerConfig,
                vehicle: VehicleConfig, statistics: FlowStatistics, statistics_key: str,
                progress: bool) -> tuple[PolicyStore, dict, Path, bool]:
        """The policy solved on ``statistics``: (store, ``planning.plan``'s report (only
        ``stages_s``, empty, when cached), path, from the cache)."""
        key = self.policy_key(statistics_key, regions, planner, vehicle)
        path = self.folder / f"policy-{key}.nc"
        store = self._cached_policy(path, key)
        if store is not None:
            log.info("policy loaded from the stage cache (%s)", path.name)
            return store, {"stages_s": {}}, path, True
        store, _, report = plan(cavity, lattice, planner, vehicle, flow_statistics=statistics,
                                progress=progress, input_hash=key)
        store.save(path)
        return store, report, path, False

    def plan(self, cavity: Cavity, lattice: Lattice, regions: list[Region] | tuple[Region, ...],
             planner: PlannerConfig, vehicle: VehicleConfig, *, progress: bool = True,
             sampler=None, pool: tuple[Cavity, ...] = (), weights: tuple[float, ...] = (),
             split: int = 1, combine: str = "pool", regime_days: float | None = None
             ) -> PlanningStages:
        """The flow statistics and the solved policy for these inputs, each from the cache
        when it holds it for exactly its own inputs, else computed (``planning.plan``) and
        stored.

        ``sampler``: computes the flow statistics (``icenav.parallel.Cluster.flow_statistics``;
        None: in-process; the same bits either way, so the keys do not depend on it).
        ``pool``: records on ``cavity``'s grid planned on with its own (each cached apart),
        ``weights`` one per record of ``(cavity, *pool)`` (default equal); ``split``: each
        record cut into this many consecutive parts (``Cavity.time_parts``), each a record of
        its own with its record's weight shared in proportion to snapshots. ``combine``:
        "pool", one policy on the records' samples pooled; "worst", one policy per record
        (each cached) and their worst case (``planning.worst_case``), itself cached;
        "switching", those policies the start of the plan of persistent regimes
        (``planning.regime_switching``: regime k left with probability δ / its record's
        period per decision, or δ / ``regime_days``, its share of time the record's weight),
        itself cached. The statistics returned pool every record's samples either way.
        """
        self.folder.mkdir(parents=True, exist_ok=True)
        records = (cavity, *pool)
        weights = tuple(weights) or (1.0,) * len(records)
        if split > 1:
            parts_of = [record.time_parts(split) for record in records]
            weights = tuple(w * part.flow.times.size / record.flow.times.size
                            for record, parts, w in zip(records, parts_of, weights, strict=True)
                            for part in parts)
            records = tuple(part for parts in parts_of for part in parts)
        parts = [self._statistics(record, lattice, regions, planner, vehicle, progress,
                                  sampler) for record in records]
        statistics = FlowStatistics.combine([(part[0], w) for part, w in
                                             zip(parts, weights, strict=True)])
        statistics_from_cache = all(part[3] for part in parts)
        stages = {"flow_statistics": sum(part[4] for part in parts)}
        paths = {"flow_statistics_path": str(parts[0][2])}
        if combine == "pool":
            statistics_key = parts[0][1] if len(parts) == 1 else _hash(
                "pooled", [part[1] for part in parts], weights)
            store, report, path, cached = self._policy(cavity, lattice, regions, planner,
                                                       vehicle, statistics, statistics_key,
                                                       progress)
            if cached:
                return PlanningStages(store, statistics, {**report, "path": str(path), **paths},
                                      statistics_from_cache, True)
            stages = {**report["stages_s"], **stages}
        else:
            part_keys = [self.policy_key(part[1], regions, planner, vehicle) for part in parts]
            leave = tuple(min(1.0, planner.decision_period_s / (
                record.flow.period if regime_days is None else regime_days * SECONDS_PER_DAY))
                for record in records)
            key = (_hash("worst", part_keys) if combine == "worst" else
                   _hash("switching", part_keys, leave, weights))
            path = self.folder / f"policy-{key}.nc"
            store = self._cached_policy(path, key)
            if store is not None:
                log.info("policy loaded from the stage cache (%s)", path.name)
                return PlanningStages(store, statistics,
                                      {"stages_s": {}, "path": str(path), **paths},
                                      statistics_from_cache, True)
            solved = [self._policy(record, lattice, regions, planner, vehicle, part[0], part[1],
                                   progress) for record, part in zip(records, parts, strict=True)]
            for _, part_report, _, _ in solved:
                for name, seconds in part_report["stages_s"].items():
                    if name not in ("flow_statistics", "total"):
                        stages[name] = stages.get(name, 0.0) + seconds
            plans = [entry[0] for entry in solved]
            if combine == "worst":
                store = worst_case(plans, input_hash=key)
            else:
                clock = time.perf_counter()
                mdps = [GuidanceMDP.build(lattice, record.geometry, part[0], planner, vehicle)
                        for record, part in zip(records, parts, strict=True)]
                stages["mdp"] = stages.get("mdp", 0.0) + time.perf_counter() - clock
                store = regime_switching(mdps, plans, leave, weights,
                                         tolerance=planner.tolerance,
                                         max_iterations=planner.max_iterations,
                                         input_hash=key, progress=progress)
                stages["solve"] = stages.get("solve", 0.0) + store.solver["seconds"]
            store.save(path)
            report = {"lattice": lattice.describe(),
                      "mdp": {"combine": combine, "plans": len(solved),
                              "policy_paths": [str(entry[2]) for entry in solved]},
                      "solver": store.solver}
        stages["total"] = sum(v for k, v in stages.items() if k != "total")
        return PlanningStages(store, statistics,
                              {**report, "stages_s": stages, "path": str(path), **paths},
                              statistics_from_cache, False)

    def oracle(self, cavity: Cavity, regions: list[Region] | tuple[Region, ...], start_xyz,
               start_times: np.ndarray, planner: PlannerConfig, vehicle: VehicleConfig,
               experiment: ExperimentConfig, *, progress: bool = True
               ) -> tuple[OracleArrivals, bool]:
        """The clairvoyant oracle of these vehicles in ``cavity`` (``simulation.oracle``), from
        the cache when it holds it for exactly these inputs: (arrivals, from the cache)."""
        start = np.broadcast_to(np.asarray(start_xyz, dtype=np.float64),
                                (np.size(start_times), 3))
        times = np.asarray(start_times, dtype=np.float64)
        key = _hash(ORACLE_METHOD, cavity.fingerprint, cavity.flow.cyclic,
                    [r.extent_record() for r in regions],
                    hashlib.sha256(np.ascontiguousarray(start)).hexdigest(),
                    hashlib.sha256(np.ascontiguousarray(times)).hexdigest(),
                    planner.stride_xy_m, experiment.oracle_stride_z_m or planner.stride_z_m,
                    planner.sea_margin_km, planner.decision_period_s,
                    vehicle.ascent_rate_m_s, vehicle.descent_rate_m_s,
                    vehicle.depth_time_constant_s, vehicle.depth_rating_m,
                    experiment.horizon_days, experiment.integrator,
                    experiment.max_cell_fraction)
        path = self.folder / f"oracle-{key}.json"
        if path.exists():
            try:
                cached = json.loads(path.read_text())
                found = [np.array([np.nan if t is None else t for t in cached[name]],
                                  dtype=np.float64)
                         for name in ("arrival_time_s", "flown_arrival_time_s")]
                if cached["key"] != key or any(a.shape != times.shape for a in found):
                    raise ValueError("made for other inputs")
                log.info("oracle loaded from the stage cache (%s)", path.name)
                return OracleArrivals(*found, cached["resolution"], cached["seconds"]), True
            except (OSError, ValueError, KeyError, TypeError) as error:
                log.warning("the cached oracle %s cannot be used (%s); computing it again",
                            path, error)
        oracle = clairvoyant_arrivals(cavity, regions, start, times, planner=planner,
                                      vehicle=vehicle, experiment=experiment, progress=progress)
        self.folder.mkdir(parents=True, exist_ok=True)
        write_text(path, json.dumps({
            "key": key, "resolution": oracle.resolution, "seconds": oracle.seconds,
            **{name: [None if not np.isfinite(t) else float(t) for t in getattr(oracle, name)]
               for name in ("arrival_time_s", "flown_arrival_time_s")}}) + "\n")
        return oracle, False
