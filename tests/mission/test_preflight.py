"""The pre-flight estimate: what it counts, against what planning then builds."""

from __future__ import annotations

import json
import math
import re

import pytest
from support import TINY_DOCUMENT

from icenav.errors import MissionError
from icenav.mission import resolve, validate
from icenav.mission.preflight import BASELINE_BYTES
from icenav.planning.lattice import NodeKind, count_nodes
from icenav.planning.mdp import GuidanceMDP
from icenav.planning.solve import plan


def tiny(purpose: str = "solve", **planner) -> object:
    document = json.loads(json.dumps(TINY_DOCUMENT))
    document.setdefault("planner", {}).update(planner)
    return resolve(validate(document), purpose)


def test_the_estimate_counts_pooled_samples_and_risk_rows():
    base, pooled, risky = tiny(), tiny(pool_radius_strides=1), tiny(risk_level=0.5)
    assert pooled.estimate.samples == 9 * base.estimate.samples
    assert risky.estimate.samples == base.estimate.samples
    assert risky.estimate.memory["planning"] > base.estimate.memory["planning"]
    # against the model planning builds: the samples are those it has, the states its
    # navigable nodes (states and end-region nodes)
    for resolved in (base, pooled):
        m = resolved.mission
        made = plan(resolved.model, resolved.lattice, m.planner, m.vehicle, progress=False)
        mdp = GuidanceMDP.build(resolved.lattice, resolved.model.geometry,
                                made.flow_statistics, m.planner, m.vehicle)
        assert mdp.n_samples == resolved.estimate.samples
        assert 1.0 <= resolved.estimate.states / resolved.lattice.n_states <= 1.1


def test_the_estimate_counts_the_plans_of_a_worst_case_and_of_persistent_regimes():
    """Three parts of the record: the worst case solves three plans and keeps their Q and
    theirs; persistent regimes solve once more together, keep each regime's Q of that solve
    and their mean too, and build every regime's model again."""
    document = json.loads(json.dumps(TINY_DOCUMENT))
    found = {}
    for combine, split in (("pool", 1), ("worst", 3), ("switching", 3)):
        document["plan"] = {"combine": combine, "split_windows": split}
        found[combine] = resolve(validate(document), "solve").estimate
    pool, worst, switching = found["pool"], found["worst"], found["switching"]
    assert worst.seconds["solve"] == pytest.approx(3 * pool.seconds["solve"])
    assert switching.seconds["solve"] == pytest.approx(4 * pool.seconds["solve"])
    assert worst.seconds["MDP"] == pytest.approx(pool.seconds["MDP"])
    assert switching.seconds["MDP"] == pytest.approx(2 * pool.seconds["MDP"])
    q_table = pool.states * pool.levels * 8
    assert worst.memory["planning"] == pytest.approx(pool.memory["planning"] + 3 * q_table)
    assert switching.memory["planning"] == pytest.approx(pool.memory["planning"] + 6 * q_table)


def test_a_grid_stride_is_half_the_median_cell_and_is_recorded():
    """The tiny scenario's cells are 4 km: the fitted stride is 2 km, the lattice planning
    builds has it, and the run's mission text records the number, not "grid"."""
    fitted, given = tiny(stride_xy_m="grid"), tiny(stride_xy_m=3000.0)
    assert fitted.mission.planner.stride_xy_m == 2000.0
    assert fitted.lattice.stride_xy == 2000.0
    assert "stride_xy_m = 2000.0" in fitted.mission_text
    assert "half the median 4000 m" in fitted.estimate.stride_text
    assert given.mission.planner.stride_xy_m == 3000.0 == given.lattice.stride_xy


def test_a_grid_stride_is_coarsened_to_the_finest_that_fits_the_state_budget():
    full = tiny(stride_xy_m="grid").lattice
    budget = full.n_states // 3
    fitted = tiny(stride_xy_m="grid", max_grid_states=budget)
    stride = fitted.mission.planner.stride_xy_m
    lattice = fitted.lattice
    assert stride > 2000.0 and f"at most {budget} states" in fitted.estimate.stride_text
    assert lattice.n_states + int((lattice.kind == NodeKind.END).sum()) <= budget
    # the next finer two-digit stride holds more than the budget
    finer = stride - 10.0 ** (math.floor(math.log10(stride)) - 1)
    m = fitted.mission
    assert count_nodes(fitted.model.geometry, finer, m.planner.stride_z_m,
                       m.vehicle.depth_rating_m, m.planner.sea_margin_km * 1000.0)[1] > budget


@pytest.mark.parametrize("stride", [1500.0, 2000.0, 4000.0, 7000.0])
def test_counted_nodes_are_those_of_the_lattice(stride):
    resolved = tiny(stride_xy_m=stride)
    lattice, m = resolved.lattice, resolved.mission
    box, navigable = count_nodes(resolved.model.geometry, stride, m.planner.stride_z_m,
                                 m.vehicle.depth_rating_m, m.planner.sea_margin_km * 1000.0)
    assert box == lattice.kind.size
    assert navigable == lattice.n_states + int((lattice.kind == NodeKind.END).sum())
    assert resolved.estimate.states == navigable
    assert resolved.estimate.levels == lattice.n_levels


