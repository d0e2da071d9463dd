"""Cavity model: C-grid, navigable geometry, time-varying flow, data sources (MITgcm, NetCDF,
Zarr, the built-in synthetic cavity), end regions and ice-front inflow."""

from icenav.ocean.cavity import Cavity
from icenav.ocean.geometry import Geometry
from icenav.ocean.grid import CGrid
from icenav.ocean.sources import open_source

__all__ = ["CGrid", "Cavity", "Geometry", "open_source"]
