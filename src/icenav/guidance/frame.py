"""A controller flown in a truth other than the model it was planned on.

The controller knows only its planning model: its map of the cavity (the model's geometry) and
its frame (the model grid's local metres). Each observation, made in the truth's local frame,
is carried into the model's frame through the dataset coordinates both share (an identity on
Cartesian grids) before the controller sees it. Where the vehicle is in the truth's water but
the model holds that place for rock (or for the open sea beyond its edge), the controller still
answers with what its model gives there (the policy of the nearest lattice state, or no command
for a depth-fraction policy); ``outside_model_water_decisions`` counts those decisions.
"""

from __future__ import annotations

import numpy as np

from icenav.guidance.base import Controller, Observation
from icenav.ocean.geometry import Geometry
from icenav.ocean.grid import CGrid
from icenav.streams import VehicleStreams


class ModelFrameController:
    """``controller`` fed observations carried from the truth's frame into its model's.

    Attributes:
        controller: the controller, built on the planning model.
        truth_grid: the grid of the flow the vehicles fly in.
        model_geometry: the planning model's geometry (its grid is the controller's frame).
        decisions: decisions of running vehicles since ``reset``.
        outside_model_water_decisions: of these, the ones at a position the model holds for
            rock, or outside its navigable domain.
    """

    def __init__(self, controller: Controller, truth_grid: CGrid, model_geometry: Geometry):
        self.controller = controller
        self.name = controller.name
        self.truth_grid = truth_grid
        self.model_geometry = model_geometry

    def reset(self, n: int, streams: VehicleStreams) -> None:
        self.controller.reset(n, streams)
        self.decisions = 0
        self.outside_model_water_decisions = 0

    def command(self, observation: Observation) -> np.ndarray:
        x, y = self.truth_grid.local_to(self.model_geometry.grid, observation.x, observation.y)
        seen = Observation(time_s=observation.time_s, x=np.asarray(x), y=np.asarray(y),
                           z=observation.z)
        live = seen.live
        self.decisions += int(live.sum())
        if live.any():
            water = self.model_geometry.navigable(seen.x[live], seen.y[live], seen.z[live])
            self.outside_model_water_decisions += int((~water).sum())
        return self.controller.command(seen)

    def diagnostics(self) -> dict[str, int | float | str]:
        """The controller's own counters, with the model-frame counts."""
        report = getattr(self.controller, "diagnostics", None)
        own = dict(report()) if callable(report) else {}
        own.setdefault("decisions", self.decisions)
        own["outside_model_water_decisions"] = self.outside_model_water_decisions
        return own
