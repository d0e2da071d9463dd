"""A fleet over several landing zones (``icenav fleet``): how to split N vehicles released
together over the mission's end regions, from each zone's forecast, and what the fleet
then reaches in the truth.

Each end region is a zone with a policy of its own: the MDP solved with that zone as its only
end region (the other zones are open water to it), through the stage cache. Its forecast
from the start (``planning.reach``) is p_z, the probability that one vehicle flying it
arrives within the horizon. With n_z vehicles on zone z and outcomes independent, the expected
number of distinct zones reached is Σ_z 1 − (1 − p_z)^{n_z}; ``assign_fleet`` maximises it by
giving each vehicle in turn to the zone of largest marginal gain p_z (1 − p_z)^{n_z}, which is
optimal for this separable concave objective. Two baselines stand beside it: every vehicle on
the zone of best forecast, and the vehicles dealt round the zones in turn; and a split tuned on
the flights themselves (below).

The flights test that model: ``fleet.releases`` fleets, each of ``fleet.vehicles`` vehicles
released at one random time (as ``experiment`` draws them) about the start, each vehicle at
its own position (``fleet.release_spread_m``), are flown in the truth under every zone's
policy (``experiment.release_policy``: the MDP, or a belief policy with the mission's
sensing); an assignment sends the first n_z vehicles of each fleet to zone z, so all assignments
are judged on the same flights. Vehicles released together ride the same currents, so their
outcomes are far from independent: the simulated number of zones can fall well short of the
expected one, and that gap is the price of releasing the fleet at one place and time. The
split "tuned on flights" is the one with the most zones on the even releases' flights, among
every split (``tuned_assignment``), and is judged on the odd releases, which it has not seen.

Outputs: ``fleet.json`` (forecasts, assignments, expected and simulated coverage per zone and
for the fleet, provenance), ``fleet.csv`` (one row per assignment and zone) and ``fleet.png``.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from dataclasses import dataclass, replace
from itertools import combinations
from math import comb
from pathlib import Path

import numpy as np

from icenav.atomic import write_text
from icenav.experiment.protocol import (
    fly_policies,
    model_start,
    plan_stages,
    sources_record,
    state_forecast,
    with_forecast_start,
)
from icenav.mission.resolved import ResolvedMission
from icenav.ocean.geometry import Geometry
from icenav.outputs import output_folder, outputs_in_progress
from icenav.planning import Lattice
from icenav.report.figures import write_fleet_figure
from icenav.report.table import POLICY_LABELS, jsonable, wilson_interval
from icenav.simulation.montecarlo import release_times
from icenav.simulation.outcomes import Outcome
from icenav.streams import VehicleStreams

log = logging.getLogger("icenav")

#: Draws of a vehicle's release position before it falls back on the start itself.
POSITION_TRIES = 20

#: Most splits of a fleet over the zones that ``tuned_assignment`` tries.
MAX_SPLITS = 20_000

CSV_COLUMNS = ("assignment", "zone", "vehicles", "forecast", "expected_covered",
               "simulated_covered", "simulated_ci95_low", "simulated_ci95_high")


@dataclass
class FleetPlan:
    """What ``plan_fleet`` produced.

    Attributes:
        results: the content of ``fleet.json``.
        text: a readable table.
        out_dir: the output folder.
    """

    results: dict
    text: str
    out_dir: Path


def assign_fleet(probabilities, vehicles: int) -> np.ndarray:
    """Vehicles per zone (n_z, summing to ``vehicles``) maximising the expected number of
    distinct zones reached, Σ_z 1 − (1 − p_z)^{n_z}, for independent vehicles that each reach
    zone z with probability p_z: each vehicle in turn goes to the zone of largest marginal gain
    p_z (1 − p_z)^{n_z} (ties: the first zone)."""
    p = np.asarray(probabilities, dtype=np.float64)
    if p.ndim != 1 or p.size == 0 or np.any((p < 0) | (p > 1)):
        raise ValueError(f"probabilities must be one per zone in [0, 1], got {p.tolist()}")
    counts = np.zeros(p.size, dtype=np.int64)
    for _ in range(int(vehicles)):
        counts[int(np.argmax(p * (1.0 - p) ** counts))] += 1
    return counts


def expected_zones(probabilities, counts) -> np.ndarray:
    """(n_zones,) probability that zone z is reached by at least one of its n_z independent
    vehicles, 1 − (1 − p_z)^{n_z}; the fleet's expected number of zones is its sum."""
    p = np.asarray(probabilities, dtype=np.float64)
    return 1.0 - (1.0 - p) ** np.asarray(counts)


