"""icenav: stochastic guidance of buoyancy-controlled vehicles under ice shelves.

Plans depth commands for a vehicle that can only change its depth and rides the ocean currents
of an ice-shelf cavity, following Rossi et al. (JPL), "Stochastic Guidance of Buoyancy
Controlled Vehicles under Ice Shelves using Ocean Currents".
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("icenav")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"
