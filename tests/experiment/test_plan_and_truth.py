"""Planning on one flow and flying in another: a planning model equal to the truth gives the
results of a run without one; a known answer for a mismatch (a channel whose truth current
turns back halfway); time splits of one record; different grids of the same place; and the
errors for sources that cannot be paired, naming both."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from support import TINY_DOCUMENT

from icenav.app import run
from icenav.config import (
    DataConfig,
    EndRegionConfig,
    ExperimentConfig,
    Mission,
    PlanConfig,
    PlannerConfig,
    StartConfig,
)
from icenav.errors import CavityDataError, MissionError
from icenav.mission import resolve, validate
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.files import save_dataset
from icenav.ocean.synthetic import make_synthetic_dataset
from icenav.report import figures

DAY = 86400.0
SPEED = 0.05  # m/s


def channel(path, *, turn_at: float | None = None, reverse_after_days: float | None = None,
            origin=(0.0, 0.0), attrs=None):
    """A 40 km x 5 km x 100 m channel under ice (level 0 dry), 1 km cells, 4 days 6-hourly.
    The current is eastward at ``SPEED`` everywhere; or, with ``turn_at`` (m), eastward west of
    it and westward east of it (a convergence the vehicles cannot cross); or, with
    ``reverse_after_days``, westward after that time."""
    hfac = np.ones((5, 5, 40))
    hfac[0] = 0.0

    def u(x, y, z, t):
        if reverse_after_days is not None:
            return np.where(t > reverse_after_days * DAY, -SPEED, SPEED) + 0 * x + 0 * y + 0 * z
        if turn_at is None:
            return SPEED + 0 * x + 0 * y + 0 * z + 0 * t
        return SPEED * np.tanh((turn_at - x) / 1500.0) + 0 * y + 0 * z + 0 * t

    ds = make_dataset(shape=(5, 5, 40), spacing=(25.0, 1000.0, 1000.0), origin=origin,
                      times=np.arange(17) * 6 * 3600.0, u=u, hfac_c=hfac,
                      attrs={"icenav_cyclic": 1, **(attrs or {})})
    return save_dataset(ds, path)


def channel_mission(truth, model=None, **experiment) -> Mission:
    return Mission(
        data=DataConfig(path=str(truth)),
        plan=PlanConfig(path=None if model is None else str(model)),
        planner=PlannerConfig(stride_xy_m=1000.0, stride_z_m=25.0, decision_period_s=6 * 3600.0),
        end_regions=(EndRegionConfig(name="east", box=(33000.0, 40000.0, 0.0, 5000.0)),),
        start=StartConfig(position=(4500.0, 2500.0, -60.0)),
        experiment=ExperimentConfig(rollouts=6, horizon_days=10.0,
                                    policies=("uncontrolled", "mdp"), **experiment))


def test_a_planning_model_equal_to_the_truth_gives_the_same_results(tmp_path):
    truth = channel(tmp_path / "truth.nc")
    alone = run(channel_mission(truth), tmp_path / "alone", progress=False).results
    twin = run(channel_mission(truth, model=channel(tmp_path / "twin.nc")), tmp_path / "twin",
               progress=False).results
    for name, summary in alone["policies"].items():
        other = twin["policies"][name]
        assert {k: v for k, v in other.items() if k != "diagnostics"} == \
            {k: v for k, v in summary.items() if k != "diagnostics"}, name
    assert twin["parameters"]["policy_store"]["array_hash"] == \
        alone["parameters"]["policy_store"]["array_hash"]
    assert twin["parameters"]["planning_data"]["source"].endswith("twin.nc")
    assert all(d["grounded_in_model_water"] == 0 and d["decisions_outside_model_water"] == 0
               for d in twin["parameters"]["model_truth_disagreements"].values())
    assert "planning_data" not in alone["parameters"]


def test_a_truth_whose_current_turns_back_is_a_known_answer(tmp_path):
    model = channel(tmp_path / "model.nc")
    truth = channel(tmp_path / "truth.nc", turn_at=20000.0)
    mission = channel_mission(truth, model=model, compare_in_sample=True)
    result = run(mission, tmp_path / "out", progress=False)
    results = result.results
    # in the model the current carries every vehicle 28.5 km east to the region's west edge at
    # 0.05 m/s, whatever its depth: 28500 / 0.05 s = 158.3 h
    for name in ("uncontrolled", "mdp"):
        in_sample = results["in_sample_policies"][name]
        assert in_sample["reached_fraction"] == 1.0
        assert in_sample["median_time_h"] == pytest.approx(28500.0 / SPEED / 3600.0, rel=0.02)
        # in the truth the current converges at x = 20 km: nobody gets past it
        flown = results["policies"][name]
        assert flown["reached_fraction"] == 0.0 and flown["timeout_fraction"] == 1.0
    assert "Planned on" in result.table_text and "In sample" in result.table_text
    table = (tmp_path / "out" / "table_in_sample.csv").read_text()
    assert table.splitlines()[1].startswith("uncontrolled,6,6,1.0")


def test_decisions_where_the_model_has_rock_are_counted(tmp_path):
    """The model holds columns 10–14 km for rock; the truth is open water. Drifting east at
    1080 m per 6-h decision from x = 4.5 km, every vehicle decides at x = 4.5 + 1.08 k km: six
    of its 27 decisions before arrival (k = 5..10) fall where the model's navigable water has a
    gap (9.5–15.5 km, half a cell either side of the rock columns)."""
    truth = channel(tmp_path / "truth.nc")
    hfac = np.ones((5, 5, 40))
    hfac[0] = 0.0
    hfac[:, :, 10:15] = 0.0
    model = save_dataset(make_dataset(shape=(5, 5, 40), spacing=(25.0, 1000.0, 1000.0),
                                      times=np.arange(17) * 6 * 3600.0, hfac_c=hfac,
                                      u=lambda x, y, z, t: SPEED + 0 * x,
                                      attrs={"icenav_cyclic": 1}), tmp_path / "model.nc")
    results = run(channel_mission(truth, model=model), tmp_path / "out", progress=False).results
    for name, counts in results["parameters"]["model_truth_disagreements"].items():
        assert results["policies"][name]["reached_fraction"] == 1.0, name
        assert counts == {"decisions": 6 * 27, "decisions_outside_model_water": 6 * 6,
                          "grounded": 0, "grounded_in_model_water": 0}, name


def test_the_policy_is_reused_when_only_the_truth_changes(tmp_path):
    model = channel(tmp_path / "model.nc")
    first = run(channel_mission(channel(tmp_path / "a.nc", turn_at=20000.0), model=model),
                tmp_path / "out", progress=False).results
    second = run(channel_mission(channel(tmp_path / "b.nc", turn_at=30000.0), model=model),
                 tmp_path / "out", progress=False).results
    assert second["parameters"]["stages_from_cache"] == {"flow_statistics": True,
                                                         "policy": True}
    assert first["parameters"]["data"]["fingerprint"] != \
        second["parameters"]["data"]["fingerprint"]


def test_an_in_sample_comparison_needs_a_planning_model(tmp_path):
    mission = channel_mission(channel(tmp_path / "truth.nc"), compare_in_sample=True)
    with pytest.raises(MissionError, match="every row is in sample already"):
        resolve(mission)


def test_sources_that_cannot_be_paired_are_refused_naming_both(tmp_path):
    truth = channel(tmp_path / "truth.nc")
    far = channel(tmp_path / "far.nc", origin=(500e3, 0.0))
    with pytest.raises(MissionError) as caught:
        resolve(channel_mission(truth, model=far))
    text = str(caught.value)
    assert "do not overlap" in text and "far.nc" in text and "truth.nc" in text
    spherical = make_dataset(shape=(4, 5, 6), spacing=(25.0, 0.1, 0.1), origin=(-100.0, -75.0),
                             attrs={"icenav_geometry": "sphericalpolar"})
    path = save_dataset(spherical, tmp_path / "spherical.nc")
    with pytest.raises(MissionError, match=r"is on a sphericalpolar grid \(degrees\) but the "
                                           r"truth .*truth.nc on a cartesian grid \(metres\)"):
        resolve(channel_mission(truth, model=path))


def test_an_end_region_without_water_in_the_model_is_named(tmp_path):
    truth = channel(tmp_path / "truth.nc")
    hfac = np.ones((5, 5, 40))
    hfac[0] = 0.0
    hfac[:, :, 30:] = 0.0  # the model has rock where the truth's end region is
    model = save_dataset(make_dataset(shape=(5, 5, 40), spacing=(25.0, 1000.0, 1000.0),
                                      times=np.arange(5) * 6 * 3600.0, hfac_c=hfac,
                                      u=lambda x, y, z, t: SPEED + 0 * x,
                                      attrs={"icenav_cyclic": 1}), tmp_path / "model.nc")
    with pytest.raises(MissionError, match=r"end_regions\[0\] \('east'\) in the planning model "
                                           r".*model.nc: holds no navigable water"):
        resolve(channel_mission(truth, model=model))


# ----------------------------------------------------------------------------- time splits
def tiny_split(**changes) -> Mission:
    document = json.loads(json.dumps(TINY_DOCUMENT))
    for key, value in changes.items():
        section, _, field = key.partition(".")
        document.setdefault(section, {})[field] = value
    return validate(document)


def test_a_time_split_plans_on_one_window_and_releases_in_another():
    mission = tiny_split(**{"plan.window_days": [0.0, 1.0],
                            "experiment.release_window_days": [1.0, 2.0]})
    resolved = resolve(mission)
    assert not resolved.in_sample
    assert resolved.model.flow.times.size == 9 and resolved.cavity.flow.times.size == 16
    assert "[days 0..1]" in resolved.model.source
    with pytest.raises(MissionError, match=r"release_window_days = \[0.5, 2.0\] overlaps "
                                           r"plan.window_days = \[0.0, 1.0\]"):
        resolve(tiny_split(**{"plan.window_days": [0.0, 1.0],
                              "experiment.release_window_days": [0.5, 2.0]}))
    allowed = resolve(tiny_split(**{"plan.window_days": [0.0, 1.0], "plan.allow_overlap": True,
                                    "experiment.release_window_days": [0.5, 2.0]}))
    assert allowed.model.flow.times.size == 9


def test_the_in_sample_rows_of_a_time_split_are_released_in_the_planning_window(tmp_path):
    mission = tiny_split(**{"plan.window_days": [0.0, 1.0],
                            "experiment.release_window_days": [1.0, 2.0],
                            "experiment.compare_in_sample": True})
    result = run(mission, tmp_path, progress=False)
    assert set(result.results["in_sample_policies"]) == set(mission.experiment.policies)
    assert "released inside the planning window (days 0..1)" in result.table_text


def test_releases_fall_in_the_release_window(tmp_path):
    mission = tiny_split(**{"plan.window_days": [0.0, 1.0],
                            "experiment.release_window_days": [1.25, 1.5]})
    result = run(mission, tmp_path, progress=False).results
    assert result["parameters"]["planning_data"]["window_days"] == [0.0, 1.0]
    from icenav.report.trajectories import read_trajectories

    for batch in read_trajectories(tmp_path / "trajectories.nc").values():
        release_days = (batch.start_time_s - 0.0) / DAY
        assert np.all((release_days >= 1.25) & (release_days <= 1.5))


def test_a_held_out_window_is_flown_looped_and_apart_from_the_planning_window():
    mission = tiny_split(**{"plan.window_days": [0.0, 0.875], "data.window_days": [1.0, 2.0]})
    resolved = resolve(mission)
    truth, model = resolved.cavity, resolved.model
    assert not resolved.in_sample and not resolved.model_in_truth_record
    assert truth.flow.times.size == 8 and model.flow.times.size == 8  # 3-hourly, 2-day record
    assert truth.flow.times[0] == pytest.approx(DAY) and model.flow.times[-1] < DAY
    assert truth.flow.cyclic and truth.flow.period == pytest.approx(DAY)
    assert "[days 1..2]" in truth.source and "[days 0..0.875]" in model.source
    with pytest.raises(MissionError, match=r"data.window_days = \[1.0, 2.0\] and "
                                           r"plan.window_days = \[0.0, 1.0\] share 1 snapshot"):
        resolve(tiny_split(**{"plan.window_days": [0.0, 1.0], "data.window_days": [1.0, 2.0]}))
    with pytest.raises(MissionError, match=r"plan.window_days = not set \(every day\) share 8"):
        resolve(tiny_split(**{"data.window_days": [1.0, 2.0]}))
    with pytest.raises(MissionError, match=r"data.window_days = \[5.0, 6.0\]: .*no snapshot "
                                           r"between 5 and 6 days"):
        resolve(tiny_split(**{"data.window_days": [5.0, 6.0]}))
    # a cavity handed to resolve is the record the windows are cut from
    record = resolve(tiny_split(), "data").cavity.dataset  # 16 snapshots, 3-hourly
    given = resolve(mission, cavity=Cavity(record.isel(time=slice(0, 12)), cyclic=True,
                                           where="given"))
    assert given.cavity.source == "given [days 1..2]" and given.cavity.flow.times.size == 4
    assert given.model.source == "given [days 0..0.875]" and given.model.flow.times.size == 8
    with pytest.raises(MissionError, match=r"data.window_days = \[1.0, 2.0\]: given: no "
                                           r"snapshot"):
        resolve(mission, cavity=Cavity(record.isel(time=slice(0, 4)), where="given"))


def test_a_current_that_reverses_in_the_held_out_window_is_a_known_answer(tmp_path, monkeypatch):
    """Eastward for the first two days, westward after: planned on days 0–1.75 (eastward) and
    flown in days 2.25–4 (westward), looped. The tables and figures say which is which."""
    record = channel(tmp_path / "record.nc", reverse_after_days=2.0)
    mission = channel_mission(record, compare_in_sample=True).model_copy(update={
        "plan": PlanConfig(window_days=(0.0, 1.75)),
        "data": DataConfig(path=str(record), window_days=(2.25, 4.0))})
    captions = {}
    save = figures.save_figure

    def recording_save(fig, path, dpi=150):
        captions[Path(path).name] = fig.get_suptitle()
        return save(fig, path, dpi)

    monkeypatch.setattr(figures, "save_figure", recording_save)
    result = run(mission, tmp_path / "out", progress=False)
    results = result.results
    for name in ("uncontrolled", "mdp"):
        # in the planning window the current carries every vehicle 28.5 km east at 0.05 m/s
        in_sample = results["in_sample_policies"][name]
        assert in_sample["reached_fraction"] == 1.0, name
        assert in_sample["median_time_h"] == pytest.approx(28500.0 / SPEED / 3600.0, rel=0.02)
        # in the held-out window it carries them into the west wall, under the ice: grounded
        flown = results["policies"][name]
        assert flown["reached_fraction"] == 0.0 and flown["grounded_fraction"] == 1.0, name
    assert "[days 0..1.75]; flown in" in result.table_text
    assert "[days 2.25..4] (out of sample)" in result.table_text
    assert "flown in the planning model" in result.table_text
    planned, flown = f"{record} [days 0..1.75]", f"{record} [days 2.25..4]"
    for stem, flight in (("table", flown), ("table_in_sample", planned)):
        rows = list(csv.DictReader((tmp_path / "out" / f"{stem}.csv").open()))
        assert [(r["planned_on"], r["flown_in"]) for r in rows] == [(planned, flight)] * 2
    assert captions["trajectories.png"] == captions["arrival_times.png"] == \
        f"Planned on {planned}; flown in {flown} (out of sample)"
    assert captions["value_map.png"] == captions["policy_map.png"] == f"Planned on {planned}"


def test_a_release_window_past_the_record_is_refused(tmp_path):
    truth = channel(tmp_path / "truth.nc")
    dataset = make_dataset(shape=(5, 5, 40), spacing=(25.0, 1000.0, 1000.0),
                           times=np.arange(17) * 6 * 3600.0, u=lambda x, y, z, t: SPEED + 0 * x)
    flat = save_dataset(dataset, tmp_path / "flat.nc")  # not cyclic, 4 days
    mission = channel_mission(flat, model=truth).model_copy(update={
        "experiment": ExperimentConfig(horizon_days=2.0, release_window_days=(1.0, 3.0))})
    with pytest.raises(MissionError, match=r"release_window_days = \[1.0, 3.0\]: rollouts of 2 "
                                           r"days released by day 3 run past the end"):
        resolve(mission)


# ----------------------------------------------------------------------------- other grids
@pytest.mark.slow
def test_a_coarser_model_of_the_same_place_plans_for_a_finer_truth(tmp_path):
    """The tiny built-in cavity (4 km cells) flown in, planned on an 8 km model of it (ice
    front and grounding line moved onto both grids' faces)."""
    faces = {"ice_front_x_m": 24000.0, "grounding_line_x_m": 72000.0}
    fine = validate(TINY_DOCUMENT).data.synthetic.model_copy(update=faces)
    coarse = fine.model_copy(update={"cell_size_m": 2 * fine.cell_size_m})
    model = save_dataset(make_synthetic_dataset(coarse), tmp_path / "coarse.nc")
    mission = tiny_split(**{"plan.path": str(model), "planner.stride_xy_m": 8000.0,
                            "planner.grounding_zone_km": 12.0, "experiment.rollouts": 12,
                            "experiment.horizon_days": 2.0})
    mission = mission.model_copy(update={"data": mission.data.model_copy(
        update={"synthetic": fine})})
    resolved = resolve(mission)
    assert resolved.model.grid.shape[1:] == tuple(n // 2 for n in resolved.cavity.grid.shape[1:])
    results = run(mission, tmp_path / "out", progress=False).results
    disagreements = results["parameters"]["model_truth_disagreements"]
    assert set(disagreements) == set(mission.experiment.policies)
    for name, counts in disagreements.items():
        summary = results["policies"][name]
        assert counts["grounded"] == summary["counts"]["grounded"]
        assert 0 <= counts["grounded_in_model_water"] <= counts["grounded"]
        assert counts["decisions_outside_model_water"] >= 0
        assert sum(summary["counts"].values()) == 12


# ----------------------------------------------------------------------------- pooled records
def slow_channel(path, speed: float):
    hfac = np.ones((5, 5, 40))
    hfac[0] = 0.0
    ds = make_dataset(shape=(5, 5, 40), spacing=(25.0, 1000.0, 1000.0),
                      times=np.arange(17) * 6 * 3600.0, u=lambda x, y, z, t: speed + 0 * x,
                      hfac_c=hfac, attrs={"icenav_cyclic": 1})
    return save_dataset(ds, path)


def test_pooled_records_mix_their_distributions_by_weight(tmp_path):
    from icenav.planning import FlowStatistics, GuidanceMDP

    fast, slow = slow_channel(tmp_path / "fast.nc", 0.05), slow_channel(tmp_path / "slow.nc",
                                                                         0.02)
    mission = channel_mission(channel(tmp_path / "truth.nc"))
    mission = mission.model_copy(update={"plan": PlanConfig(path=(str(fast), str(slow)),
                                                            weights=(1.0, 3.0))})
    resolved = resolve(mission)
    assert [c.source for c in resolved.model_pool] == [str(fast), str(slow)]
    lattice = resolved.lattice
    parts = [FlowStatistics.compute(lattice, c.flow, 0.2, progress=False)
             for c in resolved.model_pool]
    pooled = FlowStatistics.combine([(parts[0], 1.0), (parts[1], 3.0)])
    assert pooled.n_samples == parts[0].n_samples + parts[1].n_samples
    assert pooled.sample_weight.sum() == pytest.approx(1.0)
    assert pooled.sample_weight[0] == pytest.approx(0.25 / parts[0].n_samples)

    def kernel(statistics):
        return GuidanceMDP.build(lattice, resolved.model.geometry, statistics, mission.planner,
                                 mission.vehicle).kernel.toarray()

    np.testing.assert_allclose(kernel(pooled), 0.25 * kernel(parts[0]) + 0.75 * kernel(parts[1]),
                               atol=1e-12)
    results = run(mission, tmp_path / "out", progress=False).results
    pooled_record = results["parameters"]["planning_data"]["pooled"]
    assert [p["weight"] for p in pooled_record] == [1.0, 3.0]
    assert [p["source"] for p in pooled_record] == [str(fast), str(slow)]


def test_pooled_records_must_share_a_grid(tmp_path):
    truth = channel(tmp_path / "truth.nc")
    other = save_dataset(make_dataset(shape=(5, 5, 20), spacing=(25.0, 1000.0, 2000.0),
                                      u=lambda x, y, z, t: SPEED + 0 * x), tmp_path / "other.nc")
    mission = channel_mission(truth).model_copy(update={"plan": PlanConfig(
        path=(str(channel(tmp_path / "a.nc")), str(other)))})
    with pytest.raises(MissionError, match="pooled planning records .*a.nc and .*other.nc are "
                                           "on different grids"):
        resolve(mission)
    with pytest.raises(ValueError, match="weights must be one positive number per plan.path"):
        PlanConfig(path=("a", "b"), weights=(1.0,))


def test_several_windows_of_one_record_are_pooled_and_kept_apart_from_the_flight(tmp_path):
    """Two windows of [data]'s own record pooled (weights 1 : 3), the vehicles released in a
    third: the pool holds each window's snapshots, the statistics are their weighted mixture,
    a release window overlapping either planning window is refused naming it, and the run
    records both windows and the in-sample flight in the first."""
    from icenav.planning import FlowStatistics

    windows = [[0.0, 0.5], [1.5, 2.0]]
    mission = tiny_split(**{"plan.window_days": windows, "plan.weights": [1.0, 3.0],
                            "experiment.release_window_days": [0.75, 1.25],
                            "experiment.compare_in_sample": True,
                            "experiment.policies": ["mdp"]})
    resolved = resolve(mission)
    assert resolved.model_in_truth_record and len(resolved.model_pool) == 2
    assert [c.source.endswith(w) for c, w in zip(resolved.model_pool, ("[days 0..0.5]",
                                                                        "[days 1.5..2]"),
                                                  strict=True)] == [True, True]
    elapsed = [(c.flow.times - resolved.cavity.flow.times[0]) / DAY for c in resolved.model_pool]
    np.testing.assert_allclose(elapsed[0], [0.0, 0.125, 0.25, 0.375, 0.5])
    np.testing.assert_allclose(elapsed[1], [1.5, 1.625, 1.75, 1.875])  # the record ends at 1.875
    parts = [FlowStatistics.compute(resolved.lattice, c.flow, 1.0, progress=False)
             for c in resolved.model_pool]
    pooled = FlowStatistics.combine([(parts[0], 1.0), (parts[1], 3.0)])
    np.testing.assert_allclose(pooled.snapshot_time, np.concatenate([p.snapshot_time
                                                                     for p in parts]))
    assert pooled.sample_weight[:5].sum() == pytest.approx(0.25)
    with pytest.raises(MissionError, match=r"release_window_days = \[1.25, 1.75\] overlaps "
                                           r"plan.window_days = \[1.5, 2.0\]"):
        resolve(tiny_split(**{"plan.window_days": windows,
                              "experiment.release_window_days": [1.25, 1.75]}))
    with pytest.raises(MissionError, match=r"plan.window_days = \[3.0, 4.0\]: .*no snapshot"):
        resolve(tiny_split(**{"plan.window_days": [[0.0, 0.5], [3.0, 4.0]],
                              "experiment.release_window_days": [0.75, 1.25]}))
    results = run(mission, tmp_path / "out", progress=False)
    planning = results.results["parameters"]["planning_data"]
    assert planning["window_days"] == windows
    assert [p["weight"] for p in planning["pooled"]] == [1.0, 3.0]
    assert "released inside the planning window (days 0..0.5)" in results.table_text


def test_a_window_per_pooled_record(tmp_path):
    fast, slow = slow_channel(tmp_path / "fast.nc", 0.05), slow_channel(tmp_path / "slow.nc",
                                                                         0.02)
    mission = channel_mission(channel(tmp_path / "truth.nc"))
    plan = PlanConfig(path=(str(fast), str(slow)), window_days=((0.0, 1.0), (2.0, 4.0)))
    resolved = resolve(mission.model_copy(update={"plan": plan}))
    assert [c.flow.times.size for c in resolved.model_pool] == [5, 9]  # 6-hourly
    assert resolved.model_pool[1].flow.times[0] == pytest.approx(2 * DAY)
    with pytest.raises(ValueError, match="window_days: 3 windows for 2 paths: give one window "
                                         "for all, or one per plan.path"):
        PlanConfig(path=("a", "b"), window_days=((0.0, 1.0), (1.0, 2.0), (2.0, 3.0)))
    with pytest.raises(ValueError, match=r"window_days\[1\] must be \[start, end\]"):
        PlanConfig(window_days=((0.0, 1.0), (2.0, 1.0)))
    with pytest.raises(ValueError, match="weights must be one positive number per "
                                         "plan.window_days window"):
        PlanConfig(window_days=((0.0, 1.0), (2.0, 3.0)), weights=(1.0,))


def test_the_command_line_names_planning_records(tmp_path):
    from icenav.cli import _overrides, build_parser

    args = build_parser().parse_args(["run", "--plan-data", "a.nc", "--plan-data", "b.nc",
                                      "--compare-in-sample"])
    overrides = _overrides(args)
    assert [p.rsplit("/", 1)[-1] for p in overrides["plan.path"]] == ["a.nc", "b.nc"]
    assert overrides["experiment.compare_in_sample"] is True
    single = _overrides(build_parser().parse_args(["solve", "--plan-data", "a.nc"]))
    assert single["plan.path"].endswith("/a.nc")


def test_the_truths_time_step_is_inherited_by_mitgcm_planning_output_only():
    """Regression: ``--delta-t`` for an MITgcm truth made a NetCDF planning file fail."""
    truth = DataConfig(path="/runs/truth", delta_t_s=300.0, cyclic=True)
    folder, netcdf = PlanConfig(path=("/runs/model", "/runs/model.nc")).sources(truth)
    assert folder.delta_t_s == 300.0 and netcdf.delta_t_s is None
    assert folder.cyclic and netcdf.cyclic
    assert PlanConfig(path="/runs/model", delta_t_s=60.0).sources(truth)[0].delta_t_s == 60.0


def regime_channel(path, *, regimes: tuple[float, ...], days: float = 4.0):
    """The channel of ``channel`` whose lower layer (z < −50 m) flows east at ``SPEED`` always
    while its upper layer (level 1, centred at −37.5 m) flows at ``regimes[k]`` × ``SPEED`` in
    the k-th of ``len(regimes)`` equal stretches of the record (6-hourly, ``days`` long)."""
    hfac = np.ones((5, 5, 40))
    hfac[0] = 0.0
    times = np.arange(int(round(days * 4)) + 1) * 6 * 3600.0
    stretch = np.array_split(np.arange(times.size), len(regimes))
    factor = np.empty(times.size)
    for k, indices in enumerate(stretch):
        factor[indices] = regimes[k]

    def u(x, y, z, t):
        upper = np.interp(t, times, factor) * SPEED
        return np.where(z > -50.0, upper, SPEED) + 0 * x + 0 * y

    ds = make_dataset(shape=(5, 5, 40), spacing=(25.0, 1000.0, 1000.0), times=times, u=u,
                      hfac_c=hfac, attrs={"icenav_cyclic": 1})
    return save_dataset(ds, path)


def test_the_worst_case_plan_holds_the_layer_that_flows_home_in_every_regime(tmp_path):
    """A known answer for ``plan.combine = "worst"``. The planning record has two regimes: in
    the first its upper layer flows east at 4 × SPEED, in the second west at SPEED; the lower
    layer flows east at SPEED in both. Pooled, the upper layer's samples average +1.6 × SPEED
    (9 snapshots of +4, 8 of −1): the pooled plan climbs into it. Split into its two regimes,
    the worst case of the upper layer is the westward one: the robust plan holds the lower
    layer. In a truth that stays in the second regime, the robust plan's vehicles arrive at the
    lower layer's speed (28.5 km at SPEED: 158 h), the pooled plan's are carried west."""
    model = regime_channel(tmp_path / "model.nc", regimes=(4.0, -1.0))
    truth = regime_channel(tmp_path / "truth.nc", regimes=(-1.0,))
    outcomes = {}
    for combine, split in (("pool", 1), ("worst", 2)):
        mission = channel_mission(truth, model=model).model_copy(update={
            "plan": PlanConfig(path=str(model), split_windows=split, combine=combine)})
        result = run(mission, tmp_path / combine, progress=False).results
        outcomes[combine] = result["policies"]["mdp"]
        assert result["parameters"]["planning_data"]["combine"] == combine
    assert outcomes["pool"]["reached_fraction"] == 0.0
    assert outcomes["worst"]["reached_fraction"] == 1.0
    assert outcomes["worst"]["median_time_h"] == pytest.approx(28500.0 / SPEED / 3600.0,
                                                               rel=0.03)
    solver = json.loads((tmp_path / "worst" / "results.json").read_text())[
        "parameters"]["policy_store"]["solver"]
    assert solver["method"] == "worst case of 2 plans" and len(solver["plans"]) == 2


def test_persistent_regimes_leave_each_part_at_the_rate_its_length_gives(tmp_path):
    """``plan.combine = "switching"`` on the two regimes of ``regime_channel`` (9 and 8
    6-hourly snapshots: periods of 54 h and 48 h): each is left with probability δ / period
    per 6-hour decision (1/9, 1/8) and holds its share of the snapshots (9/17, 8/17). In a
    truth that stays in the first regime every layer flows east, the upper one at 4 × SPEED:
    whatever the plan, every vehicle arrives, in 28.5 km at 4 × SPEED (39.6 h) at the soonest
    and at SPEED (158 h) at the latest. A second run loads the plan from the stage cache;
    ``plan.regime_days = 1`` leaves each regime with probability 6 h / 24 h instead."""
    model = regime_channel(tmp_path / "model.nc", regimes=(4.0, -1.0))
    truth = regime_channel(tmp_path / "truth.nc", regimes=(4.0,))
    mission = channel_mission(truth, model=model).model_copy(update={
        "plan": PlanConfig(path=str(model), split_windows=2, combine="switching")})
    result = run(mission, tmp_path / "out", progress=False).results
    solver = result["parameters"]["policy_store"]["solver"]
    assert solver["method"] == "regime switching over 2 plans" and solver["converged"]
    np.testing.assert_allclose(solver["leave_probabilities"], [1 / 9, 1 / 8])
    np.testing.assert_allclose(solver["occupancy"], [9 / 17, 8 / 17])
    assert result["parameters"]["planning_data"]["combine"] == "switching"
    mdp = result["policies"]["mdp"]
    assert mdp["reached_fraction"] == 1.0
    assert 28500.0 / (4 * SPEED) / 3600.0 - 6.0 <= mdp["median_time_h"] <= \
        28500.0 / SPEED / 3600.0 + 6.0
    again = run(mission, tmp_path / "out", progress=False).results
    assert again["parameters"]["policy_store"]["array_hash"] == \
        result["parameters"]["policy_store"]["array_hash"]
    assert again["parameters"]["policy_store"]["from_cache"]
    daily = mission.model_copy(update={"plan": mission.plan.model_copy(update={
        "regime_days": 1.0})})
    solver = run(daily, tmp_path / "daily", progress=False).results["parameters"][
        "policy_store"]["solver"]
    np.testing.assert_allclose(solver["leave_probabilities"], [0.25, 0.25])


def test_a_record_splits_into_consecutive_parts_and_the_worst_case_needs_several():
    window = {"plan.window_days": [0.0, 1.0], "experiment.release_window_days": [1.0, 2.0]}
    resolved = resolve(tiny_split(**window))
    record = resolved.model  # 9 snapshots, 3-hourly
    parts = record.time_parts(4)
    assert [p.flow.times.size for p in parts] == [3, 2, 2, 2]
    np.testing.assert_array_equal(np.concatenate([p.flow.times for p in parts]),
                                  record.flow.times)
    assert parts[1].source.endswith("[days 0..1] [days 0.375..0.5]")
    with pytest.raises(CavityDataError, match=r"9 snapshot\(s\) cannot be split into 10"):
        record.time_parts(10)
    with pytest.raises(MissionError, match=r"plan.split_windows = 10: the planning record .* "
                                           r"holds 9 snapshot\(s\)"):
        resolve(tiny_split(**window, **{"plan.split_windows": 10}))
    for combine in ("worst", "switching"):
        with pytest.raises(MissionError,
                           match=f"combine = '{combine}' needs several planning records"):
            tiny_split(**window, **{"plan.combine": combine})
    with pytest.raises(MissionError, match="regime_days is how long a regime of combine = "
                                           "'switching' lasts: it does not apply with combine "
                                           "= 'worst'"):
        tiny_split(**window, **{"plan.combine": "worst", "plan.split_windows": 2,
                                "plan.regime_days": 2.0})
    with pytest.raises(MissionError, match="weights weigh pooled samples"):
        tiny_split(**{"plan.window_days": [[0.0, 0.5], [0.75, 1.0]], "plan.weights": [1, 2],
                      "plan.combine": "worst", "experiment.release_window_days": [1.0, 2.0]})
