"""Scale benchmark: flow statistics of a record far larger than memory on a local dask cluster,
and the projected cost of the Pine-Island-scale job.

    .venv/bin/python benchmarks/bench_scale.py [--gigabytes 10] [--workers 2]
        [--worker-memory 2GB] [--folder /tmp/icenav-scale] [--keep]

1. Writes a synthetic cavity record of ``--gigabytes`` (U, V, W float32, uncompressed) as Zarr,
   one snapshot per chunk, block by block (bounded memory): a sloping ice shelf over a flat bed
   with a grounding line, hourly snapshots of random smooth fields (a few separable sine modes
   with red-noise amplitudes; closed faces zero). A valid cavity dataset, not ocean physics.
2. Builds the lattice (``--stride-xy`` / ``--stride-z``) and the flow statistics of 20 % of the
   snapshots on a ``LocalCluster`` of ``--workers`` processes with ``--worker-memory`` each
   (``icenav.parallel.Cluster``), sampling each worker's RSS during the run.
3. Prints wall time, throughput (state-samples per second), peak RSS per worker, and, from a
   cost model (read time per byte + interpolation time per state-sample, both measured here and
   scaled to the cluster's measured cost per sampled snapshot), the projected time of the
   Pine-Island-scale job: 280 m grid over ``--pig-extent-km``, 250 levels of 5 m, a year of
   hourly snapshots (8760), 20 % sampled, 150k and 1M lattice states, on N workers.
"""

from __future__ import annotations

import argparse
import math
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import xarray as xr

from icenav.config import DataConfig
from icenav.ocean.analytic import make_dataset
from icenav.ocean.files import open_cavity
from icenav.ocean.flow import sample_indices
from icenav.ocean.regions import grounding_zone
from icenav.parallel import CavityRecipe, Cluster, connect, worker_cache_bytes
from icenav.planning import Lattice

SNAPSHOT_S = 3600.0
MODES = 3


# ----------------------------------------------------------------------------- the record
def cavity_template(nz: int, ny: int, nx: int, dz: float, dxy: float) -> xr.Dataset:
    """One-snapshot cavity: ice draft deepening from 30 % of the depth at x = 0 to the bed at
    90 % of the length (grounding line), dry side walls and a dry last column."""
    depth = nz * dz
    x = (np.arange(nx) + 0.5) / nx
    draft = depth * (0.3 + 0.7 * np.clip(x / 0.9, 0, 1))  # m below the surface, per column
    zf = dz * np.arange(nz + 1)
    top = np.clip((draft[None, :] - zf[:-1, None]) / dz, 0, 1)  # ice fraction of each cell
    hfac = np.broadcast_to(1.0 - top, (ny, nz, nx)).transpose(1, 0, 2).copy()
    hfac[hfac < 0.1] = 0.0
    hfac[:, [0, -1], :] = 0.0
    hfac[:, :, -1] = 0.0
    ds = make_dataset(shape=(nz, ny, nx), spacing=(dz, dxy, dxy), times=np.array([0.0]),
                      hfac_c=hfac)
    ds["rSurfC"] = (("YC", "XC"), np.broadcast_to(-draft * (hfac.sum(0) > 0), (ny, nx)).copy())
    return ds


def smooth_patterns(rng, shape, open_mask) -> np.ndarray:
    """(MODES, nz, ny, nx) float32 separable sine patterns, zero where ``open_mask`` is False."""
    nz, ny, nx = shape
    out = np.empty((MODES, nz, ny, nx), dtype=np.float32)
    for m in range(MODES):
        kz, ky, kx = rng.uniform(0.5, 3.0, 3) * np.pi
        pz, py, px = rng.uniform(0, 2 * np.pi, 3)
        out[m] = (np.sin(kz * np.linspace(0, 1, nz) + pz)[:, None, None]
                  * np.sin(ky * np.linspace(0, 1, ny) + py)[None, :, None]
                  * np.sin(kx * np.linspace(0, 1, nx) + px)[None, None, :]) * open_mask
    return out


