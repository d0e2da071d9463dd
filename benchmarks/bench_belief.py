"""Compute per decision of each belief policy, on one core: milliseconds per decision per vehicle,
against the MDP's nearest-state lookup measured in the same run.

    .venv/bin/python benchmarks/bench_belief.py [--n 200] [--days 5] [--particles 300]

Scenario: the built-in synthetic cavity, its automatic start and grounding zone, a policy planned
with the default ``PlannerConfig``. Each policy flies N vehicles for ``--days`` in the
experiment's own simulator; a decision's compute is the time in the controller's ``command``
(for QMDP over particles: weighing by the readings, resampling, the QMDP expectation over
``belief_points`` particles and moving the particles through the decision period; for the belief
lookahead also its next-step loss over ``lookahead_hypotheses`` predicted readings), summed over
every decision and divided by the vehicle-decisions taken. numba runs on one thread, as a float's
processor would. Policies: ``mdp`` (baseline), ``qmdp`` (the paper's Gaussian belief, 27
Gauss–Hermite points), ``qmdp_pf`` and ``lookahead_pf``, each with the Gaussian fix and with
acoustic sensing (sources along the ice front, ``localisation.acoustic`` defaults). N vehicles
decide together, so per-call overhead is shared; ``--n 1`` gives the cost on one vehicle's own
processor.
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np

from icenav.config import ExperimentConfig, LocalisationConfig, PlannerConfig, VehicleConfig
from icenav.guidance.registry import build_controller
from icenav.ocean.inflow import choose_start
from icenav.ocean.regions import default_regions
from icenav.ocean.synthetic import synthetic_cavity
from icenav.planning import Lattice, plan
from icenav.simulation import Outcome, sensor_for, simulate


class CommandClock:
    """Wraps a controller class's ``command``: seconds spent in it and vehicle-decisions."""

    def __init__(self, cls):
        self.cls, self.original = cls, cls.command
        self.seconds, self.decisions = 0.0, 0

    def __enter__(self):
        clock, original = self, self.original

        def command(controller, observation):
            start = time.perf_counter()
            result = original(controller, observation)
            clock.seconds += time.perf_counter() - start
            clock.decisions += int(np.count_nonzero(observation.live))
            return result

        self.cls.command = command
        return self

    def __exit__(self, *exc):
        self.cls.command = self.original


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200, help="vehicles per policy")
    parser.add_argument("--days", type=float, default=5.0, help="days flown")
    parser.add_argument("--particles", type=int, default=300, help="particles per vehicle")
    args = parser.parse_args()
    numba.set_num_threads(1)

    cavity = synthetic_cavity()
    planner, vehicle = PlannerConfig(), VehicleConfig()
    regions = default_regions(cavity.geometry, planner)
    start, _ = choose_start(cavity, regions, planner.sample_fraction)
    lattice = Lattice.for_planner(cavity.geometry, regions, planner, vehicle)
    store, statistics, _ = plan(cavity, lattice, planner, vehicle, progress=False)
    experiment = ExperimentConfig(rollouts=args.n, horizon_days=args.days)
    sources = cavity.geometry.along_ice_front(LocalisationConfig().acoustic.automatic_sources)
    cases = {
        "mdp": ("mdp", LocalisationConfig()),
        "qmdp (Gaussian, 27 points)": ("qmdp", LocalisationConfig()),
        "qmdp_pf, Gaussian fix": ("qmdp_pf", LocalisationConfig(particles=args.particles)),
        "qmdp_pf, acoustic": ("qmdp_pf", LocalisationConfig(particles=args.particles,
                                                            sensing="acoustic")),
        "lookahead_pf, Gaussian fix": ("lookahead_pf",
                                       LocalisationConfig(particles=args.particles)),
        "lookahead_pf, acoustic": ("lookahead_pf", LocalisationConfig(particles=args.particles,
                                                                      sensing="acoustic")),
    }
    print(f"built-in cavity, {lattice.n_states} states, N = {args.n}, {args.days:g} days, "
          f"decision every {planner.decision_period_s / 3600:g} h, numba threads: "
          f"{numba.get_num_threads()}")
    print(f"{'policy':>28} {'decisions':>10} {'ms/decision':>12} {'x MDP':>8}  reached")
    baseline = None
    for label, (name, localisation) in cases.items():
        def fly(n, days, name=name, localisation=localisation):
            controller = build_controller(
                name, store, cavity.geometry, experiment, vehicle, localisation,
                statistics=statistics, decision_period_s=planner.decision_period_s,
                sources_xy=sources)
            sensor = sensor_for(name, localisation, geometry=cavity.geometry, sources_xy=sources)
            with CommandClock(type(controller)) as clock:
                rollouts = simulate(cavity, controller, sensor=sensor, start_xyz=start, n=n,
                                    regions=regions, vehicle=vehicle, planner=planner,
                                    experiment=experiment.model_copy(
                                        update={"horizon_days": days}),
                                    progress=False)
            return clock, rollouts

        fly(4, 0.5)  # compile first
        clock, rollouts = fly(args.n, args.days)
        per_decision = 1e3 * clock.seconds / max(clock.decisions, 1)
        baseline = baseline or per_decision
        reached = int(np.count_nonzero(rollouts.status == Outcome.REACHED))
        print(f"{label:>28} {clock.decisions:10d} {per_decision:12.3f} "
              f"{per_decision / baseline:8.1f}  {reached}/{args.n}")


if __name__ == "__main__":
    main()
