"""QMDP over the vehicle's own particle belief and the belief lookahead in the whole
experiment: flown with the paper's Gaussian fixes and with the acoustic model (sources along
the ice front), their rows in the results, the sensing counters in their diagnostics, the same
numbers on a rerun; acoustic sources that cannot work refused before anything runs."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from support import TINY_DOCUMENT

from icenav.app import run
from icenav.config import Mission
from icenav.errors import MissionError
from icenav.mission import resolve
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity


def tiny(**localisation) -> Mission:
    document = copy.deepcopy(TINY_DOCUMENT)
    document["experiment"]["policies"] = ["mdp", "qmdp", "qmdp_pf", "lookahead_pf"]
    document["experiment"]["rollouts"] = 6
    document["localisation"] = {"particles": 100, "belief_points": 16, **localisation}
    return Mission.model_validate(document)


@pytest.mark.slow
@pytest.mark.parametrize("sensing", ["gaussian_fix", "acoustic"])
def test_the_particle_belief_policies_fly_in_the_experiment(tmp_path, sensing):
    results = run(tiny(sensing=sensing), tmp_path / "out", progress=False).results
    for policy in ("qmdp_pf", "lookahead_pf"):
        row = results["policies"][policy]
        assert row["n"] == 6 and 0.0 <= row["reached_fraction"] <= 1.0
        report = results["parameters"]["controller_diagnostics"][policy]
        assert report["decisions"] > 0 and report["particles"] == 100
        sensed = row["diagnostics"]
        assert sensed["sensor_model"] == sensing
        if sensing == "acoustic":  # three sources along the ice front, heard at every fix
            assert sensed["sensor_sources"] == 3 and sensed["sensor_ranges_heard"] > 0
    assert results["parameters"]["controller_diagnostics"]["lookahead_pf"][
        "lookahead_hypotheses"] == 8
    table = (tmp_path / "out" / "table.txt").read_text()
    assert "QMDP (particles)" in table and "Belief lookahead" in table
    again = run(tiny(sensing=sensing), tmp_path / "again", progress=False).results
    assert again["policies"] == results["policies"]


def test_acoustic_sources_that_cannot_work_are_refused_before_anything_runs():
    """Automatic sources need an ice front (a closed cavity has none); given sources must be
    within range of some water."""
    closed = Cavity(make_dataset(shape=(4, 6, 8), spacing=(50.0, 1000.0, 1000.0),
                                 hfac_c=np.where(np.arange(4)[:, None, None] == 0, 0.0,
                                                 np.ones((4, 6, 8))),
                                 times=np.array([0.0, 86400.0]), attrs={"icenav_cyclic": 1}))
    with pytest.raises(MissionError, match=r"localisation.acoustic.sources: not set, and "
                                           r"analytic has no ice front"):
        resolve(tiny(sensing="acoustic"), "run", cavity=closed)
    far = tiny(sensing="acoustic", acoustic={"sources": [[500e3, 0.0]], "max_range_km": 100.0})
    with pytest.raises(MissionError, match=r"no source is within max_range_km = 100 km of the "
                                           r"water of .*the nearest is 4\d\d km away"):
        resolve(far, "run")
    assert resolve(tiny(sensing="acoustic", acoustic={"sources": [[20000.0, 30000.0]]}),
                   "run").mission.senses_acoustically
