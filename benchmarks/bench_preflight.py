"""The pre-flight estimate against whole runs: for each case, ``icenav run`` in a child process
(the lattice stride left to the grid), its measured time per stage and peak resident memory
beside the estimate ``icenav.mission.resolved`` makes for the same mission, and their ratios;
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
import os
import tempfile
from pathlib import Path

from runs import PLANNING, flown_decisions, measure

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
            run = measure([*arguments, "--rollouts", str(args.rollouts)], out)
            flown = flown_decisions(out)
        seconds, peak, sweeps = run.seconds, run.child_peak_bytes, run.sweeps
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