def write_record(path: Path, gigabytes: float, shape, dz: float, dxy: float,
                 block_bytes: int = 256 * 1024**2, seed: int = 0) -> tuple[int, float]:
    """Write the record as Zarr block by block; returns (snapshots, seconds)."""
    import dask.array as da

    clock = time.perf_counter()
    nz, ny, nx = shape
    template = cavity_template(nz, ny, nx, dz, dxy)
    snapshot_bytes = 3 * nz * ny * nx * 4
    n_times = max(2, math.ceil(gigabytes * 1e9 / snapshot_bytes))
    times = SNAPSHOT_S * np.arange(n_times)
    ds = template.drop_vars(["U", "V", "W", "time"])
    lazy = {}
    for name in ("U", "V", "W"):
        dims = template[name].dims
        lazy[name] = (dims, da.zeros((n_times, nz, ny, nx), dtype=np.float32,
                                     chunks=(1, nz, ny, nx)))
    ds = ds.assign_coords(time=times).assign(lazy)
    ds.attrs.update(icenav_source=f"bench_scale synthetic {gigabytes:g} GB", icenav_cyclic=0)
    encoding = {name: {"compressors": None, "chunks": (1, nz, ny, nx)}
                for name in ("U", "V", "W")}
    if path.exists():
        shutil.rmtree(path)
    ds.to_zarr(path, mode="w", compute=False, consolidated=False, encoding=encoding)
    rng = np.random.default_rng(seed)
    masks = {"U": template["hFacW"].values > 0, "V": template["hFacS"].values > 0,
             "W": template["hFacC"].values > 0}
    speed = {"U": 0.05, "V": 0.03, "W": 1e-4}
    patterns = {n: smooth_patterns(rng, (nz, ny, nx), masks[n]) for n in ("U", "V", "W")}
    per_block = max(1, block_bytes // snapshot_bytes)
    amplitude = {n: rng.standard_normal(MODES) for n in ("U", "V", "W")}
    for start in range(0, n_times, per_block):
        stop = min(n_times, start + per_block)
        block = {}
        for name in ("U", "V", "W"):
            a = np.empty((stop - start, MODES))
            for k in range(stop - start):  # AR(1) red noise, ~3-day decorrelation
                amplitude[name] = 0.986 * amplitude[name] + 0.167 * rng.standard_normal(MODES)
                a[k] = amplitude[name]
            values = np.einsum("tm,mzyx->tzyx", (speed[name] * a).astype(np.float32),
                               patterns[name])
            block[name] = (template[name].dims, values)
        xr.Dataset(block).to_zarr(path, region={"time": slice(start, stop)},
                                  consolidated=False)
    return n_times, time.perf_counter() - clock


# ----------------------------------------------------------------------------- memory probes
def start_rss_sampler(dask_worker, period_s: float = 0.05) -> int:
    """On a worker (``client.run``): start a thread recording the process's peak RSS, bytes,
    kept on the worker object."""
    import psutil

    process = psutil.Process()
    probe = {"peak": process.memory_info().rss, "running": True}
    dask_worker.icenav_rss_probe = probe

    def sample():
        while probe["running"]:
            probe["peak"] = max(probe["peak"], process.memory_info().rss)
            time.sleep(period_s)

    threading.Thread(target=sample, daemon=True).start()
    return probe["peak"]


def stop_rss_sampler(dask_worker) -> dict:
    """On a worker: stop the thread; peak RSS sampled and the OS peak (ru_maxrss), bytes."""
    import resource

    probe = dask_worker.icenav_rss_probe
    probe["running"] = False
    return {"sampled_peak_rss": probe["peak"],
            "ru_maxrss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}


def warm_up(recipe: CavityRecipe, x, y, z) -> float:
    """On a worker: open the cavity and compile the kernel; seconds taken."""
    clock = time.perf_counter()
    recipe.open().flow.snapshot_velocity(x, y, z, 0)
    return time.perf_counter() - clock


# ----------------------------------------------------------------------------- cost model
def probe_costs(flow, x, y, z, probes: int = 4) -> tuple[float, float]:
    """(read+validate seconds per snapshot byte, interpolation seconds per state-sample),
    measured in this process on snapshots not read before."""
    snapshot_bytes = 3 * flow.grid.hfac_c.size * 4
    first, again = [], []
    indices = np.linspace(0, flow.times.size - 1, probes).astype(int)
    flow.snapshot_velocity(x[:10], y[:10], z[:10], int(indices[0]))  # compile / warm up
    for index in indices[1:]:
        clock = time.perf_counter()
        flow.snapshot_velocity(x, y, z, int(index))
        first.append(time.perf_counter() - clock)
        clock = time.perf_counter()
        flow.snapshot_velocity(x, y, z, int(index))
        again.append(time.perf_counter() - clock)
    interp = float(np.median(again))
    read = max(0.0, float(np.median(first)) - interp)
    return read / snapshot_bytes, interp / x.size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gigabytes", type=float, default=10.0,
                        help="record size (U, V, W float32) in GB (default 10)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--worker-memory", default="2GB")
    parser.add_argument("--shape", default="50,120,200", help="nz,ny,nx (default 50,120,200)")
    parser.add_argument("--dz", type=float, default=20.0)
    parser.add_argument("--dxy", type=float, default=500.0)
    parser.add_argument("--stride-xy", type=float, default=1000.0)
    parser.add_argument("--stride-z", type=float, default=40.0)
    parser.add_argument("--sample-fraction", type=float, default=0.2)
    parser.add_argument("--folder", type=Path, default=Path("/tmp/icenav-scale"))
    parser.add_argument("--keep", action="store_true", help="keep the record afterwards")
    parser.add_argument("--pig-extent-km", default="120,60",
                        help="Pine-Island-scale domain along,across (km; default 120,60)")
    args = parser.parse_args()
    shape = tuple(int(v) for v in args.shape.split(","))
    path = args.folder / f"record-{args.gigabytes:g}GB.zarr"
    args.folder.mkdir(parents=True, exist_ok=True)
    free = shutil.disk_usage(args.folder).free
    if free < 1.1 * args.gigabytes * 1e9:
        raise SystemExit(f"{args.folder}: {free / 1e9:.1f} GB free, the record needs "
                         f"{args.gigabytes:g} GB")

    n_times, seconds = write_record(path, args.gigabytes, shape, args.dz, args.dxy)
    on_disk = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    print(f"record: {path}, {n_times} hourly snapshots of {shape} cells, "
          f"{on_disk / 1e9:.2f} GB on disk, written in {seconds:.1f} s "
          f"({on_disk / 1e6 / seconds:.0f} MB/s)")

    cavity = open_cavity(path, cyclic=False)
    region = grounding_zone(cavity.geometry, 5.0, 1.0)
    lattice = Lattice.build(cavity.geometry, [region], args.stride_xy, args.stride_z,
                            depth_rating_m=shape[0] * args.dz)
    x, y, z = lattice.state_positions()
    m = sample_indices(n_times, args.sample_fraction).size
    snapshot_bytes = 3 * np.prod(shape) * 4
    print(f"lattice: {x.size} states; {m} sampled snapshots ({args.sample_fraction:g}); "
          f"samples array {x.size * m * 8 / 1e6:.1f} MB")

    with connect(workers=args.workers, memory_limit=args.worker_memory) as client:
        budget = worker_cache_bytes(client)
        cluster = Cluster(client, CavityRecipe(data=DataConfig(path=str(path), cyclic=False),
                                               cache_bytes=budget))
        chunks = cluster.snapshot_chunks(sample_indices(n_times, args.sample_fraction), x.size)
        warm = client.run(warm_up, cluster.recipe, x[:16], y[:16], z[:16])
        client.run(start_rss_sampler)
        clock = time.perf_counter()
        statistics = cluster.flow_statistics(lattice, cavity.flow, args.sample_fraction,
                                             progress=False)
        wall = time.perf_counter() - clock
        peaks = client.run(stop_rss_sampler)
    samples = statistics.n_states * statistics.n_samples
    print(f"cluster: {args.workers} workers x {args.worker_memory}, snapshot cache "
          f"{budget / 1e6:.0f} MB each; {len(chunks)} tasks of <= {max(c.size for c in chunks)} "
          f"snapshots; worker start-up (open the cavity, load the kernel) "
          f"{max(warm.values()):.1f} s, not in the wall time")
    print(f"flow statistics: {wall:.1f} s wall, {samples / wall:.3g} state-samples/s, "
          f"{m * snapshot_bytes / 1e6 / wall:.0f} MB/s of snapshots read")
    for worker, peak in peaks.items():
        print(f"  worker {worker}: peak RSS {peak['sampled_peak_rss'] / 1e6:.0f} MB sampled, "
              f"{peak['ru_maxrss'] / 1e6:.0f} MB ru_maxrss")

    read_per_byte, interp_per_sample = probe_costs(cavity.flow, x, y, z)
    model = read_per_byte * snapshot_bytes + interp_per_sample * x.size
    measured = wall * args.workers / m  # worker-seconds per sampled snapshot on the cluster
    scale = measured / model
    print(f"cost model (this machine, one process): read {read_per_byte * 1e9:.2f} s/GB, "
          f"interpolation {interp_per_sample * 1e9:.1f} ns/state-sample; cluster cost "
          f"{measured:.3f} worker-s per sampled snapshot = {scale:.2f} x the model")

    along, across = (float(v) for v in args.pig_extent_km.split(","))
    pig_cells = round(along * 1000 / 280) * round(across * 1000 / 280) * 250
    pig_bytes = 3 * pig_cells * 4
    pig_samples = sample_indices(8760, 0.2).size
    print(f"Pine-Island scale: {pig_cells / 1e6:.1f} M cells (280 m, {along:g} x {across:g} km, "
          f"250 x 5 m levels), {pig_bytes / 1e6:.0f} MB per snapshot, {pig_samples} of 8760 "
          f"hourly snapshots; worker memory >= 2 snapshots = {2 * pig_bytes / 1e9:.2f} GB cache")
    for states in (150_000, 1_000_000):
        per_snapshot = scale * (read_per_byte * pig_bytes + interp_per_sample * states)
        line = ", ".join(f"{n} workers {pig_samples * per_snapshot / n / 3600:.2f} h"
                         for n in (2, 16, 64, 256))
        print(f"  {states:>9,d} states (samples {states * pig_samples * 8 / 1e9:.1f} GB at the "
              f"client): {line}")
    if not args.keep:
        shutil.rmtree(path)


if __name__ == "__main__":
    main()
