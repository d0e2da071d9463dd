"""Scale-out (``icenav.parallel``): the out-of-core flow statistics (dask-backed record, 1-snapshot
chunks, a cache of two snapshots) are bitwise those of the in-memory record; on a dask cluster of
2 worker processes the flow statistics and the rollouts of every policy are bitwise those of the
in-process path, and ``icenav run`` through a scheduler address writes the same results."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from support import HANG_GUARD_S, TINY_DOCUMENT

from icenav.app import run as run_mission
from icenav.app import solve as solve_mission
from icenav.cli import build_parser
from icenav.config import DataConfig, ExperimentConfig
from icenav.guidance.registry import build_controller
from icenav.mission import resolve, validate
from icenav.ocean.files import open_cavity
from icenav.ocean.flow import FlowField, sample_indices
from icenav.parallel import CavityRecipe, Cluster, connect, sweep
from icenav.planning import FlowStatistics, PolicyStore, plan
from icenav.simulation.montecarlo import simulate
from icenav.simulation.outcomes import ROW_FIELDS, Rollouts
from icenav.simulation.sensing import sensor_for

distributed = pytest.importorskip("distributed")

#: Clusters, subprocesses and end-to-end runs: the slow part of the suite (``-m "not slow"``
#: skips it).
pytestmark = pytest.mark.slow

MISSION = validate(TINY_DOCUMENT)


def bitwise_equal(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


@pytest.fixture(scope="module")
def tiny():
    """The tiny built-in mission resolved for a run: its cavity (numpy, in memory), end regions,
    lattice and start."""
    resolved = resolve(MISSION, "run")
    return resolved.cavity, list(resolved.regions), resolved.lattice, resolved.start


@pytest.fixture(scope="module")
def reference(tiny):
    """In-process, in-memory flow statistics of every snapshot (fraction 1)."""
    cavity, _, lattice, _ = tiny
    return FlowStatistics.compute(lattice, cavity.flow, 1.0, progress=False)


@pytest.fixture(scope="module")
def zarr_record(tiny, tmp_path_factory):
    """The tiny cavity written as Zarr, one snapshot per chunk."""
    cavity, _, _, _ = tiny
    path = tmp_path_factory.mktemp("zarr") / "tiny.zarr"
    cavity.dataset.chunk({"time": 1}).to_zarr(path, mode="w", consolidated=False)
    return path


@pytest.fixture(scope="module")
def client():
    """A local cluster of 2 worker processes, 1 GB each."""
    with connect(workers=2, memory_limit="1GB") as c:
        yield c


def test_out_of_core_statistics_equal_in_memory(tiny, reference, zarr_record):
    cavity, _, lattice, _ = tiny
    snapshot_bytes = sum(cavity.dataset[n].isel(time=0).nbytes for n in ("U", "V", "W"))
    for dataset in (cavity.dataset.chunk({"time": 1}), open_cavity(zarr_record).dataset):
        flow = FlowField(dataset, cavity.grid, cyclic=cavity.flow.cyclic,
                         cache_bytes=2 * snapshot_bytes)
        statistics = FlowStatistics.compute(lattice, flow, 1.0, progress=False)
        info = flow.cache_info()
        assert not info.whole_record and info.capacity == 2
        assert info.loads == cavity.flow.times.size and info.resident_bytes <= 2 * snapshot_bytes
        assert bitwise_equal(statistics.u, reference.u) and bitwise_equal(statistics.v,
                                                                           reference.v)
    assert np.abs(reference.u).max() > 0
    assert np.array_equal(reference.snapshot_index, np.arange(cavity.flow.times.size))


def test_distributed_flow_statistics_equal_in_process(tiny, reference, zarr_record, client):
    cavity, _, lattice, _ = tiny
    recipes = [CavityRecipe(data=MISSION.data, cache_bytes=4 * 1024**2),
               CavityRecipe(data=DataConfig(path=str(zarr_record), cyclic=MISSION.data.cyclic),
                            cache_bytes=1024**2)]
    for recipe in recipes:
        cluster = Cluster(client, recipe, snapshots_per_task=3)  # 16 snapshots: 6 tasks
        assert [c.tolist() for c in cluster.snapshot_chunks(np.arange(7), 10)] == \
            [[0, 1, 2], [3, 4, 5], [6]]
        for fraction in (1.0, 0.3):
            got = cluster.flow_statistics(lattice, cavity.flow, fraction, progress=False,
                                          input_hash="h")
            want = reference if fraction == 1.0 else FlowStatistics.compute(
                lattice, cavity.flow, fraction, progress=False)
            assert bitwise_equal(got.u, want.u) and bitwise_equal(got.v, want.v)
            assert np.array_equal(got.snapshot_index, want.snapshot_index)
            assert np.array_equal(got.snapshot_time, want.snapshot_time)
            assert got.positions_digest == want.positions_digest and got.input_hash == "h"


@pytest.mark.parametrize("source", ["synthetic", "zarr"])
def test_distributed_rollouts_equal_single_process(tiny, client, zarr_record, source):
    """Also from a Zarr record through a 4-snapshot worker cache: the workers fly release
    groups that read the record as they go (a dask read inside a worker task once let the
    next task use a half-updated cache)."""
    cavity, regions, lattice, start = tiny
    m = MISSION
    store = plan(cavity, lattice, m.planner, m.vehicle, progress=False).store
    experiment = m.experiment
    snapshot_bytes = 3 * cavity.grid.hfac_c.size * 4
    recipe = CavityRecipe(data=m.data) if source == "synthetic" else CavityRecipe(
        data=DataConfig(path=str(zarr_record), cyclic=m.data.cyclic),
        cache_bytes=4 * snapshot_bytes)
    cluster = Cluster(client, recipe, vehicles_per_task=2)
    n = 5  # slices of 2, 2, 1 vehicles
    for name in experiment.policies:
        controller = build_controller(name, store, cavity.geometry, experiment, m.vehicle,
                                      m.localisation)
        common = dict(start_xyz=start, n=n, regions=regions, vehicle=m.vehicle,
                      planner=m.planner, experiment=experiment)
        want = simulate(cavity, controller, sensor=sensor_for(name, m.localisation),
                        progress=False, **common)
        got = cluster.simulate(name, store, cavity=cavity, localisation=m.localisation,
                               progress=False, **common)
        for field in ROW_FIELDS:
            assert bitwise_equal(getattr(got, field), getattr(want, field)), (name, field)
        assert got.diagnostics == want.diagnostics, name


def test_rollouts_concatenate_adds_counters_and_rejects_mismatch(tiny):
    cavity, regions, _, start = tiny
    m = MISSION
    experiment = ExperimentConfig(rollouts=3, horizon_days=0.25)
    controller = build_controller("uncontrolled", None, cavity.geometry, experiment, m.vehicle,
                                  m.localisation)
    parts = [simulate(cavity, controller, start_xyz=start, n=ids.size, vehicle_ids=ids,
                      regions=regions, vehicle=m.vehicle, planner=m.planner,
                      experiment=experiment, progress=False) for ids in (np.arange(2),
                                                                         np.arange(2, 3))]
    whole = simulate(cavity, controller, start_xyz=start, n=3, regions=regions,
                     vehicle=m.vehicle, planner=m.planner, experiment=experiment,
                     progress=False)
    merged = Rollouts.concatenate(parts)
    assert bitwise_equal(merged.track_x, whole.track_x) and merged.diagnostics == whole.diagnostics
    parts[1].diagnostics["integrator"] = "euler-other"
    with pytest.raises(ValueError, match="'integrator' differs"):
        Rollouts.concatenate(parts)


def test_sweep_keeps_order(client):
    settings = [{"fraction": f} for f in (0.1, 0.5, 1.0, 0.25)]
    want = [sample_indices(40, s["fraction"]) for s in settings]
    for c in (None, client):
        got = sweep(sample_indices, settings, client=c, n_snapshots=40)
        assert [g.tolist() for g in got] == [w.tolist() for w in want]


@pytest.mark.parametrize("plan", [{}, {"split_windows": 2, "combine": "worst"}],
                         ids=["pooled", "worst case of parts of the truth"])
def test_run_on_a_scheduler_gives_the_same_results(client, tmp_path, plan):
    """In-process and on the workers alike. The parts of the truth's own record
    (``plan.split_windows``) are sampled here: the workers read the whole record, whose
    snapshot indices are not the parts'."""
    mission = validate({**json.loads(json.dumps(TINY_DOCUMENT)), "plan": plan})
    local = run_mission(mission, tmp_path / "local", progress=False)
    remote = run_mission(mission, tmp_path / "remote", progress=False,
                         scheduler=client.scheduler.address)
    assert json.dumps(remote.results["policies"], sort_keys=True) == \
        json.dumps(local.results["policies"], sort_keys=True)
    a, b = local.results["parameters"], remote.results["parameters"]
    assert a["controller_diagnostics"] == b["controller_diagnostics"] and a["start"] == b["start"]
    assert a["policy_store"]["array_hash"] == b["policy_store"]["array_hash"]
    assert ("worst case" in a["policy_store"]["solver"]["method"]) == bool(plan)


