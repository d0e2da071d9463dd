"""The pre-flight estimate: what it counts, against what planning then builds."""

from __future__ import annotations

import json

from support import TINY_DOCUMENT

from icenav.mission import resolve, validate
from icenav.planning.mdp import GuidanceMDP
from icenav.planning.solve import plan


def tiny(**planner) -> object:
    document = json.loads(json.dumps(TINY_DOCUMENT))
    document.setdefault("planner", {}).update(planner)
    return resolve(validate(document), "solve")


def test_the_estimate_counts_pooled_samples_and_risk_rows():
    base, pooled, risky = tiny(), tiny(pool_radius_strides=1), tiny(risk_level=0.5)
    assert pooled.estimate.samples == 9 * base.estimate.samples
    assert risky.estimate.samples == base.estimate.samples
    assert risky.estimate.memory["planning"] > base.estimate.memory["planning"]
    # against the model planning builds: the samples are those it has, the states an upper
    # bound (the estimate adds a node per wet cell, for lattices coarser than the grid)
    for resolved in (base, pooled):
        m = resolved.mission
        made = plan(resolved.model, resolved.lattice, m.planner, m.vehicle, progress=False)
        mdp = GuidanceMDP.build(resolved.lattice, resolved.model.geometry,
                                made.flow_statistics, m.planner, m.vehicle)
        assert mdp.n_samples == resolved.estimate.samples
        assert 1.0 <= resolved.estimate.states / resolved.lattice.n_states <= 3.0