def baseline_assignments(probabilities, vehicles: int) -> dict[str, np.ndarray]:
    """The fleet split ``assign_fleet``'s way ("forecast"), all on the zone of best forecast
    ("best zone"), and dealt round the zones in order of forecast ("round robin")."""
    p = np.asarray(probabilities, dtype=np.float64)
    best = np.zeros(p.size, dtype=np.int64)
    best[int(np.argmax(p))] = vehicles
    order = np.argsort(-p, kind="stable")
    dealt = np.bincount(order[np.arange(vehicles) % p.size], minlength=p.size)
    return {"forecast": assign_fleet(p, vehicles), "best zone": best, "round robin": dealt}


def coverage(reached: list[np.ndarray], counts) -> np.ndarray:
    """(releases, zones) whether each released fleet reaches each zone when the first n_z of
    its vehicles fly zone z's policy (``reached[z]``: (releases, vehicles) arrivals under it)."""
    return np.column_stack([r[:, :n].any(axis=1) for r, n in zip(reached, counts, strict=True)])


def tuned_assignment(reached: list[np.ndarray], vehicles: int) -> np.ndarray | None:
    """The split with the most distinct zones on the flights of the even releases, among every
    split of ``vehicles`` over the zones (None where there are more than ``MAX_SPLITS`` or
    fewer than two releases): it allows for vehicles that ride the same currents, which the
    forecast's independence does not; ``plan_fleet`` judges it on the odd releases."""
    zones = len(reached)
    if reached[0].shape[0] < 2 or comb(vehicles + zones - 1, zones - 1) > MAX_SPLITS:
        return None
    best, best_score = None, -1.0
    for bars in combinations(range(vehicles + zones - 1), zones - 1):
        edges = np.array([-1, *bars, vehicles + zones - 1])
        counts = np.diff(edges) - 1
        score = coverage([r[::2] for r in reached], counts).sum(axis=1).mean()
        if score > best_score:
            best, best_score = counts, score
    return best


def spread_starts(start, count: int, spread_m: float, geometry: Geometry, regions,
                  rng: np.random.Generator) -> np.ndarray:
    """(count, 3) release positions: the start moved horizontally by a Gaussian of standard
    deviation ``spread_m`` in x and y, redrawn (up to ``POSITION_TRIES`` times, then the start
    itself) where it would leave navigable water or fall in an end region."""
    start = np.asarray(start, dtype=np.float64)
    points = np.tile(start, (count, 1))
    pending = np.arange(count) if spread_m > 0 else np.array([], dtype=np.int64)
    for _ in range(POSITION_TRIES):
        if pending.size == 0:
            break
        trial = start[:2] + rng.normal(0.0, spread_m, size=(pending.size, 2))
        z = np.full(pending.size, start[2])
        ok = geometry.navigable(trial[:, 0], trial[:, 1], z)
        for r in regions:
            ok &= ~r.contains(geometry, trial[:, 0], trial[:, 1], z)
        points[pending[ok], :2] = trial[ok]
        pending = pending[~ok]
    return points


def _zone_mission(resolved: ResolvedMission, zone: int) -> ResolvedMission:
    """``resolved`` with end region ``zone`` alone (its own lattice)."""
    m, model = resolved.mission, resolved.model
    region = resolved.model_regions[zone]
    lattice = Lattice.for_planner(model.geometry, [region], m.planner, m.vehicle)
    return replace(resolved, lattice=lattice, regions=(resolved.regions[zone],),
                   model_regions=(region,))


