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

from pathlib import Path

from icenav import _kernel_cache
from icenav._lazy import lazy_exports
from icenav._version import __version__ as __version__

_kernel_cache.refresh(Path(__file__).parent)  # before any kernel is loaded from numba's cache

#: Public name -> the module that defines it. The names load on first use (PEP 562), so that
#: ``import icenav.config`` or ``icenav --help`` does not load numba, dask and the whole
#: package.
_PUBLIC = {
    **dict.fromkeys(("DataConfig", "EndRegionConfig", "ExperimentConfig", "LocalisationConfig",
                     "Mission", "PlannerConfig", "StartConfig", "SyntheticConfig",
                     "VehicleConfig"), "icenav.config"),
    **dict.fromkeys(("CavityDataError", "InputError", "MissionError", "OutputFolderBusy"),
                    "icenav.errors"),
    **dict.fromkeys(("ExperimentResult", "run_experiment"), "icenav.experiment"),
    **dict.fromkeys(("DepthFraction", "Drift", "MDPController", "Observation",
                     "QMDPController"), "icenav.guidance"),
    "build_controller": "icenav.guidance.registry",
    **dict.fromkeys(("ResolvedMission", "load_mission", "resolve"), "icenav.mission"),
    "Cavity": "icenav.ocean",
    "Region": "icenav.ocean.regions",
    "open_source": "icenav.ocean.sources",
    **dict.fromkeys(("Lattice", "PolicyStore", "plan"), "icenav.planning"),
    **dict.fromkeys(("GaussianFixSensor", "Outcome", "PerfectSensor", "Rollouts", "sensor_for",
                     "simulate"), "icenav.simulation"),
}

__all__ = sorted([*_PUBLIC, "__version__"])


__getattr__, __dir__ = lazy_exports(__name__, _PUBLIC, globals())
