"""Cost of the risk-averse (CVaR) backup against the expectation backup on the same MDP.

On the built-in synthetic cavity at the shipped planner settings (1000 m x 25 m lattice, 20 % of
480 snapshots = 96 samples per state), the flow statistics are computed once; then for the
expectation (α = 1, the baseline, one kernel row per band of a state's samples) and for each
risk level α < 1 (one kernel row per sample, ``PlannerConfig.risk_level``) the script builds the
MDP and times one full Bellman backup (Q of every state and action, ``GuidanceMDP.q_values``)
and a whole solve (modified policy iteration to the shipped tolerance). It prints each figure
and its ratio to the baseline's, and the kernel's size.

Usage: python benchmarks/bench_risk.py [--risk-levels 0.5 0.25] [--sample-fraction 0.2]

Measured (2 cores, load average 0.7-1.1, one run): 39 995 states x 96 samples. The expectation
merges the samples of a state that weigh the same lattice columns: 90 003 kernel rows, 7 MiB,
one backup 0.010 s, solve 2.1 s. Per sample (α < 1): 3 777 463 rows, 187 MiB (26x); one backup
0.39 s at α = 0.5 and 0.65 s at α = 0.25 (40x and 67x: every sample's value is formed apart and
its tail selected, where the expectation sums merged rows); solve 281 s and 135 s (133x and
64x; the serial policy-evaluation sweeps dominate). The risk-averse objective is for problems
of this size or smaller, or for fewer samples per state.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from icenav.config import PlannerConfig, VehicleConfig
from icenav.ocean.regions import grounding_zone
from icenav.ocean.synthetic import synthetic_cavity
from icenav.planning import FlowStatistics, GuidanceMDP, Lattice, solve


def timed(function, *args, **kwargs):
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--risk-levels", nargs="+", type=float, default=[0.25])
    parser.add_argument("--sample-fraction", type=float, default=PlannerConfig().sample_fraction)
    args = parser.parse_args()
    cavity = synthetic_cavity()
    base = PlannerConfig(sample_fraction=args.sample_fraction)
    vehicle = VehicleConfig()
    regions = [grounding_zone(cavity.geometry, base.grounding_zone_km, base.end_reward)]
    lattice = Lattice.for_planner(cavity.geometry, regions, base, vehicle)
    statistics = FlowStatistics.compute(lattice, cavity.flow, base.sample_fraction,
                                        progress=False)
    print(f"{lattice.n_states} states, {statistics.n_samples} samples per state; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)
    value = np.zeros(lattice.n_states)
    baseline = None
    for alpha in [1.0, *args.risk_levels]:
        planner = base.model_copy(update={"risk_level": alpha})
        mdp, build_s = timed(GuidanceMDP.build, lattice, cavity.geometry, statistics, planner,
                             vehicle)
        mdp.q_values(value)  # compile
        _, backup_s = timed(mdp.q_values, value)
        solution, solve_s = timed(solve, mdp, tolerance=planner.tolerance,
                                  max_iterations=planner.max_iterations,
                                  method="modified-policy-iteration", progress=False)
        summary = mdp.summary()
        kernel_mb = summary["kernel_bytes"] / 2**20
        if baseline is None:
            baseline = (build_s, backup_s, solve_s)
        ratios = [now / then for now, then in zip((build_s, backup_s, solve_s), baseline,
                                                  strict=True)]
        name = "expectation (baseline)" if alpha == 1.0 else f"CVaR α = {alpha:g}"
        print(f"{name:<24s} kernel {summary['kernel_rows']} rows, {kernel_mb:.0f} MiB; build "
              f"{build_s:.2f} s ({ratios[0]:.1f}x), one backup {backup_s:.3f} s "
              f"({ratios[1]:.1f}x), solve {solve_s:.1f} s ({ratios[2]:.1f}x: "
              f"{solution.iterations} backups + {solution.evaluation_sweeps} evaluation "
              f"sweeps)", flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