@pytest.mark.parametrize("changes", [
    {"plan": {"window_days": [0.0, 0.875]}, "data": {"window_days": [1.0, 2.0]},
     "experiment": {"compare_in_sample": True}},  # a held-out window of the record
    {"plan": {"synthetic": {**TINY_DOCUMENT["data"]["synthetic"], "cell_size_m": 2000.0,
                            "seed": 3}},
     "start": {"position": [20000.0, 30000.0, -1050.0]}},  # a finer model grid: its own frame
], ids=["held-out window", "finer model"])
def test_a_planning_model_other_than_the_truth_gives_the_same_results_on_a_scheduler(
        client, tmp_path, changes):
    """The rollouts in the truth run on the workers, each controller deciding in the model's
    frame; the model's statistics are sampled here (the workers open the truth)."""
    document = json.loads(json.dumps(TINY_DOCUMENT))
    for section, values in changes.items():
        document.setdefault(section, {}).update(values)
    mission = validate(document)
    local = run_mission(mission, tmp_path / "local", progress=False)
    remote = run_mission(mission, tmp_path / "remote", progress=False,
                         scheduler=client.scheduler.address)
    for group in ("policies", "in_sample_policies"):
        assert json.dumps(remote.results.get(group), sort_keys=True) == \
            json.dumps(local.results.get(group), sort_keys=True), group
    a, b = local.results["parameters"], remote.results["parameters"]
    assert a["model_truth_disagreements"] == b["model_truth_disagreements"]
    assert a["policy_store"]["array_hash"] == b["policy_store"]["array_hash"]
    assert a["planning_data"]["source"] != a["data"]["source"]