def test_a_mission_over_the_memory_limit_is_refused_with_a_stride_that_fits(monkeypatch):
    found = tiny(stride_xy_m="grid").estimate
    limit_gb = (BASELINE_BYTES + 0.5 * found.memory["planning"]) / 1e9
    monkeypatch.setenv("ICENAV_MEMORY_GB", f"{limit_gb:.9f}")
    with pytest.raises(MissionError) as refused:
        tiny(stride_xy_m="grid")
    message = str(refused.value)
    assert "planner.stride_xy_m" in message and "of memory" in message
    stride = float(re.search(r"--set planner.stride_xy_m=([\d.]+) would fit", message)[1])
    assert stride > 2000.0
    fits = tiny(stride_xy_m=stride).estimate
    assert fits.peak_bytes <= limit_gb * 1e9


def test_the_estimate_prints_every_stage_and_the_stride():
    found = tiny("run", stride_xy_m="grid").estimate
    text = found.text()
    assert text.startswith("pre-flight estimate: lattice stride 2000 m fitted to the grid")
    for stage in ("record scan", "flow statistics", "MDP", "solve", "rollouts mdp",
                  "rollouts qmdp"):
        assert f"{stage} " in text and found.seconds[stage] > 0
    assert found.decisions == 6  # a 1-day horizon of the default 4-hour decisions
    assert "a decision every 4 h over the 1-day horizon: 6 decisions per rollout" in text


@pytest.mark.parametrize(("name", "delta_t", "start", "stride"), [
    ("piglike", 300.0, None, 1000.0),  # 2 km cells: half of one
    # 6-11 km cells: half the median (4300 m) would give 604 939 states
    ("isomip", 1800.0, (7.5, -72.0, -400.0), 6800.0),
])
def test_real_grids_get_a_stride_that_fits_them(request, name, delta_t, start, stride):
    folder = request.getfixturevalue(f"{name}_dir")
    mission = validate({"data": {"path": str(folder), "delta_t_s": delta_t, "cyclic": True},
                        "start": {"position": start} if start else {}})
    resolved = resolve(mission, "run")
    lattice = resolved.lattice
    assert resolved.mission.planner.stride_xy_m == stride == lattice.stride_xy
    navigable = lattice.n_states + int((lattice.kind == NodeKind.END).sum())
    assert navigable == resolved.estimate.states <= mission.planner.max_grid_states


def test_the_oracle_is_estimated_and_refused_over_the_memory_limit(monkeypatch):
    """With experiment.oracle the estimate holds the float32 time the oracle keeps per state
    and slot (against what ``plan_oracle`` keeps) and its time; over the limit, the refusal
    names the oracle's keys."""
    from icenav.simulation.montecarlo import start_time_window
    from icenav.simulation.oracle import plan_oracle

    document = json.loads(json.dumps(TINY_DOCUMENT))
    document.setdefault("experiment", {})["oracle"] = True
    resolved = resolve(validate(document), "run")
    found, m = resolved.estimate, resolved.mission
    assert found.seconds["oracle"] > 0
    horizon = m.experiment.horizon_days * 86400.0
    first, last = start_time_window(resolved.cavity.flow, horizon)
    kept = plan_oracle(resolved.cavity, resolved.regions, first, last + horizon,
                       planner=m.planner, vehicle=m.vehicle, stride_z_m=m.planner.stride_z_m,
                       progress=False).times_to_go.nbytes
    assert 1.0 <= found.memory["oracle"] / kept <= 1.2
    others = max(size for part, size in found.memory.items() if part != "oracle")
    monkeypatch.setenv("ICENAV_MEMORY_GB", f"{(BASELINE_BYTES + 2 * others) / 1e9:.12f}")
    monkeypatch.setattr("icenav.mission.preflight.ORACLE_BYTES_PER_STATE_SLOT",
                        4 * 4 * others / found.memory["oracle"])  # the oracle: 4 x the others
    with pytest.raises(MissionError) as refused:
        resolve(validate(document), "run")
    assert re.fullmatch(r".*experiment\.oracle / experiment\.oracle_stride_z_m / planner\."
                        r"stride_xy_m / experiment\.horizon_days: the oracle would need about "
                        r".*", str(refused.value).replace("\n", " "))
    assert "the planning would need" not in str(refused.value)


def test_an_oracle_lattice_that_misses_an_end_region_is_refused_before_the_run():
    """The oracle lays its own lattice on the truth at ``experiment.oracle_stride_z_m``: an end
    region in a depth band between its levels is refused, naming the key, when resolved."""
    document = json.loads(json.dumps(TINY_DOCUMENT))
    document["planner"]["stride_z_m"] = 10.0
    top = float(resolve(validate(document), "solve").lattice.z[0])
    # the grounding zone's water between 960 and 1000 m: no level of 300 m strides lies there
    document["end_regions"] = [{"name": "band", "zmin_m": top - 1000.0, "zmax_m": top - 960.0}]
    document["experiment"].update(oracle=True)
    resolve(validate(document), "run")  # on the planner's 10 m levels: fine
    document["experiment"].update(oracle_stride_z_m=300.0)
    with pytest.raises(MissionError, match=r"experiment\.oracle_stride_z_m = 300 \(the oracle's "
                                           r"lattice on the truth .*\): end region 'band' holds "
                                           r"no lattice node"):
        resolve(validate(document), "run")
