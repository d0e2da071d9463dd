"""The stage cache of an output folder (``<out>/cache``): the one owner of every cached stage.

Each stage is stored under a name that carries a hash of exactly what it depends on, and is
checked against that hash when loaded:

- the record scan (NaN/Inf in wet cells): once per data fingerprint (``record-ok-*.json``);
- the flow statistics: the data fingerprint, the extent of the end regions (not their rewards),
  the lattice strides, the sample fraction, the sea margin and the depth rating
  (``flowstats-<statistics key>.nc``);
- the policy: the statistics key, the regions' rewards, every planner and vehicle parameter
  (``policy-<policy key>.nc``).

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

from icenav.atomic import write_text
from icenav.config import PlannerConfig, VehicleConfig
from icenav.ocean.cavity import Cavity
from icenav.ocean.dataset import validate_record
from icenav.ocean.regions import Region
from icenav.planning import FlowStatistics, Lattice, PolicyStore, plan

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
    def check_record(self, cavity: Cavity) -> None:
        """Scan the whole record for NaN or Inf in wet cells (``validate_record``, chunk by
        chunk, so memory stays bounded), once per data fingerprint.

        Raises:
            CavityDataError: naming the variable, snapshot and cell.
        """
        marker = self.folder / f"record-ok-{cavity.fingerprint[:16]}.json"
        if marker.exists():
            return
        clock = time.perf_counter()
        validate_record(cavity.dataset, cavity.source)
        log.info("record scanned for NaN/Inf: clean (%d snapshots, %.1f s)",
                 cavity.flow.times.size, time.perf_counter() - clock)
        self.folder.mkdir(parents=True, exist_ok=True)
        write_text(marker, json.dumps({"source": cavity.source, "fingerprint": cavity.fingerprint,
                                       "snapshots": int(cavity.flow.times.size)}) + "\n")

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

    def plan(self, cavity: Cavity, lattice: Lattice, regions: list[Region] | tuple[Region, ...],
             planner: PlannerConfig, vehicle: VehicleConfig, *, progress: bool = True,
             sampler=None) -> PlanningStages:
        """The flow statistics and the solved policy for these inputs, each from the cache
        when it holds it for exactly its own inputs, else computed (``planning.plan``) and
        stored.

        ``sampler``: computes the flow statistics (``icenav.parallel.Cluster.flow_statistics``;
        None: in-process; the same bits either way, so the keys do not depend on it).
        """
        self.folder.mkdir(parents=True, exist_ok=True)
        statistics_key = self.statistics_key(cavity, regions, planner, vehicle)
        policy_key = self.policy_key(statistics_key, regions, planner, vehicle)
        statistics_path = self.folder / f"flowstats-{statistics_key}.nc"
        policy_path = self.folder / f"policy-{policy_key}.nc"
        paths = {"path": str(policy_path), "flow_statistics_path": str(statistics_path)}

        statistics = self._cached_statistics(statistics_path, statistics_key, lattice, planner)
        statistics_from_cache = statistics is not None
        sampling_s = 0.0
        if statistics is None:
            clock = time.perf_counter()
            compute = FlowStatistics.compute if sampler is None else sampler
            statistics = compute(lattice, cavity.flow, planner.sample_fraction,
                                 progress=progress, input_hash=statistics_key)
            statistics.save(statistics_path)
            sampling_s = time.perf_counter() - clock
        else:
            log.info("flow statistics loaded from the stage cache (%s)", statistics_path.name)

        store = self._cached_policy(policy_path, policy_key)
        if store is not None:
            log.info("policy loaded from the stage cache (%s)", policy_path.name)
            return PlanningStages(store, statistics, {"stages_s": {}, **paths},
                                  statistics_from_cache, True)
        store, _, report = plan(cavity, lattice, planner, vehicle, flow_statistics=statistics,
                                progress=progress, input_hash=policy_key)
        store.save(policy_path)
        stages = report["stages_s"]
        stages["flow_statistics"] = sampling_s
        stages["total"] = sum(v for k, v in stages.items() if k != "total")
        return PlanningStages(store, statistics, {**report, **paths}, statistics_from_cache,
                              False)
