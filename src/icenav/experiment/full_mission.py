"""The whole IceNode mission (``icenav full-mission``): ingress to the end regions, landed for a
dwell, egress from where each vehicle landed to recovery, surfaced.

Each policy of ``experiment.policies`` flies both legs: the ingress as ``icenav run`` flies it
(the mission's policy store, start and end regions), the egress from each landed vehicle's
own position, ``full_mission.dwell_days`` after its arrival (the flow moves on in the record
meanwhile; a record that does not reach that far must be cyclic), under the same kind of
policy solved for the recovery region (``full_mission.recovery``, by default the open water in
front of the ice: a vehicle surfaces there) with its own policy store, and with
``full_mission.egress_horizon_days``. The vehicles keep their ids, so each leg's draws are its
own and reproducible. Energy: each leg's (hotel load and ascent, ``Rollouts.energy_j``) and the
dwell's (``landed_power_w`` over ``dwell_days``); a vehicle whose ingress, or ingress and dwell,
or whole mission needs more than ``battery_kj`` runs out in that leg and fails there.

Outputs: ``full_mission.json`` (per policy and leg: outcomes with 95 % intervals, times,
energy; provenance), ``full_mission.csv``, and the trajectories of each leg
(``trajectories_ingress.png``, ``trajectories_egress.png``).
"""

from __future__ import annotations

import csv
import io
import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from icenav.atomic import write_text
from icenav.errors import MissionError
from icenav.experiment.protocol import (
    fly_policies,
    plan_stages,
    sources_record,
    with_forecast_start,
)
from icenav.mission.resolved import ResolvedMission
from icenav.ocean.regions import build_region, open_water
from icenav.outputs import output_folder, outputs_in_progress
from icenav.planning import Lattice
from icenav.report.figures import write_leg_trajectories
from icenav.report.table import POLICY_LABELS, jsonable, wilson_interval
from icenav.simulation.outcomes import Outcome

log = logging.getLogger("icenav")

SECONDS_PER_DAY = 86400.0

CSV_COLUMNS = ("policy", "n", "ingress_reached", "ran_out_ingress_or_dwell",
               "egress_surfaced_of_landed", "mission_completed", "mission_ci95_low",
               "mission_ci95_high", "ingress_median_h", "egress_median_h", "energy_ingress_kj",
               "energy_dwell_kj", "energy_egress_kj")


@dataclass
class FullMissionResult:
    """What ``fly_full_mission`` produced.

    Attributes:
        results: the content of ``full_mission.json``.
        text: a readable table.
        out_dir: the output folder.
    """

    results: dict
    text: str
    out_dir: Path


def _egress_mission(resolved: ResolvedMission) -> ResolvedMission:
    """``resolved`` with the recovery region as its one end region (truth and model), its
    lattice on the model."""
    m, model = resolved.mission, resolved.model
    spec = m.full_mission.recovery
    try:
        regions = [open_water(c.geometry, m.planner.end_reward) if spec is None
                   else build_region(c.geometry, spec, m.planner)
                   for c in (resolved.cavity, model)]
        lattice = Lattice.for_planner(model.geometry, [regions[1]], m.planner, m.vehicle)
    except ValueError as error:
        raise MissionError([f"full_mission.recovery: {error}"]) from None
    return replace(resolved, lattice=lattice, regions=(regions[0],),
                   model_regions=(regions[1],), start=None)


def _median_h(seconds: np.ndarray) -> float | None:
    finite = seconds[np.isfinite(seconds)]
    return float(np.median(finite) / 3600.0) if finite.size else None


def _fraction(count: int, n: int) -> dict:
    return {"fraction": count / n if n else None,
            "ci95": list(wilson_interval(count, n)) if n else None}


