"""icenav: stochastic guidance of buoyancy-controlled vehicles under ice shelves.

Plans depth commands for a vehicle that can only change its depth and rides the ocean currents
of an ice-shelf cavity, following Rossi et al. (JPL), "Stochastic Guidance of Buoyancy
Controlled Vehicles under Ice Shelves using Ocean Currents". Units are SI throughout: metres,
seconds, m/s; z is negative downward.

The names a notebook needs, from data to results::

    import icenav

    mission = icenav.Mission(data=icenav.DataConfig(path="runs/pig", delta_t_s=300.0),
                             planner=icenav.PlannerConfig(stride_xy_m=2000.0))
    resolved = icenav.resolve(mission)          # opens the data, checks the mission against it
    cavity = resolved.cavity
    planned = icenav.plan(cavity, resolved.lattice, mission.planner, mission.vehicle)
    rollouts = icenav.simulate(cavity, icenav.MDPController(planned.store),
                               start_xyz=resolved.start, n=100, regions=resolved.regions,
                               vehicle=mission.vehicle, planner=mission.planner,
                               experiment=mission.experiment)
    result = icenav.run_experiment(resolved, "out")               # the paper's whole protocol

Data: :func:`open_source`, :class:`Cavity`. Missions: :class:`Mission` and its sections,
:func:`load_mission`, :func:`resolve`. Planning: :func:`plan`, :class:`Lattice`,
:class:`PolicyStore`. Guidance: :class:`Drift`, :class:`DepthFraction`, :class:`MDPController`,
:class:`QMDPController`, fed by a sensor (:class:`PerfectSensor`, :class:`GaussianFixSensor`);
:func:`build_controller` and :func:`sensor_for` give the experiment's own pair for a policy name.
Simulation: :func:`simulate`, :class:`Rollouts`, :class:`Outcome`. The experiment:
:func:`run_experiment`. Errors: :class:`InputError` and its kinds.
"""

from icenav._version import __version__
from icenav.config import (
    DataConfig,
    EndRegionConfig,
    ExperimentConfig,
    LocalisationConfig,
    Mission,
    PlannerConfig,
    StartConfig,
    SyntheticConfig,
    VehicleConfig,
)
from icenav.errors import CavityDataError, InputError, MissionError, OutputFolderBusy
from icenav.experiment import ExperimentResult, run_experiment
from icenav.guidance import DepthFraction, Drift, MDPController, Observation, QMDPController
from icenav.guidance.registry import build_controller
from icenav.mission import ResolvedMission, load_mission, resolve
from icenav.ocean import Cavity
from icenav.ocean.regions import Region
from icenav.ocean.sources import open_source
from icenav.planning import Lattice, PolicyStore, plan
from icenav.simulation import (
    GaussianFixSensor,
    Outcome,
    PerfectSensor,
    Rollouts,
    sensor_for,
    simulate,
)

__all__ = [
    "Cavity", "CavityDataError", "DataConfig", "DepthFraction", "Drift", "EndRegionConfig",
    "ExperimentConfig", "ExperimentResult", "GaussianFixSensor", "InputError", "Lattice",
    "LocalisationConfig", "MDPController", "Mission", "MissionError", "Observation", "Outcome",
    "OutputFolderBusy", "PerfectSensor", "PlannerConfig", "PolicyStore", "QMDPController",
    "Region", "ResolvedMission", "Rollouts", "StartConfig", "SyntheticConfig", "VehicleConfig",
    "__version__", "build_controller", "load_mission", "open_source", "plan", "resolve",
    "run_experiment", "sensor_for", "simulate",
]
