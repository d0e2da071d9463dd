"""The paper's Monte Carlo guidance experiment as a protocol of stages: plan → roll out → report.

Protocol (Rossi et al., "Numerical Experiments"): build and solve the guidance MDP on the
record's flow statistics; release ``rollouts`` vehicles per policy at one start point, each at a
random time of the record, into the full time-varying flow; each has ``horizon_days`` to reach
an end region. The policies share the vehicles' start times and random streams (common random
numbers), so their differences are the policies' and not the draws'. Each policy flies with its
sensing model (``simulation.sensing.sensor_for``): the perfect-knowledge policies with a perfect
sensor, QMDP with the paper's Gaussian fix.

Planning model and truth: the plan (flow statistics, lattice, policy) is made on the resolved
mission's ``model`` and the vehicles fly in its ``cavity``, the truth; they are the same flow
unless the mission's ``[plan]`` names another source or a time window, or ``[data]`` a held-out
window of the record. Flown in another truth, each controller is wrapped in a
``ModelFrameController`` (it sees its observations in its model's frame, and counts decisions
where its model has no water), and the results count the vehicles grounded where the model has
water; both say where plan and truth disagree. With
``compare_in_sample`` the same policies are also flown in the model itself, so the in-sample
and the out-of-sample rows stand side by side.

With ``experiment.oracle`` the clairvoyant oracle (``simulation.oracle``) is computed in the
truth for the same releases (a cached stage), and every policy's row carries its regret
against it.

The functions here take a :class:`~icenav.mission.ResolvedMission`, whose checks against the
data they trust (start, regions, lattice, record length); the stage cache
(:mod:`icenav.experiment.stages`) is the one owner of cached stages. The output folder's lock
is the caller's (``icenav.app`` takes it once per command).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from icenav._version import __version__
from icenav.config import ExperimentConfig
from icenav.errors import MissionError
from icenav.experiment.stages import PlanningStages, StageCache
from icenav.guidance.registry import build_controller
from icenav.mission.resolved import FORECAST_START, ResolvedMission
from icenav.ocean.cavity import Cavity
from icenav.ocean.regions import Region, start_problem
from icenav.outputs import (
    data_record,
    output_folder,
    outputs_in_progress,
    read_provenance,
    recorded_fingerprints,
    refuse_unfinished,
    sha256_of,
    write_provenance,
)
from icenav.planning import FlowStatistics, GuidanceMDP, PolicyStore
from icenav.planning.mdp import dwell_fractions
from icenav.planning.reach import (
    ForecastOperator,
    ReachForecast,
    flow_model_operator,
    forecast_from,
    forecast_reach,
    rank_candidates,
    release_candidates,
)
from icenav.report import (
    format_table,
    oracle_summary,
    read_results,
    read_trajectories,
    read_trajectory_parameters,
    summarise_all,
    with_regret,
    write_figures,
    write_policy_maps,
    write_results,
    write_table,
    write_trajectories,
)
from icenav.simulation.montecarlo import decision_count, simulate
from icenav.simulation.outcomes import Outcome
from icenav.simulation.sensing import sensor_for

log = logging.getLogger("icenav")


@dataclass
class ExperimentResult:
    """What ``run_experiment`` produced.

    Attributes:
        results: the content of ``results.json``.
        table_text: the results as a readable text table.
        out_dir: the output folder.
    """

    results: dict
    table_text: str
    out_dir: Path


def sources_record(resolved: ResolvedMission, run_id: str) -> dict:
    """The head of the JSON record of a command that plans and flies (``release``, ``fleet``,
    ``full-mission``): the icenav version, the run's id, the truth's data record and, when the
    plan is made on another flow, the planning model's."""
    return {"icenav_version": __version__, "run_id": run_id,
            "data": data_record(resolved.cavity),
            **({} if resolved.in_sample else {"planning_data": data_record(resolved.model)})}


def model_start(resolved: ResolvedMission) -> tuple[float, float, float]:
    """The release point in the planning model's local metres."""
    x, y, z = resolved.start
    mx, my = resolved.cavity.grid.local_to(resolved.model.grid, x, y)
    return float(mx), float(my), z


