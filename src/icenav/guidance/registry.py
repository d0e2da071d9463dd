"""The built-in policies by name (``icenav.config.POLICY_NAMES``), built from a solved policy."""

from __future__ import annotations

import numpy as np

from icenav.config import (
    PARTICLE_POLICIES,
    POLICY_NAMES,
    ExperimentConfig,
    LocalisationConfig,
    VehicleConfig,
)
from icenav.guidance.base import Controller, PolicyLookup
from icenav.guidance.baselines import DepthFraction, Drift
from icenav.guidance.frame import ModelFrameController
from icenav.guidance.lookahead import BeliefLookaheadController, next_readings
from icenav.guidance.mdp import MDPController
from icenav.guidance.particles import ParticleFilter
from icenav.guidance.qmdp import ParticleQMDPController, QMDPController
from icenav.ocean.geometry import Geometry
from icenav.ocean.grid import CGrid
from icenav.planning.flowstats import FlowStatistics


def build_controller(name: str, policy: PolicyLookup, geometry: Geometry,
                     experiment: ExperimentConfig, vehicle: VehicleConfig,
                     localisation: LocalisationConfig, *,
                     statistics: FlowStatistics | None = None, decision_period_s: float = 0.0,
                     sources_xy: np.ndarray | None = None,
                     truth_grid: CGrid | None = None) -> Controller:
    """The controller of policy ``name``: ``uncontrolled``, ``depth_fraction`` (at
    ``experiment.depth_fraction``), ``mdp``, ``qmdp`` (its belief from ``localisation``) or
    ``qmdp_pf`` (a particle belief on the planning flow ``statistics``, moved every
    ``decision_period_s``, with the acoustic sources at ``sources_xy`` (k, 2), local m of the
    planning model, when it senses acoustically) or ``lookahead_pf`` (the belief lookahead on
    that belief; ``policy`` must then be a ``PolicyStore``). It decides on the planning model's
    ``geometry``; ``truth_grid``: the grid of another record the vehicles fly in, whose
    observations it is handed carried into the model's frame (``ModelFrameController``)."""
    controller = _controller(name, policy, geometry, experiment, vehicle, localisation,
                             statistics, decision_period_s, sources_xy)
    if truth_grid is None:
        return controller
    return ModelFrameController(controller, truth_grid, geometry.grid)


def _controller(name: str, policy: PolicyLookup, geometry: Geometry,
                experiment: ExperimentConfig, vehicle: VehicleConfig,
                localisation: LocalisationConfig, statistics: FlowStatistics | None,
                decision_period_s: float, sources_xy: np.ndarray | None) -> Controller:
    if name == "uncontrolled":
        return Drift()
    if name == "depth_fraction":
        return DepthFraction(geometry, experiment.depth_fraction)
    if name == "mdp":
        return MDPController(policy, interpolate=experiment.mdp_lookup == "interpolated")
    if name == "qmdp":
        return QMDPController(policy, geometry, localisation,
                              depth_rating_m=vehicle.depth_rating_m)
    if name in PARTICLE_POLICIES:
        if statistics is None or decision_period_s <= 0:
            raise ValueError(f"{name} needs the planning flow statistics and the decision "
                             "period")
        acoustic = localisation.sensing == "acoustic"
        particles = ParticleFilter(
            statistics, geometry, decision_period_s, localisation.particles,
            process_sigma_m=localisation.process_sigma_m,
            contact_sigma_m=localisation.contact_sigma_m,
            sources_xy=sources_xy if acoustic else None)
        release = localisation.acoustic.release_sigma_m
        start = ((release, release, localisation.depth_sigma_m) if acoustic else
                 (localisation.sigma_x_m, localisation.sigma_y_m, localisation.sigma_z_m))
        common = dict(start_sigma_m=start, depth_rating_m=vehicle.depth_rating_m,
                      belief_points=localisation.belief_points)
        if name == "qmdp_pf":
            return ParticleQMDPController(policy, geometry, particles, **common)
        return BeliefLookaheadController(
            policy, geometry, particles,
            next_readings(localisation, decision_period_s, sources_xy if acoustic else None),
            hypotheses=localisation.lookahead_hypotheses, **common)
    raise ValueError(f"unknown policy {name!r}; allowed: {', '.join(POLICY_NAMES)}")
