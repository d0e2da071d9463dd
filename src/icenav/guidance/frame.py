"""A controller flown in a truth other than the model it was planned on.

The controller knows only its planning model: its map of the cavity (the model's geometry) and
its frame (the model grid's local metres). Each observation, made in the truth's local frame,
is carried into the model's frame through the dataset coordinates both share (an identity on
Cartesian grids) before the controller sees it. Where the model holds the vehicle's estimated
position for rock (or for the open sea beyond its edge), the controller answers with what its
model gives there: the policy of the nearest lattice state, or no command for a depth-fraction
policy. (The experiment counts, from the true tracks, the decisions taken where the model has
no water: ``experiment.protocol``.)
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from icenav.guidance.base import Controller, Observation
from icenav.ocean.grid import CGrid
from icenav.streams import VehicleStreams


class ModelFrameController:
    """``controller`` fed observations carried from the truth's frame into its model's.

    Attributes:
        controller: the controller, built on the planning model.
        truth_grid: the grid of the flow the vehicles fly in.
        model_grid: the planning model's grid (the controller's frame).
    """

    def __init__(self, controller: Controller, truth_grid: CGrid, model_grid: CGrid):
        self.controller = controller
        self.name = controller.name
        self.truth_grid = truth_grid
        self.model_grid = model_grid

    def __copy__(self) -> ModelFrameController:
        """Another batch's controller: a copy of the wrapped one, the same grids."""
        return ModelFrameController(copy.copy(self.controller), self.truth_grid,
                                    self.model_grid)

    def reset(self, n: int, streams: VehicleStreams) -> None:
        self.controller.reset(n, streams)

    def command(self, observation: Observation) -> np.ndarray:
        x, y = self.truth_grid.local_to(self.model_grid, observation.x, observation.y)
        readings = observation.readings
        if readings is not None:  # fixes are positions; ranges and depths need no carrying
            fix_x, fix_y = self.truth_grid.local_to(self.model_grid, readings.fix_x,
                                                    readings.fix_y)
            readings = dataclasses.replace(readings, fix_x=np.asarray(fix_x),
                                           fix_y=np.asarray(fix_y))
        return self.controller.command(dataclasses.replace(
            observation, x=np.asarray(x), y=np.asarray(y), readings=readings))

    def position_estimate(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The controller's own estimate carried back into the truth's frame (None when it
        keeps none: it steered by the observation, in the truth's frame already)."""
        own = getattr(self.controller, "position_estimate", None)
        estimate = own() if callable(own) else None
        if estimate is None:
            return None
        x, y = self.model_grid.local_to(self.truth_grid, *estimate)
        return np.asarray(x), np.asarray(y)

    def diagnostics(self) -> dict[str, int | float | str]:
        """The controller's own counters."""
        report = getattr(self.controller, "diagnostics", None)
        return dict(report()) if callable(report) else {}
