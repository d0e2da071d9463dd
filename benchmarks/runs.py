"""Whole ``icenav run`` jobs measured from outside, for the benchmarks: wall time per stage (from
the run's log and ``results.json``) and peak resident memory of the child and of every process
it starts (dask workers included), sampled with psutil.

Import it from a benchmark script in this folder (``from runs import measure``).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psutil
import xarray as xr

#: The planning stages, as the tables name them.
PLANNING = ("record scan", "flow statistics", "MDP", "solve")
#: How often the memory sampler reads the process tree, s.
SAMPLE_PERIOD_S = 0.1


@dataclass
class RunMeasurement:
    """One ``icenav run`` measured from outside.

    Attributes:
        seconds: wall time per stage (``PLANNING``, ``rollouts <policy>``, and the rest of the
            wall time as ``start-up and report``), s.
        child_peak_bytes: the child's own maximum resident set (``os.wait4``), bytes.
        peak_bytes: the highest sampled sum of the resident sets of the child and all its
            descendants (an upper bound: pages shared between processes count in each), bytes.
        worker_peak_bytes: the highest sampled resident set of each dask worker process, bytes
            (empty without workers).
        sweeps: evaluation sweeps of the solve.
        log: the run's output (stdout and stderr).
    """

    seconds: dict[str, float]
    child_peak_bytes: float
    peak_bytes: float
    worker_peak_bytes: list[float]
    sweeps: int
    log: str


def _is_worker(process: psutil.Process) -> bool:
    try:
        cmdline = " ".join(process.cmdline())
    except psutil.Error:
        return False
    return "spawn_main" in cmdline  # dask's local workers are multiprocessing spawns


def _sample_tree(pid: int, stop: threading.Event, peaks: dict) -> None:
    """Until ``stop``: peak total RSS of the tree under ``pid`` and the peak RSS per worker."""
    root = psutil.Process(pid)
    while not stop.is_set():
        try:
            tree = [root, *root.children(recursive=True)]
        except psutil.Error:
            break
        total = 0
        for process in tree:
            try:
                rss = process.memory_info().rss
            except psutil.Error:
                continue
            total += rss
            if process.pid != pid and _is_worker(process):
                peaks["workers"][process.pid] = max(peaks["workers"].get(process.pid, 0), rss)
        peaks["total"] = max(peaks["total"], total)
        stop.wait(SAMPLE_PERIOD_S)


def measure(arguments: list[str], out: Path) -> RunMeasurement:
    """Run ``icenav run --out OUT ARGUMENTS`` in a child process and measure it."""
    command = [sys.executable, "-m", "icenav.cli", "run", "--out", str(out), *arguments]
    clock = time.perf_counter()
    peaks: dict = {"total": 0, "workers": {}}
    stop = threading.Event()
    with tempfile.TemporaryFile("w+") as log:
        child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                 env={**os.environ, "MPLBACKEND": "Agg"})
        sampler = threading.Thread(target=_sample_tree, args=(child.pid, stop, peaks),
                                   daemon=True)
        sampler.start()
        _, status, usage = os.wait4(child.pid, 0)
        code = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - clock
        stop.set()
        sampler.join()
        log.seek(0)
        text = log.read()
    if code != 0:
        raise SystemExit(f"icenav run {' '.join(arguments)} failed (exit {code}):\n"
                         f"{text[-3000:]}")
    seconds = {}
    scan = re.search(r"record scanned .*?, ([\d.]+) s\)", text)
    seconds["record scan"] = float(scan.group(1)) if scan else 0.0
    stages = re.search(r"stages: (.*)", text)
    logged = {"flow_statistics": "flow statistics", "mdp": "MDP", "solve": "solve"}
    for part in stages.group(1).split(", "):
        name, value, _ = part.rsplit(" ", 2)
        if name in logged:
            seconds[logged[name]] = float(value)
    results = json.loads((out / "results.json").read_text())
    for key, value in results["timings_s"].items():
        if key.startswith("rollouts_"):
            seconds["rollouts " + key.removeprefix("rollouts_")] = value
    seconds["start-up and report"] = wall - sum(
        value for name, value in seconds.items() if name in PLANNING or name.startswith("roll"))
    sweeps = results["parameters"]["policy_store"]["solver"]["evaluation_sweeps"]
    return RunMeasurement(seconds, usage.ru_maxrss * 1024.0, float(peaks["total"]),
                          [float(v) for v in peaks["workers"].values()], sweeps, text)


def flown_decisions(out: Path) -> dict[str, int]:
    """Vehicle-decisions the rollouts actually flew, by policy (tracks' recorded decisions)."""
    with xr.open_dataset(out / "trajectories.nc") as ds:
        names = list(json.loads(ds.attrs["icenav_obs_per_policy"]))
        flown = np.isfinite(ds["time_since_release"].values).sum(axis=1) - 1
        return {name: int(flown[ds["policy"].values == k].sum())
                for k, name in enumerate(names)}