def _policy_operator(resolved: ResolvedMission, stages: PlanningStages) -> ForecastOperator:
    """The solved policy flown in the planning model's flow, backward
    (``planning.reach.flow_model_operator`` at ``experiment.forecast_refinement``)."""
    m = resolved.mission
    return flow_model_operator(
        stages.store, stages.flow_statistics.as_planned(stages.store.lattice, m.planner),
        resolved.model.geometry, resolved.model_regions,
        decision_period_s=m.planner.decision_period_s,
        sea_margin_m=m.planner.sea_margin_km * 1000.0,
        refinement=m.experiment.forecast_refinement,
        dwell=dwell_fractions(stages.store.lattice, m.planner, m.vehicle))


def policy_forecast(resolved: ResolvedMission, stages: PlanningStages,
                    tracked_states=()) -> ReachForecast:
    """The solved policy's outcome probabilities within the experiment's horizon in the
    planning model's flow (``_policy_operator``), from every state of its lattice."""
    m = resolved.mission
    return forecast_reach(_policy_operator(resolved, stages),
                          decision_count(m.experiment, m.planner),
                          tracked_states=tracked_states)


def state_forecast(resolved: ResolvedMission, stages: PlanningStages, state: int) -> dict:
    """``policy_forecast``'s record of one policy-lattice ``state``, by carrying its
    probability forward (``planning.reach.forecast_from``: only the states it reaches)."""
    m = resolved.mission
    return forecast_from(_policy_operator(resolved, stages), state,
                         decision_count(m.experiment, m.planner)).at(0)


def with_forecast_start(resolved: ResolvedMission, stages: PlanningStages) -> ResolvedMission:
    """``resolved`` with the start of ``start.automatic = "forecast"``: the release candidate
    (``planning.reach.release_candidates``) of best forecast that is navigable and outside the
    end regions in the truth, at its lattice node; unchanged when it has a start already."""
    if resolved.start is not None:
        return resolved
    store, model, cavity = stages.store, resolved.model, resolved.cavity
    outcomes = policy_forecast(resolved, stages)
    ranked = rank_candidates(outcomes, release_candidates(store.lattice, model.geometry))
    x, y, z = (a[ranked] for a in store.lattice.state_positions())
    tx, ty = model.grid.local_to(cavity.grid, x, y)
    usable = [k for k in range(ranked.size)
              if start_problem(cavity.geometry, resolved.regions, tx[k], ty[k], z[k]) is None]
    if not usable:
        raise MissionError([f"start.automatic = \"forecast\": no lattice state over open water "
                            f"of the planning model {model.source} is a usable start in the "
                            f"truth {cavity.source}: give start.position or widen "
                            "planner.sea_margin_km"])
    k = usable[0]
    xn, yn = (float(v) for v in cavity.grid.to_native(tx[k], ty[k]))
    text = (f"{FORECAST_START}: x = {xn:.6g}, y = {yn:.6g}, z = {z[k]:.1f} m (forecast "
            f"{100 * outcomes.reach_any[ranked[k]]:.1f} % within the horizon)")
    return replace(resolved, start=(float(tx[k]), float(ty[k]), float(z[k])), start_text=text)


def start_outlook(resolved: ResolvedMission, stages: PlanningStages) -> dict:
    """What the planning model expects from the lattice state nearest the start: whether an
    end region is reachable at all (``GuidanceMDP.reaches_end``, on the MDP rebuilt from the
    flow statistics), V* there, and the ``mdp`` policy's forecast (``state_forecast``: its
    probabilities of reaching, being lost and timing out within the experiment's horizon, with
    its arrival times, before any vehicle flies)."""
    store: PolicyStore = stages.store
    m = resolved.mission
    state, distance = store.nearest_state(*model_start(resolved))
    start = int(state[0])
    mdp = GuidanceMDP.build(store.lattice, resolved.model.geometry, stages.flow_statistics,
                            m.planner, m.vehicle)
    return {"start_state": start, "nearest_state_distance_m": float(distance[0]),
            "v_star_at_start": float(store.value[start]),
            "reaches_end_region": mdp.reaches_end(start),
            "mdp_forecast": state_forecast(resolved, stages, start)}


def forecast_text(outlook: dict) -> str:
    """The ``mdp`` policy's forecast (``start_outlook``) as a line under the results table."""
    forecast = outlook["mdp_forecast"]
    median = forecast.get("median_arrival_h")
    return (f"Planning model's forecast for MDP from the state nearest the start "
            f"({forecast['method']}): reached {100 * forecast['reached']:.1f} %, lost "
            f"{100 * forecast['lost']:.1f} %, timed out {100 * forecast['timed_out']:.1f} %"
            + ("" if median is None else f", median arrival {median:.0f} h") + ".")


