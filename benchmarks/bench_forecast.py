"""The forecast of a solved MDP policy without Monte Carlo (``icenav.planning.reach``): its cost
against the MDP build it needs, measured in the same run, and how far it is from the flow model
flown in continuous space and from the MDP flown in the record, at several start states.

    .venv/bin/python benchmarks/bench_forecast.py [--data PATH --delta-t S --cyclic] [--n 500]
        [--starts 5] [--seed 3] [--refinements 1,2,3]

Scenario: the built-in synthetic cavity (or ``--data``), its automatic start and grounding
zone, the default planner and experiment (90 days). Prints the MDP build (the baseline, s),
the MDP's own chain and the flow-model operator at each ``--refinements`` with the forecast
over the horizon (s and ratios to the baseline), then a table: the start's nearest lattice state
and ``--starts`` states drawn at random (``--seed``) among those with a forecast (at the
finest refinement) between 15 and 85 %, each with the reached probability of the MDP's chain
and of the flow-model forecast at each refinement, N vehicles flown in the flow model in
continuous space (``planning.reach.fly_flow_model``) and N MDP vehicles flown in the record
(reached with its Wilson 95 % interval). The README's "Release planning" tables come from it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from icenav.config import DataConfig, ExperimentConfig, Mission
from icenav.guidance import MDPController
from icenav.mission import resolve
from icenav.planning import GuidanceMDP, plan
from icenav.planning.reach import (
    ForecastOperator,
    flow_model_operator,
    fly_flow_model,
    forecast_from,
    forecast_reach,
)
from icenav.report.table import wilson_interval
from icenav.simulation import Outcome, decision_count, simulate


def timed(work):
    """(result, seconds) of ``work()``."""
    clock = time.perf_counter()
    result = work()
    return result, time.perf_counter() - clock


def percent_ci(hits: int, n: int) -> str:
    low, high = wilson_interval(hits, n)
    return f"{100 * hits / n:.1f} % ({100 * low:.1f}–{100 * high:.1f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None)
    parser.add_argument("--delta-t", type=float, default=None)
    parser.add_argument("--cyclic", action="store_true")
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--refinements", default="1,2,3")
    args = parser.parse_args()
    refinements = [int(r) for r in args.refinements.split(",")]
    data = DataConfig(path=args.data, delta_t_s=args.delta_t, cyclic=args.cyclic or None)
    mission = Mission(data=data, experiment=ExperimentConfig(rollouts=args.n))
    resolved = resolve(mission, "run")
    cavity, planner = resolved.cavity, mission.planner
    planned = plan(cavity, resolved.lattice, planner, mission.vehicle, progress=False)
    store = planned.store
    decisions = decision_count(mission.experiment, planner)
    statistics = planned.flow_statistics.as_planned(store.lattice, planner)
    where = {"decision_period_s": planner.decision_period_s,
             "sea_margin_m": planner.sea_margin_km * 1000.0}
    regions = resolved.model_regions

    mdp, build = timed(lambda: GuidanceMDP.build(store.lattice, cavity.geometry,
                                                 planned.flow_statistics, planner,
                                                 mission.vehicle))
    print(f"{mdp.n_states} states, {decisions} decisions")
    print(f"MDP build (baseline)               {build:7.2f} s")
    start = int(store.nearest_state(*resolved.start)[0][0])
    forecasts = {}
    for label, make in [("MDP's chain", lambda: ForecastOperator.of_chain(mdp, store.action)),
                        *[(f"flow model, r = {r}", lambda r=r: flow_model_operator(
                            store, statistics, cavity.geometry, regions, refinement=r,
                            **where)) for r in refinements]]:
        operator, made = timed(make)
        forecasts[label], run = timed(lambda op=operator: forecast_reach(op, decisions))
        forward, ahead = timed(lambda op=operator: forecast_from(op, start, decisions))
        print(f"{label:<20} operator {made:6.2f} s ({made / build:5.2f}x), forecast {run:6.2f} s"
              f" ({run / build:5.2f}x), {operator.interpolation.shape[0]} states, "
              f"{operator.interpolation.nnz} non-zeros; from the start alone, carried forward: "
              f"{ahead:6.2f} s ({ahead / build:5.2f}x), reached {100 * forward.reach_any[0]:.2f} %"
              f" (every state's: {100 * forecasts[label].reach_any[start]:.2f} %)")

    rng = np.random.default_rng(args.seed)
    p = forecasts[f"flow model, r = {refinements[-1]}"].reach_any
    pool = np.flatnonzero((p > 0.15) & (p < 0.85))
    states = [start, *rng.choice(pool, min(args.starts, pool.size), replace=False)]
    positions = np.column_stack(store.lattice.state_positions())
    print("\n| state (x, y, z) | " + " | ".join(forecasts) + f" | flow model, continuous "
          f"({args.n}) | flown in the record ({args.n}) |")
    print("|---" * (len(forecasts) + 3) + "|")
    model_rng = np.random.default_rng(args.seed + 1)
    for s in states:
        x, y, z = positions[s]
        flown = simulate(cavity, MDPController(store), start_xyz=(x, y, z), n=args.n,
                         regions=resolved.regions, vehicle=mission.vehicle, planner=planner,
                         experiment=mission.experiment, progress=False)
        model = fly_flow_model(store, statistics, cavity.geometry, regions, (x, y, z), args.n,
                               decisions, rng=model_rng, **where)
        print(f"| ({x / 1000:.0f} km, {y / 1000:.0f} km, {z:.0f} m)"
              f"{', the start' if s == start else ''} | "
              + " | ".join(f"{100 * f.reach_any[s]:.1f} %" for f in forecasts.values())
              + f" | {percent_ci(int((model >= 0).sum()), args.n)} | "
              f"{percent_ci(int((flown.status == Outcome.REACHED).sum()), args.n)} |")


if __name__ == "__main__":
    main()
