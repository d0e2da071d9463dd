"""A mission checked against its data, once: the sources open, the lattice strides fit the
domain, every end region holds navigable water within the depth rating and lattice nodes, the
start lies in navigable water outside the end regions (or is found automatically), and a
non-periodic record covers the horizon and the release window. With a planning model other
than the truth (``[plan]``: another source, pooled records or a time window) the pairing is
checked too: the same kind of coordinates, an overlap, the end regions' water in both, pooled
records on one grid, planning and release windows apart. Every problem is reported at once,
each naming its key path. Settings that would make giving a vehicle up the MDP's optimum are
warned of, naming their keys (``planning.mdp.incentive_problems``).

The :class:`ResolvedMission` it returns carries what these checks established (the truth and
the planning model, the end regions in each one's local metres, the lattice, the start), and
the experiment trusts it rather than establishing any of it again. Its mission has the lattice
stride planning uses: a ``"grid"`` stride is fitted to the planning model's grid here
(``planning.lattice.fit_planner``), so a run's ``mission.toml`` holds the stride it used.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np

from icenav.config import Mission
from icenav.errors import CavityDataError, MissionError
from icenav.mission.preflight import Estimate, estimate, preflight_problems
from icenav.mission.render import render_mission
from icenav.ocean.cavity import Cavity
from icenav.ocean.inflow import choose_start
from icenav.ocean.regions import Region, build_region, region_water, start_problem
from icenav.ocean.sources import open_source
from icenav.planning.lattice import Lattice, fit_planner
from icenav.planning.mdp import incentive_problems

Purpose = Literal["data", "regions", "solve", "run"]


@dataclass(frozen=True)
class ResolvedMission:
    """A mission checked against its data (see the module docstring).

    Attributes:
        mission: the mission (for purposes ``"solve"`` and ``"run"`` with its stride fitted
            to the planning model's grid where it was ``"grid"``).
        cavity: the truth the vehicles fly in (``[data]``).
        regions: the end regions in the truth's local metres (empty for purpose ``"data"``).
        lattice: the planning lattice, on the model (purposes ``"solve"`` and ``"run"``).
        start: the release point (x, y, z) in the truth's local metres, z negative down
            (purpose ``"run"``; None until the plan is made with ``start.automatic =
            "forecast"``, ``icenav.experiment.with_forecast_start``), else None.
        start_text: how the start was chosen, for the record.
        cavity_given: the cavity was handed to ``resolve`` rather than opened from
            ``mission.data`` (which then need not describe it).
        model: the planning model (``[plan]``: another source, or a time window of the
            truth); the truth itself when the mission plans on what it flies in.
        model_regions: the end regions in the model's local metres (the lattice's).
        model_pool: every planning record (``plan.path`` lists several, or
            ``plan.window_days`` several windows), the model first: their samples pooled,
            weighted by ``mission.plan.source_weights``, or one plan each with ``plan.combine
            = "worst"`` or ``"switching"`` (each split into ``plan.split_windows`` parts when
            planned).
        estimate: the pre-flight estimate of sizes, memory and time (purposes ``"solve"`` and
            ``"run"``; ``mission.preflight``).
    """

    mission: Mission
    cavity: Cavity
    regions: tuple[Region, ...] = ()
    lattice: Lattice | None = None
    start: tuple[float, float, float] | None = None
    start_text: str = ""
    cavity_given: bool = False
    model: Cavity | None = None
    model_regions: tuple[Region, ...] | None = None
    model_pool: tuple[Cavity, ...] | None = None
    estimate: Estimate | None = None

    def __post_init__(self):
        if self.model is None:
            object.__setattr__(self, "model", self.cavity)
        if self.model_regions is None:
            object.__setattr__(self, "model_regions", self.regions)
        if self.model_pool is None:
            object.__setattr__(self, "model_pool", (self.model,))

    @property
    def in_sample(self) -> bool:
        """Whether the vehicles fly in the very flow the plan was made on."""
        return self.model is self.cavity

    @property
    def model_in_truth_record(self) -> bool:
        """Whether the planning model is a time window of the very record the vehicles fly in
        (a time split by release windows): it is scanned with the truth, and
        ``experiment.compare_in_sample`` releases vehicles inside its window (the first, with
        several pooled) rather than flying them in the model itself (another source, or a
        window when the truth is one too)."""
        return model_in_truth_record(self.mission)

    @property
    def mission_text(self) -> str:
        """The mission as a commented file (``mission.toml`` of a run); a note at its top says
        when the cavity was not opened from its ``[data]`` section."""
        text = render_mission(self.mission)
        if not self.cavity_given:
            return text
        return (f"# Note: this run's cavity ({self.cavity.source}) was given to icenav.resolve\n"
                "# directly, not opened from [data] below: rerunning this file flies in [data].\n"
                "\n" + text)


def model_in_truth_record(mission: Mission) -> bool:
    """See ``ResolvedMission.model_in_truth_record``."""
    plan = mission.plan
    return not plan.separate and mission.data.window_days is None and \
        plan.window_days is not None


def _native_text(cavity: Cavity) -> str:
    g = cavity.grid
    x0, x1, y0, y1 = np.round(g.native_extent(), 6)
    unit = "°" if g.geographic else " m"
    return f"x {x0:.6g}..{x1:.6g}{unit}, y {y0:.6g}..{y1:.6g}{unit}"


def _stride_problems(mission: Mission, cavity: Cavity) -> list[str]:
    problems: list[str] = []
    g, geo = cavity.grid, cavity.geometry
    planner, vehicle = mission.planner, mission.vehicle
    extent_x, extent_y = float(g.xc[-1] - g.xc[0]), float(g.yc[-1] - g.yc[0])
    if planner.stride_xy_m > min(extent_x, extent_y):
        problems.append(
            f"planner.stride_xy_m = {planner.stride_xy_m:g}: larger than the domain "
            f"({extent_x / 1e3:.4g} km x {extent_y / 1e3:.4g} km between the outer cell "
            f"centres); allowed: at most {min(extent_x, extent_y):.6g} m")
    z_top = float(geo.ceiling[geo.wet].max())
    z_bottom = max(float(geo.floor[geo.wet].min()), -vehicle.depth_rating_m)
    if planner.stride_z_m > z_top - z_bottom:
        problems.append(
            f"planner.stride_z_m = {planner.stride_z_m:g}: larger than the usable depth range "
            f"({z_top:.1f} .. {z_bottom:.1f} m, within the depth rating); allowed: at most "
            f"{z_top - z_bottom:.6g} m")
    return problems


def _region_problems(mission: Mission, cavity: Cavity, label: str = ""
                     ) -> tuple[list[str], list[Region]]:
    """Problems of the end regions in ``cavity`` (``label`` names it when it is not the only
    one), and the regions built there."""
    problems: list[str] = []
    geo = cavity.geometry
    vehicle = mission.vehicle
    z_top = float(geo.ceiling[geo.wet].max())
    if max(float(geo.floor[geo.wet].min()), -vehicle.depth_rating_m) > z_top:
        problems.append(f"vehicle.depth_rating_m = {vehicle.depth_rating_m:g}: no navigable "
                        f"water above it{label} (the highest ceiling is at {z_top:.1f} m)")
    regions: list[Region] = []
    for k, spec in enumerate(mission.end_regions):
        where = f"end_regions[{k}] ({spec.name!r}){label}"
        try:
            region = build_region(geo, spec, mission.planner)
        except ValueError as error:
            problems.append(f"{where}: {error}")
            continue
        water = region_water(geo, region)
        if water is None:
            problems.append(f"{where}: holds no navigable water ({region.description}; the "
                            f"domain spans {_native_text(cavity)}, water columns reach "
                            f"z = {float(geo.floor[geo.wet].min()):.1f} m)")
            continue
        if water[0] < -vehicle.depth_rating_m:
            problems.append(
                f"{where}: unreachable by the depth rating: its water lies at z = "
                f"{water[0]:.1f} .. {water[1]:.1f} m, all deeper than vehicle.depth_rating_m = "
                f"{vehicle.depth_rating_m:g} m")
            continue
        regions.append(region)
    return problems, regions


#: How the start is chosen with ``start.automatic = "forecast"`` (after planning).
FORECAST_START = ("automatic start at the best forecast of the MDP policy among the "
                  "lattice states over open water")


def _start(mission: Mission, cavity: Cavity, regions: list[Region], model: Cavity,
           model_regions: list[Region]) -> tuple[tuple[float, float, float] | None, str,
                                                  list[str]]:
    """(start in the truth's local m, how it was chosen, problems). The automatic start is
    found on the model (what a mission planner has) and must be usable in the truth."""
    position = mission.start.position
    if position is None and mission.start.automatic == "forecast":
        return None, FORECAST_START, []
    if position is None:
        try:
            start, text = choose_start(model, model_regions, mission.planner.sample_fraction)
        except MissionError as error:
            return None, "", error.problems
        if model is cavity:
            return start, text, []
        x, y = (float(v) for v in model.grid.local_to(cavity.grid, start[0], start[1]))
        problem = start_problem(cavity.geometry, regions, x, y, start[2])
        if problem is None:
            return (x, y, start[2]), text + " (on the planning model)", []
        return None, "", [f"start.position: the automatic start on the planning model ({text}) "
                          f"is not usable in the truth {cavity.source}: {problem}; give "
                          "start.position"]
    x, y = (float(v) for v in cavity.grid.to_local(position[0], position[1]))
    problem = start_problem(cavity.geometry, regions, x, y, position[2])
    if problem is None:
        return (x, y, float(position[2])), f"given start {list(position)}", []
    if problem.startswith("not in navigable water"):
        problem += f" (the domain spans {_native_text(cavity)})"
    return None, "", [f"start.position = {list(position)}: {problem}"]


def _open(data, key: str, source: str) -> Cavity:
    try:
        return open_source(data)
    except MissionError as error:
        problems = [p.replace("data.", f"{key}.", 1) if p.startswith("data.") else p
                    for p in error.problems]
        raise MissionError(problems, source) from None
    except CavityDataError as error:
        field = "path" if data.path is not None else "synthetic"
        raise MissionError([f"{key}.{field}: {error}"], source) from None


def _same_grid(a: Cavity, b: Cavity) -> bool:
    ga, gb = a.grid, b.grid
    return ga.geometry == gb.geometry and all(
        np.array_equal(getattr(ga, name), getattr(gb, name))
        for name in ("xc", "yc", "xg", "yg", "zf", "hfac_c")) and (
        ga.curvilinear is None or all(
            np.array_equal(getattr(ga.curvilinear, name), getattr(gb.curvilinear, name))
            for name in ("lon", "lat", "metric_x", "metric_y")))


def _model(mission: Mission, cavity: Cavity, record: Cavity | None, source: str
           ) -> tuple[Cavity, tuple[Cavity, ...], list[str]]:
    """The planning model of the mission (see ``PlanConfig``), every record pooled into it (the
    model first), and the problems of their pairing with the truth ``cavity`` (a window of
    ``record`` when ``data.window_days`` is set; None: open it from ``mission.data``)."""
    plan = mission.plan
    if plan.separate:
        pool = tuple(_open(data, "plan", source) for data in plan.sources(mission.data))
    elif mission.data.window_days is not None:  # the truth is a window of the record
        pool = (record or _open(mission.data.model_copy(update={"window_days": None}), "data",
                                source),)
    else:
        pool = (cavity,)
    problems: list[str] = []
    windows = plan.windows
    if windows:
        if len(windows) == 1:  # one window of every record
            pairs = [(record, windows[0]) for record in pool]
        elif len(pool) == 1:  # several windows of the one record
            pairs = [(pool[0], window) for window in windows]
        else:  # a window per record
            pairs = list(zip(pool, windows, strict=True))
        windowed = []
        for record, window in pairs:
            try:
                windowed.append(record.time_window(*window, cyclic=record.flow.cyclic))
            except CavityDataError as error:
                problems.append(f"plan.window_days = {_window_text(window)}: {error}")
        pool = tuple(windowed) or pool
    model = pool[0]
    for record in pool:
        if record.flow.times.size < plan.split_windows:
            problems.append(f"plan.split_windows = {plan.split_windows}: the planning record "
                            f"{record.source} holds {record.flow.times.size} snapshot(s); "
                            "each part needs one at least")
    for other in pool[1:]:
        if not _same_grid(model, other):
            problems.append(f"plan.path: the pooled planning records {model.source} and "
                            f"{other.source} are on different grids or geometries: pooled "
                            "records must share one grid")
    return model, pool, problems + _pairing_problems(mission, cavity, pool)


def _pairing_problems(mission: Mission, cavity: Cavity, pool: tuple[Cavity, ...]) -> list[str]:
    """Problems of planning on the records ``pool`` (the model first) for the truth
    ``cavity``."""
    plan = mission.plan
    model = pool[0]
    problems: list[str] = []
    if model is cavity:
        return problems
    if model.grid.geographic != cavity.grid.geographic:
        def kind(g):
            return f"a {g.geometry} grid ({'degrees' if g.geographic else 'metres'})"
        problems.append(f"plan: the planning model {model.source} is on {kind(model.grid)} but "
                        f"the truth {cavity.source} on {kind(cavity.grid)}: both must place "
                        "positions in the same coordinates (metres, or degrees east/north)")
        return problems
    mx0, mx1, my0, my1 = model.grid.native_extent()
    tx0, tx1, ty0, ty1 = cavity.grid.native_extent()
    if min(mx1, tx1) <= max(mx0, tx0) or min(my1, ty1) <= max(my0, ty0):
        problems.append(f"plan: the planning model {model.source} (x {mx0:g}..{mx1:g}, y "
                        f"{my0:g}..{my1:g}) and the truth {cavity.source} (x {tx0:g}..{tx1:g}, "
                        f"y {ty0:g}..{ty1:g}) do not overlap: they must cover the same place")
    if plan.separate or plan.allow_overlap:
        return problems
    advice = ("the vehicles would fly in the flow the plan was made on; move the windows apart, "
              "or set plan.allow_overlap = true for an in-sample check")
    if mission.data.window_days is not None:  # windows of one record: compare snapshots
        shared = np.unique(np.concatenate([np.intersect1d(record.flow.times, cavity.flow.times)
                                           for record in pool])).size
        if shared:
            planned = _window_text(plan.window_days) if plan.windows else "not set (every day)"
            problems.append(f"data.window_days = {list(mission.data.window_days)} and "
                            f"plan.window_days = {planned} share {shared} snapshot(s): {advice}")
        return problems
    window = mission.experiment.release_window_days
    for planned in plan.windows:
        if window is not None and window[0] < planned[1] and planned[0] < window[1]:
            problems.append(f"experiment.release_window_days = {list(window)} overlaps "
                            f"plan.window_days = {_window_text(planned)}: {advice}")
    return problems


def _window_text(window) -> str:
    """A window [start, end] (or a list of them) as a list of floats."""
    if isinstance(window[0], tuple | list):
        return str([list(w) for w in window])
    return str(list(window))


def _oracle_problems(mission: Mission, cavity: Cavity, regions, region_problems) -> list[str]:
    """Whether the clairvoyant oracle's lattice (on the truth, at its own vertical stride) holds
    every end region, when ``experiment.oracle`` asks for it."""
    experiment = mission.experiment
    if not experiment.oracle or region_problems:
        return []
    stride_z = experiment.oracle_stride_z_m or mission.planner.stride_z_m
    try:
        Lattice.for_planner(cavity.geometry, regions,
                            mission.planner.model_copy(update={"stride_z_m": stride_z}),
                            mission.vehicle)
    except ValueError as error:
        return [f"experiment.oracle_stride_z_m = {stride_z:g} (the oracle's lattice on the "
                f"truth {cavity.source}): {error}"]
    return []


def _release_problems(mission: Mission, cavity: Cavity) -> list[str]:
    """The release window against the truth's record (and, for an in-sample comparison on a
    window of that record, the planning window, where those vehicles are released)."""
    problems = _window_problem(mission, cavity, mission.experiment.release_window_days,
                               "experiment.release_window_days")
    plan = mission.plan
    if mission.experiment.compare_in_sample and model_in_truth_record(mission):
        problems += _window_problem(mission, cavity, plan.windows[0],
                                    "plan.window_days (the in-sample releases)")
    return problems


def _window_problem(mission: Mission, cavity: Cavity, window: tuple[float, float] | None,
                    key: str) -> list[str]:
    flow = cavity.flow
    if window is None or flow.cyclic or flow.times.size == 1:
        return []
    span = float(flow.times[-1] - flow.times[0]) / 86400.0
    latest = span - mission.experiment.horizon_days
    if window[1] > latest + 1e-9:
        return [f"{key} = {list(window)}: rollouts of "
                f"{mission.experiment.horizon_days:g} days released by day {window[1]:g} run "
                f"past the end of the truth's record ({span:.6g} days, not cyclic): release "
                f"by day {max(latest, 0):.6g} at the latest, or loop it (data.cyclic = true)"]
    return []


def _acoustic_problems(mission: Mission, cavity: Cavity, model: Cavity) -> list[str]:
    """Problems of the acoustic sources of a mission that senses acoustically: no ice front
    to place the automatic ones along (in the truth, or in the model the in-sample comparison
    flies in), or given sources none of which any water column is within range of."""
    if not mission.senses_acoustically:
        return []
    acoustic = mission.localisation.acoustic
    key = "localisation.acoustic.sources"
    if acoustic.sources is None:
        flown = [cavity, model] if mission.experiment.compare_in_sample else [cavity]
        return [f"{key}: not set, and {c.source} has no ice front (no ice-covered column next "
                f"to open water) to place the {acoustic.automatic_sources} automatic sources "
                "along: give their positions" for c in dict.fromkeys(flown)
                if not c.geometry.ice_front.any()]
    native = np.asarray(acoustic.sources, dtype=np.float64).reshape(-1, 2)
    sx, sy = cavity.grid.to_local(native[:, 0], native[:, 1])
    geo = cavity.geometry
    j, i = np.nonzero(geo.wet)
    cx, cy = geo.grid.xc[i], geo.grid.yc[j]
    nearest = min(float(np.hypot(cx - x, cy - y).min()) for x, y in zip(sx, sy, strict=True))
    if nearest <= acoustic.max_range_km * 1000.0:
        return []
    return [f"{key}: no source is within max_range_km = {acoustic.max_range_km:g} km of the "
            f"water of {cavity.source} (the nearest is {nearest / 1000:.0f} km away), so no "
            "vehicle would ever hear one: check the positions (dataset coordinates) or the range"]


def resolve(mission: Mission, purpose: Purpose = "run", source: str = "mission", *,
            cavity: Cavity | None = None) -> ResolvedMission:
    """Open the mission's data (the truth, and the planning model of ``[plan]`` when it is
    another) and check the mission against it (module docstring).

    ``purpose`` says how much is needed: ``"data"`` the source only, ``"regions"`` also the end
    regions, ``"solve"`` also the lattice, ``"run"`` also the start and the record length.
    ``cavity``: check against this opened cavity instead of opening ``mission.data`` (a
    notebook's in-memory dataset).

    Raises:
        MissionError: listing every problem found (data errors under ``data.path``).
    """
    cavity_given = cavity is not None
    record = cavity  # the truth's whole record, where known
    if cavity is None:
        cavity = _open(mission.data, "data", source)
    elif mission.data.window_days is not None:
        try:
            cavity = record.time_window(*mission.data.window_days, cyclic=record.flow.cyclic)
        except CavityDataError as error:
            raise MissionError([f"data.window_days = {list(mission.data.window_days)}: "
                                f"{error}"], source) from None
    if purpose == "data":
        return ResolvedMission(mission, cavity, cavity_given=cavity_given)
    model, pool, problems = _model(mission, cavity, record, source)
    planning = purpose in ("solve", "run")
    found = None
    stride_text = ""
    if planning:
        try:
            planner, stride_text = fit_planner(mission.planner, mission.vehicle, model.geometry)
        except ValueError:  # no water above the depth rating: _region_problems says so
            planning = False
        else:
            mission = mission.model_copy(update={"planner": planner})
            problems += _stride_problems(mission, model)
        if planning and not problems:
            found = estimate(mission, model, purpose == "run", stride_text)
            try:
                problems += preflight_problems(found, mission, model)
            except ValueError as error:
                problems.append(str(error))
    separate = model is not cavity
    region_problems, regions = _region_problems(
        mission, cavity, f" in the truth {cavity.source}" if separate else "")
    model_regions = regions
    if separate:
        model_problems, model_regions = _region_problems(
            mission, model, f" in the planning model {model.source}")
        region_problems += model_problems
    problems += region_problems
    if planning:
        for problem in incentive_problems(mission.planner, mission.vehicle,
                                          {r.name: r.reward for r in model_regions}):
            warnings.warn(problem, stacklevel=2)
    lattice = None
    if planning and not problems:
        try:
            lattice = Lattice.for_planner(model.geometry, model_regions, mission.planner,
                                          mission.vehicle)
        except ValueError as error:
            problems.append(f"end_regions / planner.stride_xy_m, stride_z_m ({stride_text}): "
                            f"{error}")
    start, start_text = None, ""
    if purpose == "run":
        if not (separate and region_problems):
            start, start_text, start_problems = _start(mission, cavity, regions, model,
                                                       model_regions)
            problems += start_problems
        horizon = mission.experiment.horizon_days
        problem = cavity.flow.horizon_problem(horizon * 86400.0)
        if problem:
            problems.append(f"experiment.horizon_days = {horizon:g}: {problem}: loop it with "
                            "data.cyclic = true (--cyclic) or shorten the horizon")
        problems += _release_problems(mission, cavity)
        problems += _acoustic_problems(mission, cavity, model)
        problems += _oracle_problems(mission, cavity, regions, region_problems)
        if mission.experiment.compare_in_sample and not separate:
            problems.append("experiment.compare_in_sample: the mission plans on the flow it "
                            "flies in (no [plan] source, plan.window_days or data.window_days), "
                            "so every row is in sample already")
        if mission.experiment.compare_in_sample and separate and \
                not model_in_truth_record(mission):
            problem = model.flow.horizon_problem(horizon * 86400.0)
            if problem:
                cyclic_key = "plan.cyclic" if mission.plan.separate else "data.cyclic"
                problems.append(f"experiment.compare_in_sample: the planning model "
                                f"{model.source}: {problem}: loop it with {cyclic_key} = true")
    if problems:
        raise MissionError(problems, source)
    return ResolvedMission(mission, cavity, tuple(regions), lattice, start, start_text,
                           cavity_given, model, tuple(model_regions), pool, found)