def _planning_summary(stages: PlanningStages) -> str:
    report = stages.report
    if stages.policy_from_cache:
        return f"policy: loaded from cache {report['path']}"
    lat, mdp, sol = report["lattice"], report["mdp"], report["solver"]
    times = ", ".join(f"{k} {v:.1f} s" for k, v in report["stages_s"].items())
    cached = " (flow statistics from the cache)" if stages.statistics_from_cache else ""
    return (
        f"MDP: {json.dumps(lat, default=str)}\n"
        f"     {json.dumps(mdp, default=str)}\n"
        f"solver: {json.dumps(sol, default=str)}\n"
        f"stages: {times}{cached}\n"
        f"policy store: {report['path']}"
    )


def plan_stages(resolved: ResolvedMission, out: Path, progress: bool, cluster,
                run_id: str) -> PlanningStages:
    """Provenance (of run ``run_id``), the record scans and the planning stages (on the model),
    through the stage cache."""
    cavity, model, m = resolved.cavity, resolved.model, resolved.mission
    if resolved.lattice is None:
        raise ValueError("the mission was resolved without a lattice: resolve it for 'solve' "
                         "or 'run'")
    cache = StageCache(out / "cache")
    previous = recorded_fingerprints(out)
    write_provenance(out, cavity, resolved.mission_text, model, run_id)
    records = {"data": cavity, "planning_data": model}
    for key, record in records.items():
        changed = cache.changed_files(record, previous.get(key))
        if changed:
            shown = ", ".join(changed[:5]) + (f" and {len(changed) - 5} more" if
                                              len(changed) > 5 else "")
            log.warning("the data at %s changed since the last run in this folder (%d file%s "
                        "differ: %s): what depends on them is computed again", record.source,
                        len(changed), "s" if len(changed) > 1 else "", shown)
    cache.check_record(cavity, m.data.plausible)
    if not (resolved.in_sample or resolved.model_in_truth_record):  # else scanned with it
        for record in resolved.model_pool:
            cache.check_record(record, m.data.plausible)
    if resolved.estimate is not None:
        log.info(resolved.estimate.text())
    if not resolved.in_sample:
        log.info("planning on %s; the vehicles fly in %s", model.source, cavity.source)
    for r in resolved.model_regions:
        log.info("end region: %s", r.description)
    # the workers open the truth: a planning model of its own, or parts of the truth's record
    # (plan.split_windows), are sampled here
    whole_truth = resolved.in_sample and m.plan.split_windows == 1
    sampler = cluster.flow_statistics if cluster is not None and whole_truth else None
    return cache.plan(model, resolved.lattice, resolved.model_regions, m.planner, m.vehicle,
                      progress=progress, sampler=sampler,
                      pool=resolved.model_pool[1:], weights=m.plan.source_weights,
                      split=m.plan.split_windows, combine=m.plan.combine,
                      regime_days=m.plan.regime_days)


def solve_guidance(resolved: ResolvedMission, out_dir: str | Path, *, progress: bool = True,
                   cluster=None) -> str:
    """``icenav solve``: build and solve the MDP of a mission resolved for ``"solve"``, keep the
    policy store and draw its value and policy maps; returns a summary.

    ``cluster``: an ``icenav.parallel.Cluster`` to sample the flow statistics on (None:
    in-process; the same bits).
    """
    out = output_folder(out_dir)
    with outputs_in_progress(out, "solve") as outputs:
        stages = plan_stages(resolved, out, progress, cluster, outputs.run_id)
        maps = write_policy_maps(out, stages.store, resolved.model,
                                 regions=resolved.model_regions,
                                 caption=f"Planned on {resolved.model.source}")
        outputs.add(*maps.values())
    return _planning_summary(stages) + f"\nmaps: {', '.join(str(p) for p in maps.values())}"


