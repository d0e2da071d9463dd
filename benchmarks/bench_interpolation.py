"""Speed of FlowField interpolation (u, v, w at random points) against a SciPy baseline.

Builds a cavity like the real ones (36 levels x 50 x 100 columns, 40 float32 snapshots, an ice
shelf whose base deepens southward), evaluates N random points several times after a warm-up,
and prints points per second of all three components for one time shared by all points and for
a time per point. The baseline is scipy.interpolate.RegularGridInterpolator (linear, 4-D in
(t, z, y, x)) applied per component on each component's own grid, on the same data (it knows no
masks or wall rules, so it does less work than FlowField).

Usage: python benchmarks/bench_interpolation.py [--points 2000000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numba
import numpy as np
from scipy.interpolate import RegularGridInterpolator

from icenav.ocean.analytic import make_dataset
from icenav.ocean.flow import FlowField
from icenav.ocean.grid import CGrid

SHAPE = (36, 50, 100)  # (nz, ny, nx)
SPACING = (20.0, 2000.0, 1000.0)  # (dz, dy, dx), m
N_SNAPSHOTS = 40
SNAPSHOT_INTERVAL_S = 86_400.0


def cavity_dataset():
    nz, ny, nx = SHAPE
    dz, dy, _ = SPACING
    y_centres = dy * (np.arange(ny) + 0.5)
    ice_base = -600.0 + 500.0 * y_centres / y_centres[-1]  # 600 m deep in the south, 100 m north
    z_centres = -dz * (np.arange(nz) + 0.5)
    hfac = (z_centres[:, None, None] < ice_base[None, :, None]) * np.ones((nz, ny, nx))
    hfac[:, :, 0] = 0.0  # a western wall
    hfac[-2:] = 0.0  # sea bed at 680 m

    def wave(phase):
        return lambda x, y, z, t: 0.1 * np.sin(2e-5 * x + 1e-5 * y + phase) * np.cos(
            2 * np.pi * t / (7 * SNAPSHOT_INTERVAL_S)) + 1e-4 * z

    ds = make_dataset(shape=SHAPE, spacing=SPACING, hfac_c=hfac,
                      times=SNAPSHOT_INTERVAL_S * np.arange(N_SNAPSHOTS),
                      u=wave(0.0), v=wave(1.0), w=lambda x, y, z, t: 1e-3 * wave(2.0)(x, y, z, t))
    for name in ("U", "V", "W"):
        ds[name] = ds[name].astype(np.float32)
    return ds


def points_per_second(evaluate, n_points, repeats) -> float:
    evaluate()  # warm-up (compilation, first read)
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        evaluate()
        best = min(best, time.perf_counter() - start)
    return n_points / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=2_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    ds = cavity_dataset()
    grid = CGrid.from_dataset(ds)
    flow = FlowField(ds, grid)
    rng = np.random.default_rng(0)
    n = args.points
    x = rng.uniform(grid.xg[0], grid.x_east, n)
    y = rng.uniform(grid.yg[0], grid.y_north, n)
    z = rng.uniform(grid.zf[-1], grid.zf[0], n)
    t_each = rng.uniform(flow.times[0], flow.times[-1], n)
    t_one = 0.5 * (flow.times[10] + flow.times[11])

    print(f"grid {SHAPE} (nz, ny, nx), {N_SNAPSHOTS} float32 snapshots, {n:.3g} points, "
          f"best of {args.repeats}, {numba.get_num_threads()} numba threads, "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    one_time = points_per_second(lambda: flow.velocity(x, y, z, t_one), n, args.repeats)
    each_time = points_per_second(lambda: flow.velocity(x, y, z, t_each), n, args.repeats)
    print(f"FlowField.velocity, one time for all points : {one_time:12.4g} points/s (u, v, w)")
    print(f"FlowField.velocity, a time per point        : {each_time:12.4g} points/s (u, v, w)")

    times = flow.times
    nodes = {
        "U": (grid.xg, grid.yc, grid.zc),
        "V": (grid.xc, grid.yg, grid.zc),
        "W": (grid.xc, grid.yc, grid.zf[:-1]),
    }
    interpolators = [
        RegularGridInterpolator((times, -zs, ys, xs), ds[name].values, bounds_error=False,
                                fill_value=None)
        for name, (xs, ys, zs) in nodes.items()
    ]
    baseline_points = np.column_stack([t_each, -z, y, x])

    def baseline():
        return [interpolate(baseline_points) for interpolate in interpolators]

    scipy_rate = points_per_second(baseline, n, args.repeats)
    print(f"SciPy RegularGridInterpolator x 3 (baseline): {scipy_rate:12.4g} points/s (u, v, w)")
    print(f"ratio FlowField / baseline: one time {one_time / scipy_rate:.1f}x, "
          f"a time per point {each_time / scipy_rate:.1f}x "
          f"(load average {os.getloadavg()[0]:.1f} at the end)")


if __name__ == "__main__":
    main()
