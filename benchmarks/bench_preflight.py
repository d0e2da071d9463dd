"""The pre-flight estimate against whole runs: for each case, ``icenav run`` in a child process
(the lattice stride left to the grid), its measured time per stage and peak resident memory
beside the estimate ``icenav.mission.resolve`` makes for the same mission, and their ratios;
also each stage's measured cost per unit of work (what ``icenav.mission.preflight``'s per-unit
costs are set from).

    .venv/bin/python benchmarks/bench_preflight.py [--rollouts 500] [--cases builtin piglike isomip]

Cases: ``builtin`` (the built-in scenario), ``piglike`` and ``isomip`` (the MITgcm output in
``$ICENAV_SHARED_DATA`` or ``../shared/data``, skipped with a message when absent), each with
its default mission (grounding zone, automatic start, the paper's four policies). Peak memory
is the child's maximum resident set size (``os.wait4``). The rollouts' estimate is a bound
(every vehicle flying the whole horizon); the measured rollouts stop as vehicles land or fail,
so their ratio is printed apart, with the measured vehicle-decisions.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

from icenav.config import DataConfig, ExperimentConfig, Mission
from icenav.mission import resolve

REPO = Path(__file__).resolve().parents[1]
#: isomip has no ice front to start from: a release point in its deep northern water (°E, °N, m).
ISOMIP_START = (7.5, -72.0, -400.0)
SHARED = Path(os.environ.get("ICENAV_SHARED_DATA") or REPO.parent / "shared" / "data")
CASES = {
    "builtin": ([], DataConfig()),
    "piglike": (["--data", str(SHARED / "piglike"), "--delta-t", "300", "--cyclic"],
                DataConfig(path=str(SHARED / "piglike"), delta_t_s=300.0, cyclic=True)),
    "isomip": (["--data", str(SHARED / "isomip"), "--delta-t", "1800", "--cyclic", "--start",
                ",".join(map(str, ISOMIP_START))],
               DataConfig(path=str(SHARED / "isomip"), delta_t_s=1800.0, cyclic=True)),
}
PLANNING = ("record scan", "flow statistics", "MDP", "solve")


def measure(arguments: list[str], out: Path) -> tuple[dict[str, float], float, int, str]:
    """Run ``icenav run`` in a child: (seconds per stage, the rest of its wall time as
    ``start-up and report``; peak RSS bytes; evaluation sweeps of the solve; log)."""
    command = [sys.executable, "-m", "icenav.cli", "run", "--out", str(out), *arguments]
    clock = time.perf_counter()
    with tempfile.TemporaryFile("w+") as log:
        child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                 env={**os.environ, "MPLBACKEND": "Agg"})
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - clock
        log.seek(0)
        text = log.read()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"icenav run {' '.join(arguments)} failed:\n{text[-3000:]}")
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
    return seconds, usage.ru_maxrss * 1024.0, sweeps, text


def flown_decisions(out: Path) -> dict[str, int]:
    """Vehicle-decisions the rollouts actually flew, by policy (tracks' recorded decisions)."""
    with xr.open_dataset(out / "trajectories.nc") as ds:
        names = list(json.loads(ds.attrs["icenav_obs_per_policy"]))
        flown = np.isfinite(ds["time_since_release"].values).sum(axis=1) - 1
        return {name: int(flown[ds["policy"].values == k].sum())
                for k, name in enumerate(names)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rollouts", type=int, default=ExperimentConfig().rollouts)
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    args = parser.parse_args()
    print(f"{'case':<8} {'stage':<26} {'estimate':>10} {'measured':>10} {'ratio':>6}  "
          "measured cost per unit")
    for case in args.cases:
        arguments, data = CASES[case]
        if data.path is not None and not Path(data.path).is_dir():
            print(f"{case}: skipped, {data.path} is absent (set ICENAV_SHARED_DATA)")
            continue
        start = {"position": ISOMIP_START} if case == "isomip" else {}
        mission = Mission(data=data, experiment=ExperimentConfig(rollouts=args.rollouts),
                          start=start)
        found = resolve(mission, "run").estimate
        with tempfile.TemporaryDirectory() as folder:
            out = Path(folder) / case
            seconds, peak, sweeps, _ = measure([*arguments, "--rollouts", str(args.rollouts)],
                                               out)
            flown = flown_decisions(out)
        print(f"{case}: {found.stride_text}; {found.states:.0f} states x {found.levels} levels "
              f"x {found.samples} samples")
        snapshots = found.samples // (2 * mission.planner.pool_radius_strides + 1) ** 2
        units = {"flow statistics": (found.states * snapshots, "state-snapshot"),
                 "MDP": (found.states * found.samples, "state-sample"),
                 "solve": (found.states * sweeps, f"state-sweep, {sweeps} sweeps")}
        stages = ["start-up and report", *PLANNING]
        for stage in stages:
            unit, name = units.get(stage, (None, ""))
            cost = f"{seconds[stage] / unit:.3g} s per {name}" if unit else ""
            row(stage, found.seconds[stage], seconds[stage], cost)
        row("planning (sum)", sum(found.seconds[s] for s in PLANNING),
            sum(seconds[s] for s in PLANNING))
        for policy, decisions in flown.items():
            stage = f"rollouts {policy}"
            row(stage, found.seconds[stage], seconds[stage],
                f"{seconds[stage] / max(decisions, 1):.3g} s per flown vehicle-decision, "
                f"{decisions / (args.rollouts * found.decisions):.2f} of the horizon flown")
        row("whole run", sum(found.seconds.values()), sum(seconds.values()))
        print(f"{'':<8} {'peak memory':<26} {found.peak_bytes / 1e9:>8.2f}GB "
              f"{peak / 1e9:>8.2f}GB {found.peak_bytes / peak:>6.2f}")


def row(stage: str, estimated: float, measured: float, note: str = "") -> None:
    """One line of the table: a stage's estimate, measurement and their ratio."""
    print(f"{'':<8} {stage:<26} {estimated:>9.2f}s {measured:>9.2f}s "
          f"{estimated / max(measured, 1e-9):>6.2f}  {note}")


if __name__ == "__main__":
    main()
