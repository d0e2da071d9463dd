"""The clairvoyant oracle's cost: its backward pass over the lattice and its plan flown, against
the uncontrolled rollouts of the same vehicles measured in the same run.

    .venv/bin/python benchmarks/bench_oracle.py [--n 500] [--days 90] [--stride-z 25]

Scenario: the built-in synthetic cavity, its automatic start and grounding zone, N vehicles
released as ``icenav run`` releases them (seed 0) with a horizon of ``--days``. Prints the
baseline (uncontrolled rollouts, s), the backward pass (s, per slot, per state and slot, per
inner move: state × slot × Σ over targets of the levels passed), the decision from the release
point, the plan flown (``ClairvoyantFollower``), each as a ratio to the baseline, and the memory
of the times kept (float32 per state and slot). ``mission.preflight`` takes its oracle costs from
these figures.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from icenav.config import ExperimentConfig, Mission, PlannerConfig
from icenav.guidance.baselines import Drift
from icenav.mission import resolve
from icenav.planning.mdp import action_sets
from icenav.simulation import simulate
from icenav.simulation.montecarlo import release_times
from icenav.simulation.oracle import ClairvoyantFollower, plan_oracle
from icenav.streams import VehicleStreams


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--days", type=float, default=90.0)
    parser.add_argument("--stride-z", type=float, default=25.0)
    args = parser.parse_args()
    mission = Mission(planner=PlannerConfig(stride_z_m=args.stride_z),
                      experiment=ExperimentConfig(rollouts=args.n, horizon_days=args.days))
    resolved = resolve(mission, "run")
    cavity, regions, start = resolved.cavity, list(resolved.regions), resolved.start
    planner, vehicle, experiment = mission.planner, mission.vehicle, mission.experiment
    t0 = release_times(cavity.flow, experiment,
                       VehicleStreams.from_seed(experiment.seed, np.arange(args.n)))
    flight = {"start_xyz": start, "n": args.n, "regions": regions, "vehicle": vehicle,
              "planner": planner, "experiment": experiment, "start_times": t0,
              "progress": False}
    simulate(cavity, Drift(), **{**flight, "n": 2, "start_times": t0[:2]})  # compile
    clock = time.perf_counter()
    simulate(cavity, Drift(), **flight)
    baseline = time.perf_counter() - clock
    print(f"baseline: uncontrolled rollouts of {args.n} vehicles over {args.days:g} days: "
          f"{baseline:.1f} s")

    plan_oracle(cavity, regions, float(t0.min()), float(t0.min()) + 2 * planner.decision_period_s,
                planner=planner, vehicle=vehicle, stride_z_m=args.stride_z, progress=False)
    clock = time.perf_counter()
    plan = plan_oracle(cavity, regions, float(t0.min()),
                       float(t0.max()) + args.days * 86400.0, planner=planner, vehicle=vehicle,
                       stride_z_m=args.stride_z, progress=False)
    backward = time.perf_counter() - clock
    lattice = plan.lattice
    slots = plan.times_to_go.shape[0] - 1
    feasible = action_sets(lattice, planner.decision_period_s, vehicle.ascent_rate_m_s,
                           vehicle.descent_rate_m_s)
    passed = np.abs(np.arange(lattice.n_levels)[None, :] - lattice.state_level[:, None]) + 1
    moves = float((passed * feasible).sum()) * slots
    print(f"backward pass: {lattice.n_states} states x {slots} slots, {moves:.3g} inner moves: "
          f"{backward:.1f} s ({backward / baseline:.2f}x baseline; {1e3 * backward / slots:.1f} "
          f"ms per slot, {1e9 * backward / slots / lattice.n_states:.0f} ns per state and slot, "
          f"{1e9 * backward / moves:.2f} ns per inner move); times kept: "
          f"{plan.times_to_go.nbytes / 1e6:.0f} MB")

    clock = time.perf_counter()
    best, _ = plan.best_step(cavity, vehicle, np.broadcast_to(np.asarray(start), (args.n, 3)),
                             t0)
    release = time.perf_counter() - clock
    print(f"decision from the release point: {release:.2f} s; the oracle reaches "
          f"{np.mean(best <= args.days * 86400.0):.1%}")

    clock = time.perf_counter()
    flown = simulate(cavity, ClairvoyantFollower(cavity, plan, vehicle), **flight)
    follower = time.perf_counter() - clock
    print(f"plan flown: {follower:.1f} s ({follower / baseline:.2f}x baseline), reaches "
          f"{np.mean(flown.status == 1):.1%}")


if __name__ == "__main__":
    main()
