"""The installed version of icenav."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("icenav")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"