def test_solve_on_a_scheduler_gives_the_same_policy(client, tmp_path):
    hashes = []
    for name, scheduler in (("local", None), ("remote", client.scheduler.address)):
        solve_mission(MISSION, tmp_path / name, progress=False, scheduler=scheduler)
        (policy,) = (tmp_path / name / "cache").glob("policy-*.nc")
        hashes.append(PolicyStore.load(policy).array_hash)
    assert hashes[0] == hashes[1]


@pytest.mark.parametrize("command", ["run", "solve"])
def test_cli_cluster_options(command):
    parser = build_parser()
    args = parser.parse_args([command, "--workers", "3", "--worker-memory", "4GB"])
    assert (args.workers, args.scheduler, args.worker_memory) == (3, None, "4GB")
    args = parser.parse_args([command, "--scheduler", "tcp://head:8786"])
    assert (args.workers, args.scheduler) == (None, "tcp://head:8786")
    for bad in (["--workers", "0"], ["--workers", "2", "--scheduler", "tcp://h:1"]):
        with pytest.raises(SystemExit):
            parser.parse_args([command, *bad])
    with pytest.raises(ValueError, match="not both"), connect("tcp://h:1", 2):
        pass


def test_the_core_runs_without_distributed(tmp_path):
    """``distributed`` is an extra (icenav[cluster]): without it a run works in-process and a
    cluster option says what to install."""
    code = f"""
import sys
sys.modules["distributed"] = None  # as if not installed
from icenav.app import run
from icenav.errors import InputError
from icenav.mission import validate
from icenav.parallel import connect
mission = validate({TINY_DOCUMENT!r})
result = run(mission, {str(tmp_path / "out")!r}, progress=False)
assert result.results["policies"]["mdp"]["n"] == mission.experiment.rollouts
try:
    with connect(workers=2):
        pass
except InputError as error:
    print("refused:", error)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    assert done.returncode == 0, done.stderr
    assert "refused: running on a dask cluster (--workers, --scheduler) needs the " \
           "'distributed' package: pip install 'icenav[cluster]'" in done.stdout