def acoustic_sources(resolved: ResolvedMission, cavity: Cavity
                     ) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """The acoustic sources of the mission in local metres of the truth ``cavity`` and of the
    planning model: ``localisation.acoustic.sources`` (dataset coordinates), else
    ``automatic_sources`` along the truth's ice front; (None, None) when no policy flown
    senses acoustically."""
    m = resolved.mission
    if not m.senses_acoustically:
        return None, None
    acoustic = m.localisation.acoustic
    if acoustic.sources is not None:
        native = np.asarray(acoustic.sources, dtype=np.float64).reshape(-1, 2)
    else:
        local = cavity.geometry.along_ice_front(acoustic.automatic_sources)
        native = np.column_stack(cavity.grid.to_native(local[:, 0], local[:, 1]))
    return tuple(np.column_stack(c.grid.to_local(native[:, 0], native[:, 1]))
                 for c in (cavity, resolved.model))


def fly_policies(resolved: ResolvedMission, store: PolicyStore, statistics: FlowStatistics,
                 cavity: Cavity, regions: list[Region], start, progress: bool, cluster,
                 timings: dict, label: str = "", experiment: ExperimentConfig | None = None,
                 start_times=None) -> tuple[dict, dict]:
    """Every policy of the experiment flown in ``cavity`` (the truth, or the model for the
    in-sample comparison): (rollouts by policy, controller diagnostics by policy).
    ``statistics``: the planning flow statistics (the particle belief's flow model);
    ``start``: the release point (x, y, z) or one per vehicle, ``start_times`` the release
    times (``simulate``; default: drawn)."""
    m = resolved.mission
    experiment = experiment or m.experiment
    model = resolved.model
    truth_sources, model_sources = acoustic_sources(resolved, cavity)
    rollouts, diagnostics = {}, {}
    for name in experiment.policies:
        clock = time.perf_counter()
        log.info("rollouts: %s (%d vehicles, %g days)", name, experiment.rollouts,
                 experiment.horizon_days)
        arguments = {"start_xyz": start, "n": experiment.rollouts, "regions": regions,
                     "vehicle": m.vehicle, "planner": m.planner, "experiment": experiment,
                     "start_times": start_times, "progress": progress}
        if cluster is None:
            controller = build_controller(name, store, model.geometry, experiment, m.vehicle,
                                          m.localisation, statistics=statistics,
                                          decision_period_s=m.planner.decision_period_s,
                                          sources_xy=model_sources,
                                          truth_grid=None if cavity is model else cavity.grid)
            sensor = sensor_for(name, m.localisation, geometry=cavity.geometry,
                                sources_xy=truth_sources)
            rollouts[name] = simulate(cavity, controller, sensor=sensor, **arguments)
        else:
            rollouts[name] = cluster.simulate(
                name, store, cavity=cavity, localisation=m.localisation, statistics=statistics,
                sources_xy=truth_sources,
                model=None if cavity is model else model.geometry, model_sources_xy=model_sources,
                **arguments)
        timings[f"{label}rollouts_{name}"] = time.perf_counter() - clock
        reported = {key.removeprefix("controller_"): value
                    for key, value in rollouts[name].diagnostics.items()
                    if key.startswith("controller_")}
        if reported:
            diagnostics[name] = reported
    return rollouts, diagnostics


def _sources(parameters: dict) -> tuple[str, str]:
    """(planned on, flown in): the data sources of a run's plan (pooled records joined by
    " + ") and of its flight, from its recorded parameters."""
    flown = parameters["data"]["source"]
    planning = parameters.get("planning_data")
    if planning is None:
        return flown, flown
    pooled = planning.get("pooled")
    return (" + ".join(r["source"] for r in pooled) if pooled else planning["source"]), flown


def _table_title(parameters: dict) -> str | None:
    """The results table's title when the plan was made on another flow than the truth."""
    if parameters.get("planning_data") is None:
        return None
    planned, flown = _sources(parameters)
    return f"Planned on {planned}; flown in {flown} (out of sample):"


def _captions(parameters: dict) -> tuple[str, str]:
    """The figures' captions: (trajectory figures, value and policy maps)."""
    planned, flown = _sources(parameters)
    flight = (f"Planned on and flown in {flown}" if parameters.get("planning_data") is None
              else f"Planned on {planned}; flown in {flown} (out of sample)")
    return flight, f"Planned on {planned}"


def _titled(table: str, title: str | None) -> str:
    return table if title is None else f"{title}\n{table}"


def _in_sample_flight(resolved: ResolvedMission) -> str:
    """Where the in-sample comparison flies: the planning model, or the planning window of the
    truth's own record."""
    if not resolved.model_in_truth_record:
        return resolved.model.source
    start, end = resolved.mission.plan.windows[0]
    return f"{resolved.cavity.source}, released in days {start:g}..{end:g}"


