"""The built-in policies by name (``icenav.config.POLICY_NAMES``), built from a solved policy."""

from __future__ import annotations

from icenav.config import ExperimentConfig, LocalisationConfig, VehicleConfig
from icenav.guidance.base import Controller, PolicyLookup
from icenav.guidance.baselines import DepthFraction, Drift
from icenav.guidance.mdp import MDPController
from icenav.guidance.qmdp import QMDPController
from icenav.ocean.geometry import Geometry


def build_controller(name: str, policy: PolicyLookup, geometry: Geometry,
                     experiment: ExperimentConfig, vehicle: VehicleConfig,
                     localisation: LocalisationConfig) -> Controller:
    """The controller of policy ``name``: ``uncontrolled``, ``depth_fraction`` (at
    ``experiment.depth_fraction``), ``mdp`` or ``qmdp`` (its belief from ``localisation``)."""
    if name == "uncontrolled":
        return Drift()
    if name == "depth_fraction":
        return DepthFraction(geometry, experiment.depth_fraction)
    if name == "mdp":
        return MDPController(policy)
    if name == "qmdp":
        return QMDPController(policy, geometry, localisation,
                              depth_rating_m=vehicle.depth_rating_m)
    raise ValueError(f"unknown policy {name!r}; allowed: uncontrolled, depth_fraction, mdp, qmdp")
