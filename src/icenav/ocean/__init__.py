"""Cavity model: C-grid, navigable geometry, time-varying flow, readers and the synthetic cavity."""

from icenav.ocean.cavity import Cavity
from icenav.ocean.geometry import Geometry
from icenav.errors import CavityDataError
from icenav.ocean.grid import CGrid

__all__ = ["Cavity", "CavityDataError", "CGrid", "Geometry"]
