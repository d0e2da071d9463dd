"""Scale benchmark: the whole pipeline on records larger than the workers' memory, on a local
dask cluster, and its projection to the Pine-Island-scale job.

    .venv/bin/python benchmarks/bench_scale.py [--cells 1000 500] [--days 90] [--interval-h 3]
        [--workers 2] [--worker-memory 4GB] [--rollouts 500] [--folder /tmp/icenav-scale]
        [--keep] [--results scale.json]

For each horizontal cell size c (m, dividing 80 and 48 km):

1. The built-in Pine-Island-like scenario (80 × 48 km, ``SyntheticConfig``) made at c with the
   paper's cell shape: 250·280/c levels of 5·c/280 m down to 1250 m (at c = 280 m: the paper's
   280 m × 250 levels of 5 m, 12.2 M cells), ``--days`` of snapshots every ``--interval-h``,
   written as Zarr block by block (``write_synthetic_zarr``: U, V, W float32, uncompressed, one
   snapshot per chunk).
2. ``icenav run --data record.zarr`` on ``--workers`` local dask workers of ``--worker-memory``
   each, with the paper's lattice (840 m × 25 m) and protocol (``--rollouts`` vehicles × the
   four policies, random release times, a 90-day limit): the record scan, flow statistics and
   rollouts on the workers (each reads the record through a snapshot cache of a quarter of its
   memory), the MDP and the solve in the client.
3. Wall time per stage, and peak resident memory: of the whole process tree (sampled sum, an
   upper bound) and of each worker.

Then, from two or more sizes (those of this invocation and those kept in ``--results`` from
earlier ones), each stage's time is fitted as t = a + c·cells (a fixed cost and a cost per
cell) and projected to the paper's 12.2 M cells with the same record length and lattice.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from runs import PLANNING, RunMeasurement, measure

from icenav.config import SyntheticConfig
from icenav.ocean.synthetic import write_synthetic_zarr

#: The paper's model cells: 280 m horizontally, 250 levels of 5 m.
PAPER_CELL_M, PAPER_LEVELS, PAPER_LEVEL_M = 280.0, 250, 5.0
#: The paper's lattice: 840 m (three of its cells) horizontally, 25 m vertically.
PAPER_LATTICE = ("planner.stride_xy_m=840", "planner.stride_z_m=25")


def scaled_config(cell_m: float, days: float, interval_s: float) -> SyntheticConfig:
    """The built-in scenario at horizontal cell ``cell_m`` with the paper's cell aspect ratio
    (levels 5·cell/280 m thick, as many as reach 1250 m)."""
    defaults = SyntheticConfig()
    for extent in (defaults.length_m, defaults.width_m):
        if not math.isclose(extent / cell_m, round(extent / cell_m)):
            raise SystemExit(f"--cells {cell_m:g}: must divide the domain "
                             f"({defaults.length_m:g} x {defaults.width_m:g} m)")
    levels = max(4, round(PAPER_LEVELS * PAPER_CELL_M / cell_m))
    return SyntheticConfig.on_disk(cell_size_m=cell_m, levels=levels,
                                   level_thickness_m=PAPER_LEVELS * PAPER_LEVEL_M / levels,
                                   duration_days=days, snapshot_interval_s=interval_s)


def cells_of(config: SyntheticConfig) -> int:
    """Grid cells (nz × ny × nx) of a synthetic configuration."""
    return (config.levels * round(config.width_m / config.cell_size_m)
            * round(config.length_m / config.cell_size_m))


def print_run(cell_m: float, cells: int, record_bytes: float, write_s: float,
              run: RunMeasurement, workers: int, worker_memory: str) -> None:
    """One size's measurements."""
    worker_peak = max(run.worker_peak_bytes, default=float("nan"))
    print(f"\n{cell_m:g} m cells: {cells / 1e6:.2f} M cells, record {record_bytes / 1e9:.1f} GB "
          f"(written in {write_s:.0f} s, {record_bytes / 1e6 / write_s:.0f} MB/s); "
          f"{workers} workers x {worker_memory}")
    for stage, seconds in run.seconds.items():
        print(f"  {stage:<28} {seconds:>9.1f} s")
    print(f"  {'whole run':<28} {sum(run.seconds.values()):>9.1f} s; peak memory: process tree "
          f"{run.peak_bytes / 1e9:.2f} GB (client {run.child_peak_bytes / 1e9:.2f} GB), "
          f"largest worker {worker_peak / 1e9:.2f} GB")


def load_results(path: Path | None) -> dict[float, tuple[int, RunMeasurement]]:
    """Sizes measured earlier and kept in ``path`` (JSON: cell size -> cells and measurement)."""
    if path is None or not path.exists():
        return {}
    kept = json.loads(path.read_text())
    return {float(cell_m): (int(entry["cells"]), RunMeasurement(**entry["run"], log=""))
            for cell_m, entry in kept.items()}


