"""Guidance policies behind one interface: uncontrolled drift, constant depth fraction, MDP and
QMDP (with its Gaussian belief). Controllers see an :class:`Observation`, never the truth."""

from icenav.guidance.base import Controller, Observation, PolicyLookup
from icenav.guidance.baselines import DepthFraction, Drift
from icenav.guidance.belief import GaussHermiteBelief
from icenav.guidance.mdp import MDPController
from icenav.guidance.qmdp import QMDPController

__all__ = ["Controller", "DepthFraction", "Drift", "GaussHermiteBelief", "MDPController",
           "Observation", "PolicyLookup", "QMDPController"]