def _in_sample_text(resolved: ResolvedMission) -> str:
    if not resolved.model_in_truth_record:
        return f"the same policies flown in the planning model {resolved.model.source}"
    start, end = resolved.mission.plan.windows[0]
    return (f"the same policies released inside the planning window (days {start:g}.."
            f"{end:g}) of {resolved.cavity.source}")


def _disagreements(resolved: ResolvedMission, rollouts: dict) -> dict:
    """Per policy, where the planning model and the truth disagree, from the true tracks:
    decisions taken in the truth's water at a place the model holds for rock (or beyond its
    navigable domain), out of all decisions; and vehicles grounded in the truth where the model
    has water."""
    counts = {}
    truth, model = resolved.cavity, resolved.model
    for name, batch in rollouts.items():
        recorded = np.isfinite(batch.track_x)
        last = recorded.shape[1] - 1 - np.argmax(recorded[:, ::-1], axis=1)
        decided = recorded & (np.arange(recorded.shape[1])[None, :] < last[:, None])
        x, y = truth.grid.local_to(model.grid, batch.track_x[decided], batch.track_y[decided])
        outside = ~model.geometry.navigable(x, y, batch.track_z[decided])
        grounded = batch.status == Outcome.GROUNDED
        gx, gy, gz = (v[grounded] for v in batch.final_positions())
        gx, gy = truth.grid.local_to(model.grid, gx, gy)
        counts[name] = {
            "decisions": int(decided.sum()),
            "decisions_outside_model_water": int(outside.sum()),
            "grounded": int(grounded.sum()),
            "grounded_in_model_water": int(model.geometry.navigable(gx, gy, gz).sum()),
        }
    return counts


