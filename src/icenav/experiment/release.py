"""Release planning (``icenav release``): where along the ice front a ship should release the
floats, from the solved policy's forecast outcome probabilities, confirmed by Monte Carlo.

Every lattice state over open water (a column of the planning model that is wet and not under
the ice, inside the sea margin: where a ship can put a float in, at any depth the lattice holds
above the vehicle's depth rating) is a candidate release point. Its probability of reaching an
end region within the experiment's horizon under the MDP policy is forecast for the planning
model's flow (``planning.reach``, at ``experiment.forecast_refinement``); the candidates are
ranked by it (ties: the shorter mean arrival). The best depth of each of the ``CONFIRMED``
best columns, the release sweep's best flown column (below) when it is none of them, and the
mission's own start (given, or automatic) are then flown by ``experiment.rollouts`` vehicles
each in the truth under ``experiment.release_policy`` (the MDP by default; a belief policy
flies with the mission's sensing), released at the same random times, and the one that
delivers the most vehicles (ties: the shorter median arrival) is recommended: the simulator
confirms the forecast or overrules it, for the forecast ignores the flow's correlation in time
and knows only the planning model, and can be off by tens of percentage points. The
recommendation's outcomes by release time say when to release.

The release sweep answers where and when at once, for every candidate column: the best depth
of each (by the forecast) is flown by ``SWEEP_VEHICLES`` vehicles of that policy in the truth,
every column with the same release times, and each column's reached fraction is reported
overall and per release-time bin, with the rank correlation (Spearman) between the forecast
and the flights over the columns, which says how far the forecast can be trusted to rank
release points.

Outputs: ``release.csv`` (every candidate, best first), ``release.json`` (the recommendation,
the start, their forecasts and flights, the outcomes by release time, provenance),
``release_map.png`` (the forecast over the cavity, best depth of each column, the candidates,
the recommendation and the start), ``release_times.png``, ``release_sweep.csv`` and
``release_sweep.png`` (every candidate column's forecast beside its flights by release time).
"""

from __future__ import annotations

import csv
import io
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from icenav.atomic import write_text
from icenav.errors import MissionError
from icenav.experiment.protocol import (
    fly_policies,
    model_start,
    plan_stages,
    policy_forecast,
    sources_record,
    with_forecast_start,
)
from icenav.experiment.stages import PlanningStages
from icenav.mission.resolved import ResolvedMission
from icenav.ocean.regions import start_problem
from icenav.outputs import output_folder, outputs_in_progress
from icenav.planning.reach import (
    ReachForecast,
    rank_candidates,
    release_candidates,
)
from icenav.report.figures import write_release_figures
from icenav.report.table import POLICY_LABELS, jsonable, summarise, wilson_interval
from icenav.simulation.montecarlo import release_times
from icenav.simulation.outcomes import Outcome
from icenav.streams import VehicleStreams

log = logging.getLogger("icenav")

#: Candidates flown (the best depth of each of the best columns of the forecast).
CONFIRMED = 3

#: Release-time bins of the flights' outcomes over the release window.
RELEASE_TIME_BINS = 5

#: Vehicles flown from the best depth of every candidate column in the release sweep (the same
#: release times for every column: about SWEEP_VEHICLES / RELEASE_TIME_BINS per bin).
SWEEP_VEHICLES = 50

SWEEP_COLUMNS = ("x", "y", "z_m", "forecast_reached", "flown_reached",
                 *(f"flown_bin_{k + 1}" for k in range(RELEASE_TIME_BINS)))

CSV_COLUMNS = ("rank", "x", "y", "z_m", "reached", "lost", "timed_out", "mean_arrival_h")


@dataclass
class ReleasePlan:
    """What ``plan_release`` produced.

    Attributes:
        results: the content of ``release.json``.
        text: a readable summary.
        out_dir: the output folder.
    """

    results: dict
    text: str
    out_dir: Path


def _candidates_csv(resolved: ResolvedMission, forecast: ReachForecast,
                    ranked: np.ndarray) -> str:
    lattice, grid = resolved.lattice, resolved.model.grid
    x, y, z = (a[ranked] for a in lattice.state_positions())
    xn, yn = grid.to_native(x, y)
    mean_h = forecast.mean_arrival_decisions[ranked] * forecast.decision_period_s / 3600.0
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for rank, row in enumerate(zip(np.atleast_1d(xn), np.atleast_1d(yn), z,
                                   forecast.reach_any[ranked], forecast.lost[ranked],
                                   forecast.timed_out[ranked], mean_h, strict=True), start=1):
        writer.writerow([rank, *(f"{v:.6g}" for v in row[:3]),
                         *(f"{v:.6f}" for v in row[3:6]),
                         "" if np.isnan(row[6]) else f"{row[6]:.1f}"])
    return buffer.getvalue()


