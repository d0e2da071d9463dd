"""``icenav sweep``: one run per value of a mission key into its own folder, the planning stages
shared through one cache where they do not depend on the key, one table and figure; at zero
localisation error QMDP flies as the MDP; bad sweeps are refused, every problem at once, before
anything runs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from support import assert_user_error, icenav, write_tiny_mission

from icenav.app import sweep
from icenav.errors import MissionError
from icenav.report.sweep import figure_sweep, format_sweep, sweep_rows

SIGMAS = ("localisation.sigma_x_m", "localisation.sigma_y_m")
COMPARED = ("n", "counts", "reached_fraction", "reached_ci95", "median_time_h",
            "mean_energy_kj")


@pytest.mark.slow
def test_a_localisation_sweep_shares_the_planning_stages(tmp_path):
    mission = write_tiny_mission(tmp_path)
    mission.write_text(mission.read_text().replace('"uncontrolled", "depth_fraction", ', ""))
    out = tmp_path / "sweep"
    result = sweep(SIGMAS, ["0", "3000"], out, config=mission, progress=False,
                   overrides={"experiment.horizon_days": 45.0, "experiment.rollouts": 6})
    assert result.runs == ("sigma_x_m,sigma_y_m=0", "sigma_x_m,sigma_y_m=3000")
    first, second = (json.loads((out / run / "results.json").read_text())
                     for run in result.runs)
    assert first["parameters"]["stages_from_cache"] == {"flow_statistics": False,
                                                        "policy": False}
    assert second["parameters"]["stages_from_cache"] == {"flow_statistics": True,
                                                         "policy": True}
    assert (out / result.runs[1] / "cache").resolve() == (out / "cache").resolve()
    exact = first["policies"]
    assert exact["mdp"]["reached_fraction"] > 0  # some vehicles arrive in 45 days
    assert {k: exact["qmdp"][k] for k in COMPARED} == {k: exact["mdp"][k] for k in COMPARED}
    assert exact["qmdp"]["estimate_error_m"]["median"] == 0.0
    assert second["policies"]["qmdp"]["estimate_error_m"]["median"] > 1000.0
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [(r["value"], r["policy"]) for r in rows] == [
        ("0", "mdp"), ("0", "qmdp"), ("3000", "mdp"), ("3000", "qmdp")]
    assert float(rows[3]["reached_fraction"]) == second["policies"]["qmdp"]["reached_fraction"]
    document = json.loads((out / "sweep.json").read_text())
    assert document["keys"] == list(SIGMAS)
    assert [p["value"] for p in document["points"]] == [0, 3000]
    assert (out / "sweep.png").stat().st_size > 10_000
    assert not (out / "INCOMPLETE").exists()
    listed = json.loads((out / "provenance.json").read_text())["outputs"]
    assert {"sweep.txt", "sweep.csv", "sweep.json", "sweep.png"} <= set(listed)
    assert result.table_text == (out / "sweep.txt").read_text()


def test_bad_sweeps_are_refused_before_anything_runs(tmp_path):
    mission = write_tiny_mission(tmp_path)
    out = tmp_path / "never"
    with pytest.raises(MissionError) as caught:
        sweep(("experiment.rollouts", "planner.no_such_key"), ["4", "4", "-1"], out,
              config=mission, sets=["experiment.rollouts=8"], progress=False)
    text = str(caught.value)
    assert "experiment.rollouts: swept, so it cannot also be set" in text
    assert "value 4: given twice" in text
    assert "no_such_key" in text
    assert "= -1:" in text and "experiment.rollouts" in text
    assert not out.exists()


def test_the_sweep_command_names_a_bad_key(tmp_path):
    write_tiny_mission(tmp_path)
    result = icenav("sweep", "localisation.sigma_m", "0", "500", "--config", "tiny.toml",
                    "--out", "sweep", cwd=tmp_path)
    assert_user_error(result, "localisation.sigma_m")
    assert not (tmp_path / "sweep").exists()


def summary(reached: int, n: int, low: float, high: float) -> dict:
    return {"n": n, "counts": {"reached": reached}, "reached_fraction": reached / n,
            "reached_ci95": [low, high], "median_time_h": 100.0, "swept_fraction": 0.0,
            "grounded_fraction": 0.0, "timeout_fraction": 1 - reached / n,
            "estimate_error_m": None}


def test_sweep_table_and_figure_by_hand():
    points = [("paper", {"mdp": summary(9, 10, 0.6, 0.98)}),
              ("acoustic", {"mdp": summary(5, 10, 0.24, 0.76)})]
    text = format_sweep(["localisation.sensing"], points)
    assert text.splitlines()[2].split() == ['"paper"', "90.0%", "(60.0–98.0)"]
    assert sweep_rows(points)[1]["reached"] == 5
    fig = figure_sweep(["localisation.sensing"], points)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ['"paper"', '"acoustic"']
    (line,) = ax.get_lines()
    np.testing.assert_allclose(line.get_ydata(), [90.0, 50.0])