def fly_full_mission(resolved: ResolvedMission, out_dir: str | Path, *,
                     progress: bool = True) -> FullMissionResult:
    """``icenav full-mission`` for a mission resolved for ``"run"`` (module docstring)."""
    m = resolved.mission
    legs, experiment = m.full_mission, m.experiment
    dwell_s = legs.dwell_days * SECONDS_PER_DAY
    flow = resolved.cavity.flow
    if not flow.cyclic and flow.times.size > 1:
        latest = experiment.horizon_days + legs.dwell_days + legs.egress_horizon_days
        raise MissionError([f"full_mission: ingress, dwell and egress take up to {latest:g} "
                            f"days from a release anywhere in the record of "
                            f"{resolved.cavity.source}, which does not loop: loop it with "
                            "data.cyclic = true (--cyclic)"])
    egress_mission = _egress_mission(resolved)
    budget_j = np.inf if legs.battery_kj is None else legs.battery_kj * 1000.0
    dwell_j = legs.landed_power_w * dwell_s
    out = output_folder(out_dir)
    with outputs_in_progress(out, "full-mission") as outputs:
        timings: dict[str, float] = {}
        ingress_stages = plan_stages(resolved, out, progress, None, outputs.run_id)
        resolved = with_forecast_start(resolved, ingress_stages)
        egress_stages = plan_stages(egress_mission, out, progress, None, outputs.run_id)
        ingress, _ = fly_policies(resolved, ingress_stages.store, ingress_stages.flow_statistics,
                                  resolved.cavity, list(resolved.regions), resolved.start,
                                  progress, None, timings, "ingress_")
        egress, table = {}, {}
        for name, batch in ingress.items():
            n = batch.n
            landed = (batch.status == Outcome.REACHED) & (batch.energy_j <= budget_j)
            awake = landed & (batch.energy_j + dwell_j <= budget_j)
            rows = np.flatnonzero(awake)
            surfaced = np.zeros(n, dtype=bool)
            egress_energy = np.full(n, np.nan)
            egress_time = np.full(n, np.nan)
            if rows.size:
                x, y, z = batch.take(rows).final_positions()
                starts = np.column_stack([x, y, z])
                times = batch.start_time_s[rows] + batch.arrival_time_s[rows] + dwell_s
                flight = experiment.model_copy(update={
                    "policies": (name,), "rollouts": int(rows.size),
                    "horizon_days": legs.egress_horizon_days})
                flown, _ = fly_policies(egress_mission, egress_stages.store,
                                        egress_stages.flow_statistics, resolved.cavity,
                                        list(egress_mission.regions), starts, progress, None,
                                        timings, "egress_", flight, times)
                egress[name] = flown[name]
                total = batch.energy_j[rows] + dwell_j + flown[name].energy_j
                surfaced[rows] = (flown[name].status == Outcome.REACHED) & (total <= budget_j)
                egress_energy[rows] = flown[name].energy_j
                egress_time[rows] = flown[name].arrival_time_s
            table[name] = {
                "n": n,
                "ingress_reached": _fraction(int((batch.status == Outcome.REACHED).sum()), n),
                "ran_out_ingress_or_dwell": _fraction(int(
                    ((batch.status == Outcome.REACHED) & ~awake).sum()), n),
                "egress_surfaced_of_landed": _fraction(int(surfaced.sum()), int(rows.size)),
                "mission_completed": _fraction(int(surfaced.sum()), n),
                "ingress_median_h": _median_h(batch.arrival_time_s),
                "egress_median_h": _median_h(egress_time[surfaced]),
                "energy_kj": {"ingress": float(np.mean(batch.energy_j) / 1000.0),
                              "dwell": dwell_j / 1000.0,
                              "egress": (float(np.nanmean(egress_energy) / 1000.0)
                                         if rows.size else None)},
            }
        results = jsonable({
            **sources_record(resolved, outputs.run_id),
            "start": {"local_m": list(resolved.start), "how": resolved.start_text},
            "end_regions": [r.describe() for r in resolved.regions],
            "recovery": egress_mission.regions[0].describe(),
            "full_mission": legs.model_dump(),
            "policy_stores": {"ingress": ingress_stages.report["path"],
                              "egress": egress_stages.report["path"]},
            "policies": table,
            "timings_s": timings,
        })
        caption = f"Planned on {resolved.model.source}; flown in {resolved.cavity.source}"
        outputs.add(write_leg_trajectories(out / "trajectories_ingress.png", ingress,
                                           resolved.cavity, regions=resolved.regions,
                                           caption=f"Ingress. {caption}"))
        if egress:
            outputs.add(write_leg_trajectories(
                out / "trajectories_egress.png", egress, resolved.cavity,
                regions=egress_mission.regions,
                caption=f"Egress after {legs.dwell_days:g} days landed. {caption}"))
        outputs.add(write_text(out / "full_mission.csv", _mission_csv(table)))
        outputs.add(write_text(out / "full_mission.json", json.dumps(results, indent=2) + "\n"))
    return FullMissionResult(results=results, text=full_mission_text(results), out_dir=out)


def _cell(value: dict) -> str:
    return "" if value["fraction"] is None else f"{value['fraction']:.6f}"


def _mission_csv(table: dict) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for name, row in table.items():
        ci = row["mission_completed"]["ci95"]
        energy = row["energy_kj"]
        writer.writerow([name, row["n"], _cell(row["ingress_reached"]),
                         _cell(row["ran_out_ingress_or_dwell"]),
                         _cell(row["egress_surfaced_of_landed"]),
                         _cell(row["mission_completed"]), f"{ci[0]:.6f}", f"{ci[1]:.6f}",
                         *("" if v is None else f"{v:.1f}" for v in (
                             row["ingress_median_h"], row["egress_median_h"],
                             energy["ingress"], energy["dwell"], energy["egress"]))])
    return buffer.getvalue()


def full_mission_text(results: dict) -> str:
    """Per policy: ingress reached, egress surfaced (of the landed), the whole mission with
    its 95 % interval, and the energy of each leg, as a text table."""
    legs = results["full_mission"]
    budget = "no battery limit" if legs["battery_kj"] is None else \
        f"battery {legs['battery_kj']:g} kJ"
    header = ("Policy", "Ingress", "Ran out", "Egress (of landed)", "Whole mission",
              "95% CI", "Energy in/dwell/out [kJ]")
    lines = []
    for name, row in results["policies"].items():
        def percent(value: dict) -> str:
            return "—" if value["fraction"] is None else f"{100 * value['fraction']:.1f}%"
        ci = row["mission_completed"]["ci95"]
        energy = row["energy_kj"]
        lines.append((POLICY_LABELS.get(name, name), percent(row["ingress_reached"]),
                      percent(row["ran_out_ingress_or_dwell"]),
                      percent(row["egress_surfaced_of_landed"]),
                      percent(row["mission_completed"]),
                      f"{100 * ci[0]:.1f}–{100 * ci[1]:.1f}%",
                      "/".join("—" if v is None else f"{v:.0f}" for v in (
                          energy["ingress"], energy["dwell"], energy["egress"]))))
    widths = [max(len(r[c]) for r in (header, *lines)) for c in range(len(header))]

    def line(cells):
        return "  ".join([cells[0].ljust(widths[0]),
                          *(c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True))])

    return "\n".join([f"Full mission: ingress, {legs['dwell_days']:g} days landed, egress to "
                      f"{results['recovery']['name']} ({budget}):", line(header),
                      "-" * len(line(header)), *(line(r) for r in lines)])