def save_results(path: Path, rows: dict[float, tuple[int, RunMeasurement]]) -> None:
    """Keep every size's measurement (without its log) in ``path``, written atomically."""
    kept = {f"{cell_m:g}": {"cells": cells, "run": {k: v for k, v in asdict(run).items()
                                                      if k != "log"}}
            for cell_m, (cells, run) in sorted(rows.items(), reverse=True)}
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(kept, indent=1))
    partial.replace(path)


def print_projection(rows: list[tuple[int, RunMeasurement]], target_cells: float) -> None:
    """Each stage's time fitted as t = a + c·cells (least squares over the measured sizes: a
    fixed cost plus a cost per cell), evaluated at ``target_cells``. The rollouts fly their
    release groups interleaved in model time, so they read the record about once per task
    whatever the workers' cache holds (a few snapshots suffice): the fit needs no assumption
    on worker memory beyond that."""
    cells = np.array([c for c, _ in rows], dtype=float)
    print(f"\nprojection to {target_cells / 1e6:.1f} M cells (t = a + c x cells, least squares "
          f"over {cells.size} sizes):")
    total = 0.0
    for stage in rows[0][1].seconds:
        seconds = np.array([run.seconds[stage] for _, run in rows])
        per_cell, fixed = np.polyfit(cells, seconds, 1)
        projected = float(max(fixed + per_cell * target_cells, seconds.max()))
        total += projected
        print(f"  {stage:<28} a = {fixed:7.1f} s, c = {per_cell * 1e6:8.2f} s per M cells: "
              f"{projected / 3600:7.2f} h")
    print(f"  {'whole run':<28} {total / 3600:.2f} h")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cells", type=float, nargs="+", default=[1000.0, 500.0],
                        help="horizontal cell sizes, m (default 1000 500)")
    parser.add_argument("--days", type=float, default=90.0, help="record length, days")
    parser.add_argument("--interval-h", type=float, default=3.0, help="snapshot interval, h")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--worker-memory", default="4GB")
    parser.add_argument("--rollouts", type=int, default=500)
    parser.add_argument("--folder", type=Path, default=Path("/tmp/icenav-scale"))
    parser.add_argument("--keep", action="store_true", help="keep the records afterwards")
    parser.add_argument("--results", type=Path,
                        help="JSON file keeping each size's measurements across invocations; "
                        "the projection fits every size in it (a size measured again replaces "
                        "its entry)")
    args = parser.parse_args()
    args.folder.mkdir(parents=True, exist_ok=True)
    rows = load_results(args.results)
    for cell_m in args.cells:
        config = scaled_config(cell_m, args.days, args.interval_h * 3600.0)
        cells = cells_of(config)
        snapshots = round(config.duration_days * 86400.0 / config.snapshot_interval_s)
        record_bytes = 3 * 4 * cells * snapshots
        free = shutil.disk_usage(args.folder).free
        if free < 1.1 * record_bytes:
            raise SystemExit(f"{args.folder}: {free / 1e9:.1f} GB free, the {cell_m:g} m record "
                             f"needs {record_bytes / 1e9:.1f} GB")
        path = args.folder / f"cells-{cell_m:g}m-{args.days:g}d.zarr"
        shutil.rmtree(path, ignore_errors=True)
        clock = time.perf_counter()
        write_synthetic_zarr(path, config)
        write_s = time.perf_counter() - clock
        out = args.folder / f"run-{cell_m:g}m"
        shutil.rmtree(out, ignore_errors=True)
        try:
            run = measure(["--data", str(path), "--workers", str(args.workers),
                           "--worker-memory", args.worker_memory,
                           "--rollouts", str(args.rollouts),
                           *(a for pair in PAPER_LATTICE for a in ("--set", pair))], out)
        finally:
            if not args.keep:
                shutil.rmtree(path, ignore_errors=True)
        print_run(cell_m, cells, record_bytes, write_s, run, args.workers, args.worker_memory)
        print(f"  planning {sum(run.seconds[s] for s in PLANNING):.1f} s; outcomes:\n    "
              + (out / "table.txt").read_text().strip().replace("\n", "\n    "))
        rows[cell_m] = (cells, run)
        if args.results is not None:
            save_results(args.results, rows)
    if len(rows) >= 2:
        domain = SyntheticConfig()
        print_projection([rows[c] for c in sorted(rows, reverse=True)],
                         PAPER_LEVELS * (domain.width_m / PAPER_CELL_M)
                         * (domain.length_m / PAPER_CELL_M))


if __name__ == "__main__":
    main()