def plan_fleet(resolved: ResolvedMission, out_dir: str | Path, *,
               progress: bool = True) -> FleetPlan:
    """``icenav fleet`` for a mission resolved for ``"run"`` (module docstring)."""
    m = resolved.mission
    fleet, experiment = m.fleet, m.experiment
    names = [r.name for r in resolved.regions]
    out = output_folder(out_dir)
    with outputs_in_progress(out, "fleet") as outputs:
        if resolved.start is None:  # start.automatic = "forecast", on all the zones
            resolved = with_forecast_start(
                resolved, plan_stages(resolved, out, progress, None, outputs.run_id))
        n_fleets, n_vehicles = fleet.releases, fleet.vehicles
        rng = np.random.default_rng([experiment.seed, 0xF1EE7])
        starts = spread_starts(resolved.start, n_fleets * n_vehicles, fleet.release_spread_m,
                               resolved.cavity.geometry, resolved.regions, rng)
        times = np.repeat(release_times(
            resolved.cavity.flow, experiment,
            VehicleStreams.from_seed(experiment.seed, np.arange(n_fleets))), n_vehicles)
        policy = experiment.release_policy
        flight = experiment.model_copy(update={"policies": (policy,),
                                               "rollouts": n_fleets * n_vehicles})
        forecasts, reached, timings, stores = [], [], {}, {}
        for zone, name in enumerate(names):
            single = _zone_mission(resolved, zone)
            stages = plan_stages(single, out, progress, None, outputs.run_id)
            state = int(stages.store.nearest_state(*model_start(single))[0][0])
            forecasts.append(state_forecast(single, stages, state))
            log.info("fleet: zone %s, forecast %.1f %% from the start; flying %d x %d "
                     "vehicles", name, 100 * forecasts[-1]["reached"], n_fleets, n_vehicles)
            rollouts, _ = fly_policies(single, stages.store, stages.flow_statistics,
                                       resolved.cavity, [resolved.regions[zone]], starts,
                                       progress, None, timings, f"{name}_", flight, times)
            reached.append((rollouts[policy].status == Outcome.REACHED).reshape(
                n_fleets, n_vehicles))
            stores[name] = stages.report["path"]
        p = np.array([f["reached"] for f in forecasts])
        splits = baseline_assignments(p, n_vehicles)
        tuned = tuned_assignment(reached, n_vehicles)
        if tuned is not None:
            splits["tuned on flights"] = tuned
        assignments = {}
        for label, counts in splits.items():
            # judged on the odd releases only where the even ones chose it
            rows = slice(1, None, 2) if label == "tuned on flights" else slice(None)
            covered = coverage(reached, counts)[rows]
            distinct = covered.sum(axis=1)
            n = distinct.size
            half = 1.96 * distinct.std(ddof=1) / np.sqrt(n) if n > 1 else np.nan
            assignments[label] = {
                "vehicles": dict(zip(names, counts.tolist(), strict=True)),
                "expected_zones": float(expected_zones(p, counts).sum()),
                "simulated_zones": float(distinct.mean()),
                "simulated_zones_ci95": [float(distinct.mean() - half),
                                         float(distinct.mean() + half)],
                "simulated_releases": "odd (held out)" if rows.start == 1 else "all",
                "zones": {name: {"expected_covered": float(expected_zones(p[z], counts[z])),
                                 "simulated_covered": float(covered[:, z].mean()),
                                 "simulated_ci95": list(wilson_interval(
                                     int(covered[:, z].sum()), n))}
                          for z, name in enumerate(names)},
            }
        results = jsonable({
            **sources_record(resolved, outputs.run_id),
            "start": {"local_m": list(resolved.start), "how": resolved.start_text},
            "fleet": fleet.model_dump(),
            "horizon_days": experiment.horizon_days,
            "flown_policy": policy,
            "zones": {name: {"forecast": forecasts[z], "policy_store": stores[name],
                             "flown_reached_fraction": float(reached[z].mean())}
                      for z, name in enumerate(names)},
            "assignments": assignments,
            "timings_s": timings,
        })
        outputs.add(write_text(out / "fleet.csv", _fleet_csv(results)))
        outputs.add(write_fleet_figure(out / "fleet.png", results["assignments"],
                                       caption=f"Planned on {resolved.model.source}; flown in "
                                               f"{resolved.cavity.source}"))
        outputs.add(write_text(out / "fleet.json", json.dumps(results, indent=2) + "\n"))
    return FleetPlan(results=results, text=fleet_text(results), out_dir=out)


def _fleet_csv(results: dict) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for label, a in results["assignments"].items():
        for name, zone in a["zones"].items():
            writer.writerow([label, name, a["vehicles"][name],
                             f"{results['zones'][name]['forecast']['reached']:.6f}",
                             f"{zone['expected_covered']:.6f}",
                             f"{zone['simulated_covered']:.6f}",
                             *(f"{v:.6f}" for v in zone["simulated_ci95"])])
        writer.writerow([label, "fleet (zones reached)", sum(a["vehicles"].values()), "",
                         f"{a['expected_zones']:.6f}", f"{a['simulated_zones']:.6f}",
                         *(f"{v:.6f}" for v in a["simulated_zones_ci95"])])
    return buffer.getvalue()


def fleet_text(results: dict) -> str:
    """The zones' forecasts and each assignment's expected and simulated zones, as text."""
    fleet = results["fleet"]
    lines = [f"A fleet of {fleet['vehicles']} vehicles released together "
             f"({fleet['releases']} releases simulated, spread {fleet['release_spread_m']:g} m, "
             f"flying {POLICY_LABELS[results['flown_policy']]}):",
             "  zone forecasts (one vehicle; "
             f"{next(iter(results['zones'].values()))['forecast']['method']}) / flown: "
             + ", ".join(
                 f"{name} {100 * z['forecast']['reached']:.1f} % / "
                 f"{100 * z['flown_reached_fraction']:.1f} %"
                 for name, z in results["zones"].items())]
    for label, a in results["assignments"].items():
        low, high = a["simulated_zones_ci95"]
        split = ", ".join(f"{name} {n}" for name, n in a["vehicles"].items())
        lines.append(f"  {label:<11} ({split}): expected {a['expected_zones']:.2f} zones, "
                     f"simulated {a['simulated_zones']:.2f} ({low:.2f}–{high:.2f})")
    return "\n".join(lines)
