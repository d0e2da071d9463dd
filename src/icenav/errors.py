"""Every user-facing error of icenav: each is reported as a message and exit code 2, never a
traceback. All derive from :class:`InputError` (a ``ValueError``)."""

from __future__ import annotations

from collections.abc import Sequence


class InputError(ValueError):
    """Bad user input (mission, command-line value, data path, output folder): exit code 2."""


class MissionError(InputError):
    """A mission that cannot be run.

    Attributes:
        problems: every problem found, each naming its key path and what is allowed.
        source: what was checked (the mission file, or the defaults and command line).
    """

    def __init__(self, problems: Sequence[str], source: str = "mission"):
        self.problems = list(problems)
        self.source = source
        super().__init__(str(self))

    def __str__(self) -> str:
        if len(self.problems) == 1:
            return f"{self.source}: {self.problems[0]}"
        lines = "\n".join(f"  - {p}" for p in self.problems)
        return f"{self.source}: {len(self.problems)} problems:\n{lines}"


class OutputFolderBusy(InputError):
    """Another icenav process holds the output folder's lock."""


class CavityDataError(InputError):
    """Cavity data that cannot be used; the message names the file or variable at fault."""


class UsageError(InputError):
    """A command-line value that cannot be used."""
