"""The exact forecast of a solved MDP policy (``icenav.planning.reach``): its cost against the
MDP build it needs, measured in the same run, and how far it is from the MDP flown in the
record at several start states.

    .venv/bin/python benchmarks/bench_forecast.py [--data PATH --delta-t S --cyclic] [--n 500]
        [--starts 5] [--seed 3]

Scenario: the built-in synthetic cavity (or ``--data``), its automatic start and grounding
zone, the default planner and experiment (90 days). Prints the MDP build (the baseline, s), the
policy's chain and the forecast over the horizon (s and ratios to the baseline), then a table:
the start's nearest lattice state and ``--starts`` states drawn at random (``--seed``) among
those with a forecast between 20 and 95 %, each with the forecast (reached / lost / timed out,
median arrival), N vehicles flown in the stochastic flow model itself in continuous space
(``fly_flow_model``: independent samples each decision, no spreading over the lattice cell)
and N MDP vehicles flown from it in the record (reached with its Wilson 95 % interval, lost,
timed out, median arrival). The README's "Release planning" tables come from it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from icenav.config import DataConfig, ExperimentConfig, Mission
from icenav.guidance import MDPController
from icenav.mission import resolve
from icenav.planning import GuidanceMDP, plan
from icenav.planning.reach import forecast_reach
from icenav.report.table import wilson_interval
from icenav.simulation import Outcome, decision_count, simulate


def fly_flow_model(store, statistics, geometry, regions, sea_margin_m: float, start: int,
                   n: int, decisions: int, delta_s: float, rng: np.random.Generator):
    """(reached, lost) fractions of n vehicles flown in the stochastic flow model itself,
    in continuous space: each decision a vehicle takes the action of its nearest lattice
    state, draws one of that state's flow samples (independent from one decision to the next,
    with the samples' weights) and moves by (u·δ, v·δ) to the target level; it is lost
    outside navigable water, the lattice or over the open sea, as the MDP counts it."""
    lattice = store.lattice
    x, y, z = (np.full(n, a[start]) for a in lattice.state_positions())
    running = np.ones(n, dtype=bool)
    reached = np.zeros(n, dtype=bool)
    sea = geometry.sea(sea_margin_m)
    for _ in range(decisions):
        alive = np.flatnonzero(running)
        if alive.size == 0:
            break
        state = store.nearest_state(x[alive], y[alive], z[alive])[0]
        sample = rng.choice(statistics.n_samples, size=alive.size, p=statistics.sample_weight)
        x[alive] += statistics.u[state, sample] * delta_s
        y[alive] += statistics.v[state, sample] * delta_s
        z[alive] = lattice.z[store.action[state]]
        inside = lattice.locate(x[alive], y[alive]).inside
        j, i = geometry.column_of(x[alive], y[alive])
        ok = inside & geometry.navigable(x[alive], y[alive], z[alive]) & ~sea[j, i]
        arrived = ok & np.any([r.contains(geometry, x[alive], y[alive], z[alive])
                               for r in regions], axis=0)
        reached[alive[arrived]] = True
        running[alive[arrived | ~ok]] = False
    return reached.mean(), (~reached & ~running).mean()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None)
    parser.add_argument("--delta-t", type=float, default=None)
    parser.add_argument("--cyclic", action="store_true")
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()
    data = DataConfig(path=args.data, delta_t_s=args.delta_t, cyclic=args.cyclic or None)
    mission = Mission(data=data, experiment=ExperimentConfig(rollouts=args.n))
    resolved = resolve(mission, "run")
    cavity = resolved.cavity
    planned = plan(cavity, resolved.lattice, mission.planner, mission.vehicle, progress=False)
    store = planned.store
    decisions = decision_count(mission.experiment, mission.planner)

    clock = time.perf_counter()
    mdp = GuidanceMDP.build(store.lattice, cavity.geometry, planned.flow_statistics,
                            mission.planner, mission.vehicle)
    build = time.perf_counter() - clock
    clock = time.perf_counter()
    chain = mdp.policy_chain(store.action)
    chain_s = time.perf_counter() - clock
    clock = time.perf_counter()
    everywhere = forecast_reach(mdp, store.action, decisions)
    forecast_s = time.perf_counter() - clock
    print(f"{mdp.n_states} states, chain {chain.transitions.nnz} non-zeros, {decisions} "
          f"decisions")
    print(f"MDP build (baseline)      {build:7.2f} s")
    print(f"policy chain              {chain_s:7.2f} s  {chain_s / build:6.2f} x baseline")
    print(f"forecast over the horizon {forecast_s:7.2f} s  {forecast_s / build:6.2f} x baseline "
          "(chain included)")

    rng = np.random.default_rng(args.seed)
    start = int(store.nearest_state(*resolved.start)[0][0])
    p = everywhere.reach_any
    pool = np.flatnonzero((p > 0.2) & (p < 0.95))
    states = [start, *rng.choice(pool, min(args.starts, pool.size), replace=False)]
    tracked = forecast_reach(mdp, store.action, decisions, tracked_states=states)
    x, y, z = store.lattice.state_positions()
    print("\n| state (x, y, z) | forecast reached / lost / timed out, median [h] | "
          f"flow model, continuous ({args.n}): reached (95 % CI) / lost | "
          f"flown in the record ({args.n}): reached (95 % CI) / lost / timed out, median [h] |")
    print("|---|---|---|---|")
    model_rng = np.random.default_rng(args.seed + 1)
    statistics = planned.flow_statistics.pooled(
        store.lattice, mission.planner.pool_radius_strides).spread(
        mission.planner.flow_spread_factor)
    for s in states:
        flown = simulate(cavity, MDPController(store), start_xyz=(x[s], y[s], z[s]), n=args.n,
                         regions=resolved.regions, vehicle=mission.vehicle,
                         planner=mission.planner, experiment=mission.experiment,
                         progress=False)
        reached = flown.status == Outcome.REACHED
        low, high = wilson_interval(int(reached.sum()), args.n)
        lost = np.isin(flown.status, [Outcome.SWEPT, Outcome.GROUNDED]).mean()
        timed_out = (flown.status == Outcome.TIMEOUT).mean()
        median = np.median(flown.arrival_time_s[reached]) / 3600 if reached.any() else np.nan
        f = tracked.at(s)
        forecast_median = f["median_arrival_h"]
        model_reached, model_lost = fly_flow_model(
            store, statistics, cavity.geometry, resolved.regions,
            mission.planner.sea_margin_km * 1000.0, s, args.n, decisions,
            mission.planner.decision_period_s, model_rng)
        m_low, m_high = wilson_interval(int(round(model_reached * args.n)), args.n)
        print(f"| ({x[s] / 1000:.0f} km, {y[s] / 1000:.0f} km, {z[s]:.0f} m)"
              f"{', the start' if s == start else ''} | {100 * f['reached']:.1f} / "
              f"{100 * f['lost']:.1f} / {100 * f['timed_out']:.1f} %, "
              f"{'—' if forecast_median is None else f'{forecast_median:.0f}'} | "
              f"{100 * model_reached:.1f} % ({100 * m_low:.1f}–{100 * m_high:.1f}) / "
              f"{100 * model_lost:.1f} % | "
              f"{100 * reached.mean():.1f} % ({100 * low:.1f}–{100 * high:.1f}) / "
              f"{100 * lost:.1f} / {100 * timed_out:.1f} %, {median:.0f} |")


if __name__ == "__main__":
    main()