def run_experiment(resolved: ResolvedMission, out_dir: str | Path, *, progress: bool = True,
                   cluster=None) -> ExperimentResult:
    """Run the paper's protocol for a mission resolved for ``"run"`` and write every output into
    ``out_dir`` (the stage cache in ``out_dir/cache``).

    Args:
        resolved: the mission checked against its data (``icenav.mission.resolved``); its
            cavity's flow is the truth the vehicles drift in.
        out_dir: output folder.
        progress: show progress bars.
        cluster: an ``icenav.parallel.Cluster``: flow statistics and rollouts run on its dask
            workers (None: in-process); the results are identical. Its workers open the
            truth: a planning model other than the truth is sampled in this process, and the
            in-sample comparison is flown here.

    Scans the record for NaN/Inf once per data fingerprint; warns (and records in
    ``results.json``) when the solved policy expects no arrival from the start
    (``start_outlook``).
    """
    if resolved.start is None and resolved.start_text != FORECAST_START:
        raise ValueError("the mission was resolved without a start: resolve it for 'run'")
    cavity, m = resolved.cavity, resolved.mission
    regions = list(resolved.regions)
    experiment = m.experiment
    out = output_folder(out_dir)
    with outputs_in_progress(out, "run") as outputs:
        timings: dict[str, float] = {}

        clock = time.perf_counter()
        stages = plan_stages(resolved, out, progress, cluster, outputs.run_id)
        resolved = with_forecast_start(resolved, stages)
        start = resolved.start
        log.info(resolved.start_text)
        store = stages.store
        timings["planning"] = time.perf_counter() - clock
        log.info(_planning_summary(stages))
        clock = time.perf_counter()
        outlook = start_outlook(resolved, stages)
        timings["forecast"] = time.perf_counter() - clock
        log.info(forecast_text(outlook))
        warning = None
        if not outlook["reaches_end_region"]:
            warning = (f"warning: no end region is reachable from the start: on this lattice no "
                       f"sequence of depth commands leads from the state nearest the start (V* = "
                       f"{outlook['v_star_at_start']:.4g}, the value of never arriving) to an end "
                       "region; every vehicle will time out or fail")
            log.warning(warning)

        rollouts, diagnostics = fly_policies(resolved, store, stages.flow_statistics,
                                             resolved.cavity, regions, start, progress, cluster,
                                             timings)
        in_sample = None
        if experiment.compare_in_sample and not resolved.in_sample:
            log.info("in-sample comparison: %s", _in_sample_text(resolved))
            if not resolved.model_in_truth_record:
                in_sample, _ = fly_policies(resolved, store, stages.flow_statistics,
                                            resolved.model, list(resolved.model_regions),
                                            model_start(resolved), progress, None, timings,
                                            "in_sample_")
            else:  # a window of the truth's own record: released inside the planning window
                inside = experiment.model_copy(update={"release_window_days": m.plan.windows[0]})
                in_sample, _ = fly_policies(resolved, store, stages.flow_statistics, cavity,
                                            regions, start, progress, None, timings,
                                            "in_sample_", inside)

        oracle = None
        if experiment.oracle:
            clock = time.perf_counter()
            arrivals, cached = StageCache(out / "cache").oracle(
                cavity, regions, start, _common_release_times(rollouts), m.planner, m.vehicle,
                experiment, progress=progress)
            oracle = oracle_summary(arrivals, cached)
            timings["oracle"] = time.perf_counter() - clock
            log.info("clairvoyant oracle%s: %d of %d vehicles can arrive, median %s h",
                     " (from the stage cache)" if cached else "",
                     sum(t is not None for t in oracle["arrival_time_h"]), oracle["n"],
                     "—" if oracle["median_time_h"] is None else
                     f"{oracle['median_time_h']:.0f}")

        clock = time.perf_counter()
        native_start = [float(v) for v in cavity.grid.to_native(start[0], start[1])]
        parameters = {
            "icenav_version": __version__,
            "run_id": outputs.run_id,
            "data": data_record(cavity),
            **({} if resolved.in_sample else {
                "planning_data": {**data_record(resolved.model),
                                  "window_days": m.plan.window_days,
                                  "split_windows": m.plan.split_windows,
                                  "combine": m.plan.combine,
                                  "regime_days": m.plan.regime_days,
                                  **({} if len(resolved.model_pool) == 1 else {"pooled": [
                                      {**data_record(record), "weight": weight}
                                      for record, weight in zip(resolved.model_pool,
                                                                m.plan.source_weights,
                                                                strict=True)]})},
                "model_truth_disagreements": _disagreements(resolved, rollouts)}),
            "start": {"local_m": list(start), "native": native_start + [start[2]],
                      "how": resolved.start_text},
            "end_regions": [r.describe() for r in regions],
            "experiment": experiment.model_dump(),
            "planner": m.planner.model_dump(),
            "vehicle": m.vehicle.model_dump(),
            "localisation": m.localisation.model_dump(),
            "policy_store": {"path": stages.report["path"], "from_cache": stages.policy_from_cache,
                             "input_hash": store.input_hash, "array_hash": store.array_hash,
                             "solver": store.solver},
            "stages_from_cache": {"flow_statistics": stages.statistics_from_cache,
                                  "policy": stages.policy_from_cache},
            "start_outlook": outlook,
            "controller_diagnostics": diagnostics,
        }
        summaries = with_regret(summarise_all(rollouts), rollouts, oracle)
        title = _table_title(parameters)
        sources = _sources(parameters)
        flight_caption, map_caption = _captions(parameters)
        forecast = [forecast_text(outlook)]
        table_text = _titled(format_table(summaries, oracle) + forecast[0], title)
        if in_sample is not None:
            in_sample_summaries = summarise_all(in_sample)
            in_sample_title = f"In sample: {_in_sample_text(resolved)}:"
            table_text += f"\n{in_sample_title}\n" + format_table(in_sample_summaries)
            outputs.add(*write_table(out, in_sample_summaries, stem="table_in_sample",
                                     title=in_sample_title,
                                     sources=(sources[0], _in_sample_flight(resolved))))
        if warning:
            table_text += f"\n\n{warning}"
        outputs.add(write_trajectories(out / "trajectories.nc", rollouts,
                                       parameters=parameters, grid=cavity.grid,
                                       regions=regions))
        outputs.add(*write_table(out, summaries, title=title, sources=sources, oracle=oracle,
                                 notes=forecast))
        outputs.add(*write_policy_maps(out, store, resolved.model,
                                       regions=resolved.model_regions,
                                       start_xy=model_start(resolved)[:2],
                                       caption=map_caption).values())
        outputs.add(*write_figures(out, rollouts, cavity, regions=regions,
                                   caption=flight_caption).values())
        timings["report"] = time.perf_counter() - clock
        timings["total"] = sum(timings.values())
        outputs.add(write_results(out / "results.json", rollouts, parameters=parameters,
                                  timings_s=timings, in_sample=in_sample, oracle=oracle))
        return ExperimentResult(results=read_results(out / "results.json"), table_text=table_text,
                                out_dir=out)