def _release_bins(times: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(n,) int64 bin of each release time (s) among the ``edges`` (s, increasing; the last
    bin holds its upper edge)."""
    return np.clip(np.searchsorted(edges, times, side="right") - 1, 0, edges.size - 2)


def _by_release_time(rollouts: dict, edges: np.ndarray, record_start_s: float) -> list[dict]:
    """Each flight's reached fraction (with its Wilson 95 % interval) in each bin of release
    time between ``edges`` (s; reported in days since the record's first snapshot)."""
    rows = []
    for k in range(edges.size - 1):
        row = {"from_day": (edges[k] - record_start_s) / 86400.0,
               "to_day": (edges[k + 1] - record_start_s) / 86400.0}
        for name, batch in rollouts.items():
            inside = _release_bins(batch.start_time_s, edges) == k
            n, reached = int(inside.sum()), int(((batch.status == Outcome.REACHED) & inside).sum())
            row[name] = {"n": n, "reached_fraction": reached / n if n else None,
                         "reached_ci95": list(wilson_interval(reached, n)) if n else None}
        rows.append(row)
    return rows


def _sweep(resolved: ResolvedMission, stages: PlanningStages, outcomes: ReachForecast,
           ranked: np.ndarray, edges: np.ndarray, progress: bool, timings: dict) -> dict:
    """The release sweep (module docstring): one row per candidate column that is a usable
    start in the truth, columns in the order of their forecast."""
    m, store, model, cavity = resolved.mission, stages.store, resolved.model, resolved.cavity
    lattice = store.lattice
    _, first = np.unique(lattice.state_column[ranked], return_index=True)
    states = ranked[np.sort(first)]  # the best depth of every column, best column first
    x, y, z = (a[states] for a in lattice.state_positions())
    tx, ty = model.grid.local_to(cavity.grid, x, y)
    usable = np.array([start_problem(cavity.geometry, resolved.regions, a, b, c) is None
                       for a, b, c in zip(tx, ty, z, strict=True)], dtype=bool)
    states, tx, ty, z = states[usable], tx[usable], ty[usable], z[usable]
    times = release_times(cavity.flow, m.experiment,
                          VehicleStreams.from_seed(m.experiment.seed, np.arange(SWEEP_VEHICLES)))
    log.info("release sweep: %d columns x %d vehicles", states.size, SWEEP_VEHICLES)
    policy = m.experiment.release_policy
    experiment = m.experiment.model_copy(update={"policies": (policy,),
                                                 "rollouts": states.size * SWEEP_VEHICLES})
    rollouts, _ = fly_policies(resolved, store, stages.flow_statistics, cavity,
                               list(resolved.regions),
                               np.repeat(np.column_stack([tx, ty, z]), SWEEP_VEHICLES, axis=0),
                               progress, None, timings, "sweep_", experiment,
                               np.tile(times, states.size))
    reached = (rollouts[policy].status == Outcome.REACHED).reshape(states.size, SWEEP_VEHICLES)
    in_bin = _release_bins(times, edges)
    forecast = outcomes.reach_any[states]
    flown = reached.mean(axis=1)
    xn, yn = cavity.grid.to_native(tx, ty)
    rows = [{"native": [float(a), float(b), float(c)], "state": int(s),
             "forecast_reached": float(f), "flown_reached": float(r),
             "flown_by_bin": [float(reached[k, in_bin == b].mean()) if np.any(in_bin == b)
                              else None for b in range(edges.size - 1)]}
            for k, (a, b, c, s, f, r) in enumerate(zip(np.atleast_1d(xn), np.atleast_1d(yn), z,
                                                       states, forecast, flown, strict=True))]
    best = int(np.argmax(flown)) if states.size else None
    return {"policy": policy, "vehicles_per_column": SWEEP_VEHICLES, "columns": int(states.size),
            "spearman_forecast_flown": (float(spearmanr(forecast, flown).statistic)
                                        if states.size > 2 and np.ptp(forecast) > 0
                                        and np.ptp(flown) > 0 else None),
            "best_flown": None if best is None else rows[best], "rows": rows}


def _sweep_csv(sweep: dict) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(SWEEP_COLUMNS)
    for row in sweep["rows"]:
        writer.writerow([*(f"{v:.6g}" for v in row["native"]),
                         f"{row['forecast_reached']:.6f}", f"{row['flown_reached']:.4f}",
                         *("" if v is None else f"{v:.4f}" for v in row["flown_by_bin"])])
    return buffer.getvalue()


def plan_release(resolved: ResolvedMission, out_dir: str | Path, *,
                 progress: bool = True) -> ReleasePlan:
    """``icenav release`` for a mission resolved for ``"run"`` (module docstring)."""
    m = resolved.mission
    out = output_folder(out_dir)
    with outputs_in_progress(out, "release") as outputs:
        stages = plan_stages(resolved, out, progress, None, outputs.run_id)
        store, model = stages.store, resolved.model
        candidates = release_candidates(store.lattice, model.geometry)
        if candidates.size == 0:
            raise MissionError([
                f"{model.source}: no lattice state lies over open water (wet and not under "
                "the ice) to release from: the planning model has no open water in front of "
                "the ice inside the sea margin (planner.sea_margin_km = "
                f"{m.planner.sea_margin_km:g}); widen the margin or refine the lattice"])
        resolved = with_forecast_start(resolved, stages)
        start_state = int(store.nearest_state(*model_start(resolved))[0][0])
        outcomes = policy_forecast(resolved, stages, tracked_states=[*candidates, start_state])
        ranked = rank_candidates(outcomes, candidates)
        _, first = np.unique(store.lattice.state_column[ranked], return_index=True)
        shortlist = ranked[np.sort(first)[:CONFIRMED]]  # the best depth of the best columns
        policy = m.experiment.release_policy
        experiment = m.experiment.model_copy(update={"policies": (policy,)})
        timings: dict[str, float] = {}
        positions = np.column_stack(store.lattice.state_positions())
        grid = resolved.cavity.grid
        points, flights = [], {}

        def fly(label: str, state: int, how: str, where: tuple[float, float, float]) -> dict:
            log.info("release planning: %s flown from %s", POLICY_LABELS[policy], label)
            tx, ty, z = where
            rollouts, _ = fly_policies(resolved, store, stages.flow_statistics, resolved.cavity,
                                       list(resolved.regions), where, progress, None,
                                       timings, f"{label.replace(' ', '_')}_", experiment)
            flights[label] = rollouts[policy]
            return {"label": label, "state": int(state), "how": how,
                    "native": [*map(float, grid.to_native(tx, ty)), z],
                    "local_m": [tx, ty, z], "forecast": outcomes.at(int(state)),
                    "monte_carlo": summarise(rollouts[policy])}

        for rank, state in enumerate(shortlist, start=1):
            x, y, z = (float(v) for v in positions[state])
            tx, ty = (float(v) for v in model.grid.local_to(grid, x, y))
            problem = start_problem(resolved.cavity.geometry, resolved.regions, tx, ty, z)
            if problem is not None:
                log.warning("release candidate %d (x = %.6g, y = %.6g m on the planning "
                            "model, z = %g m) is not flown: in the truth %s it is %s",
                            rank, x, y, z, resolved.cavity.source, problem)
                continue
            points.append(fly(f"candidate {rank}", state, f"rank {rank} of the forecast",
                              (tx, ty, z)))
        start = fly("start", start_state, resolved.start_text, resolved.start)
        times = np.concatenate([r.start_time_s for r in flights.values()])
        edges = np.linspace(times.min(), times.max(), RELEASE_TIME_BINS + 1)
        record_start = float(resolved.cavity.flow.times[0])
        sweep = _sweep(resolved, stages, outcomes, ranked, edges, progress, timings)
        swept = sweep["best_flown"]
        if swept is not None and swept["state"] not in {p["state"] for p in (*points, start)}:
            x, y, z = (float(v) for v in positions[swept["state"]])
            tx, ty = (float(v) for v in model.grid.local_to(grid, x, y))
            points.append(fly("sweep best", swept["state"], "the sweep's best flown column",
                              (tx, ty, z)))
        points.append(start)
        best = max(points, key=lambda p: (p["monte_carlo"]["reached_fraction"], -(
            np.inf if p["monte_carlo"]["median_time_h"] is None
            else p["monte_carlo"]["median_time_h"])))
        best_xy = (model_start(resolved)[:2] if best["label"] == "start"
                   else tuple(positions[best["state"], :2]))
        results = jsonable({
            **sources_record(resolved, outputs.run_id),
            "policy_store": {"path": stages.report["path"], "array_hash": store.array_hash},
            "candidates": {"count": int(candidates.size),
                           "meaning": "lattice states over open water (wet, not under the "
                                      "ice), every level above the depth rating"},
            "horizon_decisions": outcomes.decisions,
            "flown_policy": policy,
            "recommended": best["label"],
            "points": points,
            "by_release_time": _by_release_time(flights, edges, record_start),
            "sweep": sweep,
            "timings_s": timings,
        })
        outputs.add(write_text(out / "release.csv", _candidates_csv(resolved, outcomes,
                                                                     ranked)))
        outputs.add(write_text(out / "release_sweep.csv", _sweep_csv(results["sweep"])))
        outputs.add(*write_release_figures(
            out, store.lattice, outcomes.reach_any, candidates, model,
            regions=resolved.model_regions, recommended_xy=best_xy,
            start_xy=model_start(resolved)[:2],
            by_release_time=[{k: v for k, v in row.items()
                              if k in ("from_day", "to_day", best["label"], "start")}
                             for row in results["by_release_time"]],
            sweep=results["sweep"], bin_days=(edges - record_start) / 86400.0, policy=policy,
            caption=f"Planned on {model.source}; flown in {resolved.cavity.source}").values())
        outputs.add(write_text(out / "release.json", json.dumps(results, indent=2) + "\n"))
    return ReleasePlan(results=results, text=release_text(results), out_dir=out)


def release_text(results: dict) -> str:
    """The flown candidates and the mission's start, the recommendation, and the outcomes by
    release time, as lines of text."""
    points = results["points"]
    labels = [p["label"] for p in points]
    n_candidates = sum(label.startswith("candidate") for label in labels)
    lines = [f"{results['candidates']['count']} candidate release states over open water; "
             f"the best {n_candidates} of the forecast ({points[0]['forecast']['method']}), "
             + ("the sweep's best flown column, " if "sweep best" in labels else "")
             + f"and the mission's start, each flown by {points[0]['monte_carlo']['n']} "
             f"{POLICY_LABELS[results['flown_policy']]} vehicles in the truth:"]
    for point in points:
        mc, forecast = point["monte_carlo"], point["forecast"]
        low, high = mc["reached_ci95"]
        where = ", ".join(f"{v:.6g}" for v in point["native"])
        mark = " <- recommended" if point["label"] == results["recommended"] else ""
        lines.append(f"  {point['label']:<11} ({where}): forecast {100 * forecast['reached']:.1f}"
                     f" %, flown {100 * mc['reached_fraction']:.1f} % ({100 * low:.1f}–"
                     f"{100 * high:.1f} %), median "
                     + ("—" if mc["median_time_h"] is None else f"{mc['median_time_h']:.0f} h")
                     + mark)
    lines.append(f"  the start: {points[-1]['how']}")
    shown = tuple(dict.fromkeys((results["recommended"], "start")))
    lines.append(f"Reached by release time (days of the record; {' / '.join(shown)}): " + "; ".join(
        f"{row['from_day']:.1f}–{row['to_day']:.1f}: "
        + " / ".join("—" if row[k]["reached_fraction"] is None
                     else f"{100 * row[k]['reached_fraction']:.0f} %" for k in shown)
        for row in results["by_release_time"]))
    sweep = results["sweep"]
    if sweep["rows"]:
        best = sweep["best_flown"]
        rho = sweep["spearman_forecast_flown"]
        lines.append(
            f"Release sweep: {sweep['columns']} candidate columns x "
            f"{sweep['vehicles_per_column']} vehicles; best flown: "
            + ", ".join(f"{v:.6g}" for v in best["native"])
            + f" ({100 * best['flown_reached']:.0f} % flown, forecast "
            f"{100 * best['forecast_reached']:.1f} %); Spearman rank correlation of forecast "
            "and flights over the columns: " + ("—" if rho is None else f"{rho:.2f}"))
    return "\n".join(lines)
