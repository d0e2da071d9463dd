"""Guidance policies behind one interface: uncontrolled drift, constant depth fraction, MDP and
QMDP (with the Gaussian belief and fix-error models)."""

from icenav.guidance.base import Controller, PolicyLookup, Stream, VehicleStreams
from icenav.guidance.baselines import DepthFraction, Drift
from icenav.guidance.belief import FixErrors, GaussHermiteBelief
from icenav.guidance.mdp import MDPController
from icenav.guidance.qmdp import QMDPController

__all__ = [
    "Controller", "DepthFraction", "Drift", "FixErrors", "GaussHermiteBelief", "MDPController",
    "PolicyLookup", "QMDPController", "Stream", "VehicleStreams",
]