def _common_release_times(rollouts: dict) -> np.ndarray:
    """The vehicles' release times, which every policy shares (common random numbers)."""
    batches = list(rollouts.values())
    times = batches[0].start_time_s
    for batch in batches[1:]:
        if not np.array_equal(batch.start_time_s, times):
            raise ValueError(f"policies {batches[0].policy!r} and {batch.policy!r} released their "
                             "vehicles at different times: the oracle needs common releases")
    return times


#: The run parameters ``report`` uses (see ``read_trajectory_parameters``).
REPORT_PARAMETERS = {"data.source": "a string", "planning_data?.source": "a string",
                     "policy_store.path": "a string", "start.local_m": "3 numbers"}


def redraw_report(out_dir: str | Path, *, cavity: Cavity | None = None,
                  regions: Sequence[Region] = (), model: Cavity | None = None,
                  model_regions: Sequence[Region] | None = None) -> str:
    """``icenav report``: re-draw the table, the trajectory figures and, from the cached policy
    store, the value and policy maps of a finished run, without recomputing anything.

    ``cavity`` draws the cavity background (None: tracks and maps alone) and ``regions`` the
    end-region outlines; ``model`` and ``model_regions`` those of the value and policy maps
    when the plan was made on another flow (default: ``cavity`` and ``regions``). Returns the
    table, with a note when the maps could not be re-drawn.
    """
    out = Path(out_dir)
    refuse_unfinished(out, "report")
    path = out / "trajectories.nc"
    rollouts = read_trajectories(path)
    summaries = summarise_all(rollouts)
    parameters = read_trajectory_parameters(path, required=REPORT_PARAMETERS)
    oracle = None
    if (out / "results.json").exists():  # checked against the trajectories before any drawing
        oracle = read_results(out / "results.json", expected=summaries).get("oracle")
    summaries = with_regret(summaries, rollouts, oracle)
    notes = _changed_since_the_run(out, parameters)
    title = _table_title(parameters)
    flight_caption, map_caption = _captions(parameters)
    forecast = _recorded_forecast(parameters)
    with outputs_in_progress(out, "report") as outputs:
        outputs.add(*write_table(out, summaries, title=title, sources=_sources(parameters),
                                 oracle=oracle, notes=forecast))
        outputs.add(*write_figures(out, rollouts, cavity, regions=regions,
                                   caption=flight_caption).values())
        store_path = out / "cache" / Path(parameters["policy_store"]["path"]).name
        try:
            store = PolicyStore.load(store_path)
        except (OSError, ValueError, KeyError) as error:
            notes.append(f"value and policy maps not re-drawn: the policy store {store_path} "
                         f"cannot be read ({error})")
        else:
            outputs.add(*write_policy_maps(
                out, store, cavity if model is None else model,
                regions=regions if model_regions is None else model_regions,
                start_xy=tuple(parameters["start"]["local_m"][:2]),
                caption=map_caption).values())
    return "\n".join([_titled(format_table(summaries, oracle), title) + "".join(forecast),
                      *notes])


def _recorded_forecast(parameters: dict) -> list[str]:
    """The forecast line of a finished run's recorded ``start_outlook`` (none for a run that
    predates the forecast or whose record of it cannot be read)."""
    try:
        return [forecast_text(parameters["start_outlook"])]
    except (KeyError, TypeError, ValueError):
        return []


def _changed_since_the_run(out: Path, parameters: dict) -> list[str]:
    """Notes on the run's data outputs that differ from what the run recorded: another run's
    trajectories, or a file edited since (``provenance.json``'s run id and SHA-256s)."""
    provenance = read_provenance(out)
    notes = []
    run_id = provenance.get("run_id")
    if run_id is not None and parameters.get("run_id") not in (None, run_id):
        notes.append(f"warning: trajectories.nc comes from run {parameters.get('run_id')}, "
                     f"not from run {run_id} that provenance.json describes")
    recorded = provenance.get("outputs") if isinstance(provenance.get("outputs"), dict) else {}
    for name in ("trajectories.nc", "results.json"):
        if name in recorded and (out / name).is_file() and \
                sha256_of(out / name) != recorded[name]:
            notes.append(f"warning: {name} was changed after the run wrote it (its SHA-256 "
                         "differs from the one in provenance.json)")
    return notes
