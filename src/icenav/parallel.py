"""Scale-out on dask: flow statistics and Monte Carlo rollouts on any dask.distributed cluster.

Without a cluster everything runs in-process (the default path of ``plan`` and ``simulate``).
With one (``connect``: a scheduler address, or a ``LocalCluster`` of N worker processes with a
memory limit each), :class:`Cluster` splits the work so each task is small and independent:

- Flow statistics: the sampled snapshot indices (``sample_indices``) are cut into chunks; each
  task reopens the cavity on its worker from a picklable :class:`CavityRecipe` (the mission's
  ``DataConfig``: a path + delta_t + cyclic, or the synthetic scenario's parameters, which the
  worker regenerates; or a small in-memory dataset) and returns the (n_states, chunk) float32
  blocks of dx/dt and dy/dt, computed by ``flowstats.sample_snapshots`` exactly as in-process.
  The blocks are written into the result in order as they arrive: the statistics are bitwise
  those of ``FlowStatistics.compute``.
- Rollouts: vehicles are split into slices of ids (``simulate(..., vehicle_ids=...)``, whose
  counter-based random streams make a vehicle's result independent of its batch); each task
  builds its controller on the worker from the shipped ``PolicyStore``. Release times are drawn
  on the client and the slices cut in release order, so a task flies a stretch of the record
  and its snapshot cache slides along it; the rows are put back in id order: those of one
  ``simulate`` call with the same seed.

Memory (per worker): the cavity's grid and masks, the snapshot cache (``CavityRecipe.
cache_bytes``, the ``FlowField`` budget, at least two snapshots of U, V, W), and one task's
block, n_states × chunk × 8 bytes (``Cluster.task_bytes`` bounds it). It does not grow with the
record length. The client holds the assembled samples, n_states × n_samples × 8 bytes.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from tqdm import tqdm

from icenav.config import (
    DataConfig,
    ExperimentConfig,
    LocalisationConfig,
    PlannerConfig,
    VehicleConfig,
)
from icenav.errors import InputError
from icenav.guidance.registry import build_controller
from icenav.ocean.cavity import Cavity
from icenav.ocean.flow import FlowField, sample_indices
from icenav.ocean.geometry import Geometry
from icenav.ocean.sources import open_source
from icenav.planning.flowstats import FlowStatistics, sample_snapshots
from icenav.simulation.integrate import max_horizontal_speed, share_max_horizontal_speed
from icenav.simulation.montecarlo import release_order, release_times, simulate
from icenav.simulation.outcomes import Rollouts
from icenav.simulation.sensing import sensor_for
from icenav.streams import VehicleStreams

#: Default bound on the bytes one flow-statistics task returns (its u and v blocks).
DEFAULT_TASK_BYTES = 64 * 1024**2


# ----------------------------------------------------------------------------- the cavity
@dataclass(frozen=True, eq=False)
class CavityRecipe:
    """How a worker opens the cavity: picklable, small, reopened once per worker process.

    Attributes:
        data: the data source (``icenav.config.DataConfig``): a path (MITgcm folder, .nc,
            .zarr) with delta_t and cyclic, or the synthetic scenario's parameters.
        dataset: alternatively an in-memory cavity dataset (shipped whole: small data only).
        cyclic: for ``dataset``: loop the record (None: from its attributes).
        cache_bytes: byte budget of the worker's snapshot cache (``FlowField``); None: default.
    """

    data: DataConfig | None = None
    dataset: xr.Dataset | None = None
    cyclic: bool | None = None
    cache_bytes: int | None = None

    def __post_init__(self):
        if (self.data is None) == (self.dataset is None):
            raise ValueError("CavityRecipe: give exactly one of data (a DataConfig) and dataset")
        if self.cache_bytes is not None and self.cache_bytes <= 0:
            raise ValueError(f"CavityRecipe: cache_bytes must be positive, got {self.cache_bytes}")

    @property
    def key(self) -> str:
        """A content token (tells a worker's opened cavities apart)."""
        from dask.base import tokenize

        data = None if self.data is None else self.data.model_dump_json()
        return tokenize(data, self.dataset, self.cyclic, self.cache_bytes)

    def open(self):
        """The ``Cavity`` (opened once per process and recipe, then reused)."""
        key = self.key
        cavity = _OPENED.get(key)
        if cavity is None:
            cavity = self._open()
            _OPENED.clear()  # one cavity per worker at a time keeps worker memory bounded
            _OPENED[key] = cavity
        return cavity

    def _open(self):
        if self.data is not None:
            cavity = open_source(self.data)
        else:
            cavity = Cavity(self.dataset, cyclic=self.cyclic)
        if self.cache_bytes is not None:
            cavity.flow = FlowField(cavity.dataset, cavity.grid, cyclic=cavity.flow.cyclic,
                                    where=cavity.source, cache_bytes=self.cache_bytes)
        return cavity


_OPENED: dict[str, object] = {}


# ----------------------------------------------------------------------------- clients
@contextmanager
def connect(scheduler: str | None = None, workers: int | None = None, *,
            memory_limit: str | int = "2GB", threads_per_worker: int = 1,
            processes: bool = True) -> Iterator[object | None]:
    """A ``distributed.Client`` for the block, or None (in-process) when neither is given.

    Args:
        scheduler: address of a running dask scheduler (``tcp://host:8786``, e.g. one started
            by dask-jobqueue on an HPC system), or a scheduler file (``*.json``).
        workers: start a ``LocalCluster`` of this many workers instead.
        memory_limit: per worker of the local cluster (dask's "2GB" strings, or bytes).
        threads_per_worker: threads per local worker.
        processes: local workers as processes (True) or threads of this process.
    """
    if scheduler is not None and workers is not None:
        raise ValueError("give a scheduler address or a number of local workers, not both")
    if scheduler is None and workers is None:
        yield None
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("running on a dask cluster (--workers, --scheduler) needs the "
                         "'distributed' package: pip install 'icenav[cluster]'") from None

    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:  # dask's chatter with -v only
        logging.getLogger("distributed").setLevel(logging.WARNING)
    if scheduler is not None:
        if scheduler.endswith(".json"):
            client = Client(scheduler_file=scheduler)
        else:
            client = Client(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive number of workers, got {workers!r}")
    with LocalCluster(n_workers=workers, threads_per_worker=threads_per_worker,
                      processes=processes, memory_limit=memory_limit,
                      dashboard_address=":0", silence_logs=logging.ERROR) as cluster, \
            Client(cluster) as client:
        yield client


def n_workers(client) -> int:
    """Workers connected to ``client`` now (at least 1)."""
    return max(1, len(client.scheduler_info(n_workers=-1).get("workers", {})))


def worker_cache_bytes(client, fraction: float = 0.25) -> int | None:
    """A snapshot-cache budget for the workers: ``fraction`` of the smallest worker memory
    limit, bytes (None when the workers have no limit: ``FlowField``'s default)."""
    limits = [w.get("memory_limit") or 0
              for w in client.scheduler_info(n_workers=-1).get("workers", {}).values()]
    if not limits or min(limits) <= 0:
        return None
    return int(min(limits) * fraction)


# ----------------------------------------------------------------------------- tasks
def _flow_block(recipe: CavityRecipe, x, y, z, indices) -> tuple[np.ndarray, np.ndarray]:
    return sample_snapshots(recipe.open().flow, x, y, z, indices)


def _rollout_block(recipe: CavityRecipe, store, statistics, model: Geometry | None,
                   policy: str, ids: np.ndarray, max_speed_m_s: float, kwargs: dict
                   ) -> Rollouts:
    """Vehicles ``ids`` flown in the recipe's cavity; their controller decides on the planning
    model's geometry ``model`` (its frame), or on the cavity's own when None."""
    cavity = recipe.open()
    share_max_horizontal_speed(cavity, max_speed_m_s)
    localisation: LocalisationConfig = kwargs["localisation"]
    controller = build_controller(policy, store, cavity.geometry if model is None else model,
                                  kwargs["experiment"], kwargs["vehicle"], localisation,
                                  statistics=statistics,
                                  decision_period_s=kwargs["planner"].decision_period_s,
                                  sources_xy=kwargs["model_sources_xy"],
                                  truth_grid=None if model is None else cavity.grid)
    rest = {k: v for k, v in kwargs.items()
            if k not in ("localisation", "sources_xy", "model_sources_xy")}
    sensor = sensor_for(policy, localisation, geometry=cavity.geometry,
                        sources_xy=kwargs["sources_xy"])
    return simulate(cavity, controller, sensor=sensor, n=int(ids.size), vehicle_ids=ids,
                    progress=False, **rest)


def _gather_in_order(client, futures: Sequence, on_result: Callable[[int, object], None],
                     progress: bool, description: str) -> None:
    """Call ``on_result(k, result)`` for each future as it completes (frees it right away)."""
    from distributed import as_completed

    order = {f.key: k for k, f in enumerate(futures)}
    with tqdm(total=len(futures), desc=description, unit="task", disable=not progress,
              leave=False) as bar:
        for future in as_completed(futures):
            on_result(order[future.key], future.result())
            future.release()
            bar.update(1)


# ----------------------------------------------------------------------------- the cluster
@dataclass
class Cluster:
    """Work of one run on a dask.distributed client.

    Attributes:
        client: a ``distributed.Client`` (``connect``).
        recipe: how workers open the cavity.
        snapshots_per_task: sampled snapshots per flow-statistics task; None: about four tasks
            per worker, within ``task_bytes``.
        task_bytes: bound on the u and v blocks one flow-statistics task returns, bytes.
        vehicles_per_task: vehicles per rollout task; None: about two tasks per worker.
    """

    client: object
    recipe: CavityRecipe
    snapshots_per_task: int | None = None
    task_bytes: int = DEFAULT_TASK_BYTES
    vehicles_per_task: int | None = None
    _scattered: dict = field(default_factory=dict, repr=False)

    def _shared(self, name: str, value):
        """``value`` scattered to every worker once per run (a future), keyed by ``name``."""
        held = self._scattered.get(name)
        if held is None or held[0] is not value:
            future = self.client.scatter(value, broadcast=True, hash=False)
            held = self._scattered[name] = (value, future)
        return held[1]

    def snapshot_chunks(self, indices: np.ndarray, n_states: int) -> list[np.ndarray]:
        """The sampled snapshot indices cut into consecutive chunks, one per task."""
        per_task = self.snapshots_per_task
        if per_task is None:
            per_task = math.ceil(indices.size / (4 * n_workers(self.client)))
            per_task = min(per_task, max(1, self.task_bytes // (8 * max(1, n_states))))
        if per_task < 1:
            raise ValueError(f"snapshots_per_task must be positive, got {per_task}")
        return [indices[k:k + per_task] for k in range(0, indices.size, per_task)]

    def flow_statistics(self, lattice, flow, sample_fraction: float, *, progress: bool = True,
                        input_hash: str = "") -> FlowStatistics:
        """``FlowStatistics.compute`` on the cluster (same arguments, bitwise the same result).

        ``flow`` is the client's view of the record (its times); the workers read the data.
        """
        indices = sample_indices(len(flow.times), sample_fraction)
        x, y, z = lattice.state_positions()
        u = np.empty((x.size, indices.size), dtype=np.float32)
        v = np.empty_like(u)
        chunks = self.snapshot_chunks(indices, x.size)
        starts = np.cumsum([0] + [c.size for c in chunks])
        recipe = self._shared("recipe", self.recipe)
        points = self.client.scatter([x, y, z], broadcast=True, hash=False)
        futures = [self.client.submit(_flow_block, recipe, *points, chunk, pure=False)
                   for chunk in chunks]

        def place(k: int, block) -> None:
            u[:, starts[k]:starts[k + 1]], v[:, starts[k]:starts[k + 1]] = block

        _gather_in_order(self.client, futures, place, progress, "flow statistics")
        return FlowStatistics(u=u, v=v, snapshot_index=indices,
                              snapshot_time=np.asarray(flow.times, dtype=np.float64)[indices],
                              state_x=x, state_y=y, state_z=z,
                              sample_fraction=float(sample_fraction), input_hash=input_hash)

    def simulate(self, policy: str, store, *, cavity, start_xyz, n: int, regions,
                 vehicle: VehicleConfig, planner: PlannerConfig, experiment: ExperimentConfig,
                 localisation: LocalisationConfig, statistics: FlowStatistics | None = None,
                 sources_xy: np.ndarray | None = None, model: Geometry | None = None,
                 model_sources_xy: np.ndarray | None = None, start_times=None,
                 progress: bool = True) -> Rollouts:
        """``simulate`` of ``n`` vehicles under ``policy`` (an ``ExperimentConfig.policies``
        name; its controller is built on the workers from ``store`` and, for a particle
        belief, the flow ``statistics`` and acoustic sources), split across the workers; the
        rows are those of one in-process run with the same seed.

        ``model``: the geometry of a planning model other than the flown record: the
        controller decides in its frame (``guidance.frame.ModelFrameController``), with the
        acoustic sources at ``model_sources_xy`` there; ``sources_xy`` are the sources in the
        flown record's frame, where the sensor hears them.

        ``cavity`` is the client's view of the record the workers fly in: the release times
        are drawn here and the vehicles cut into slices in release order, so each task flies
        a stretch of the record (``release_batches``) rather than all of it; the record's
        fastest current (which sizes the internal step) is scanned once here and shipped.
        """
        ids = np.arange(n)
        streams = VehicleStreams.from_seed(experiment.seed, ids)
        t0 = release_times(cavity.flow, experiment, streams, start_times)
        ordered = release_order(cavity.flow, t0)
        per_task = self.vehicles_per_task or math.ceil(n / (2 * n_workers(self.client)))
        slices = [ordered[k:k + per_task] for k in range(0, n, per_task)]
        start = np.asarray(start_xyz, dtype=np.float64)
        recipe = self._shared("recipe", self.recipe)
        shipped = self._shared("store", store)
        flow_model = None if statistics is None else self._shared("statistics", statistics)
        planning_geometry = None if model is None else self._shared("model", model)
        speed = max_horizontal_speed(cavity)
        futures = []
        for part in slices:
            kwargs = {"start_xyz": start if start.shape == (3,) else start[part],
                      "regions": list(regions), "vehicle": vehicle, "planner": planner,
                      "experiment": experiment, "localisation": localisation,
                      "sources_xy": sources_xy,
                      "model_sources_xy": sources_xy if model is None else model_sources_xy,
                      "start_times": t0[part]}
            futures.append(self.client.submit(_rollout_block, recipe, shipped, flow_model,
                                              planning_geometry, policy, part, speed, kwargs,
                                              pure=False))
        parts: list[Rollouts | None] = [None] * len(futures)

        def keep(k: int, result) -> None:
            parts[k] = result

        _gather_in_order(self.client, futures, keep, progress, policy)
        return Rollouts.concatenate(parts).take(np.argsort(np.concatenate(slices)))


# ----------------------------------------------------------------------------- sweeps
def sweep(function: Callable, settings: Sequence[Mapping], *, client=None,
          **common) -> list:
    """``function(**common, **setting)`` for each setting, results in the settings' order.

    A parameter sweep (localisation σ, lattice stride, sample fraction, decision period δ,
    ...): each setting is one task on ``client``'s workers, or run here in turn without a
    client. ``function`` and the arguments must pickle (a module-level function, configs,
    recipes); large shared arguments are best given as ``client.scatter`` futures.
    """
    if client is None:
        return [function(**common, **setting) for setting in settings]
    futures = [client.submit(function, pure=False, **common, **setting) for setting in settings]
    return client.gather(futures)


__all__ = ["CavityRecipe", "Cluster", "connect", "n_workers", "sweep", "worker_cache_bytes"]
