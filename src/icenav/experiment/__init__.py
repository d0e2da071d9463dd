"""The experiment: the paper's protocol of stages (plan → roll out → report) over a resolved
mission, and the stage cache that owns every cached stage."""

from icenav.experiment.fleet import FleetPlan, plan_fleet
from icenav.experiment.full_mission import FullMissionResult, fly_full_mission
from icenav.experiment.protocol import (
    ExperimentResult,
    redraw_report,
    run_experiment,
    solve_guidance,
    start_outlook,
)
from icenav.experiment.release import ReleasePlan, plan_release
from icenav.experiment.stages import PlanningStages, StageCache

__all__ = ["ExperimentResult", "FleetPlan", "FullMissionResult", "PlanningStages",
           "ReleasePlan", "StageCache", "fly_full_mission", "plan_fleet", "plan_release",
           "redraw_report", "run_experiment", "solve_guidance", "start_outlook"]
