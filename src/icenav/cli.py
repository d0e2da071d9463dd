"""The ``icenav`` command line: parses arguments and calls the library (no science here).

Exit codes: 0 success, 2 bad input (data, parameters, paths), 1 internal error.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from pydantic import ValidationError

from icenav import __version__

log = logging.getLogger("icenav")

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT = 0, 1, 2


class UsageError(ValueError):
    """A command-line value that cannot be used (bad input, exit code 2)."""


def _floats(text: str, counts: tuple[int, ...], option: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if len(values) not in counts:
        allowed = " or ".join(str(c) for c in counts)
        raise UsageError(f"{option}: expected {allowed} comma-separated numbers, got {len(values)}")
    return values


def _add_data_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", metavar="PATH", type=Path,
                   help="MITgcm output folder (.data/.meta), or a NetCDF (.nc) / Zarr (.zarr) "
                        "cavity file; default: the built-in synthetic Pine-Island-like cavity")
    p.add_argument("--delta-t", metavar="SECONDS", type=float,
                   help="MITgcm model time step, to turn iteration numbers into times "
                        "(default: deltaT from the folder's `data` namelist)")
    p.add_argument("--cyclic", action="store_true",
                   help="treat the record as periodic (loop a record shorter than the horizon)")


def _load_cavity(path: Path | None, delta_t: float | None, cyclic: bool):
    """The cavity at ``path`` (default: the built-in one, which is cyclic by construction);
    ``cyclic`` forces a periodic record, otherwise the source decides."""
    if path is None:
        from icenav.ocean.synthetic import synthetic_cavity

        return synthetic_cavity()
    from icenav.ocean.files import open_any

    return open_any(path, delta_t=delta_t, cyclic=True if cyclic else None)


# ------------------------------------------------------------------------ commands
def cmd_inspect(args: argparse.Namespace) -> int:
    from icenav.ocean.summary import describe, format_summary

    cavity = _load_cavity(args.path, args.delta_t, args.cyclic)
    info = describe(cavity)
    print(json.dumps(info, indent=2) if args.json else format_summary(info))
    return EXIT_OK


def _experiment_inputs(args: argparse.Namespace) -> dict:
    from icenav.config import ExperimentConfig

    experiment_fields: dict = {}
    for name in ("rollouts", "seed", "horizon_days"):
        value = getattr(args, name, None)
        if value is not None:
            experiment_fields[name] = value
    if getattr(args, "cyclic", False):
        experiment_fields["cyclic"] = True
    return {
        "experiment": ExperimentConfig(**experiment_fields),
        "start": _floats(args.start, (3,), "--start") if getattr(args, "start", None) else None,
        "target": (_floats(args.target, (4, 6), "--target")
                   if getattr(args, "target", None) else None),
    }


def cmd_solve(args: argparse.Namespace) -> int:
    from icenav.experiment import solve_guidance

    cavity = _load_cavity(args.data, args.delta_t, args.cyclic)
    inputs = _experiment_inputs(args)
    summary = solve_guidance(cavity, out_dir=args.out, target=inputs["target"],
                             progress=not args.quiet)
    print(summary)
    return EXIT_OK


def cmd_run(args: argparse.Namespace) -> int:
    from icenav.experiment import run_experiment

    cavity = _load_cavity(args.data, args.delta_t, args.cyclic)
    inputs = _experiment_inputs(args)
    result = run_experiment(cavity, out_dir=args.out, experiment=inputs["experiment"],
                            start=inputs["start"], target=inputs["target"],
                            progress=not args.quiet)
    print(result.table_text)
    print(f"\nOutputs written to {args.out}")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from icenav.experiment import redraw_report

    print(redraw_report(args.out_dir))
    return EXIT_OK


# ------------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="icenav",
        description="Guidance of buoyancy-controlled vehicles under ice shelves using ocean "
                    "currents (stochastic MDP + QMDP, Rossi et al.).",
    )
    parser.add_argument("--version", action="version", version=f"icenav {__version__}")
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("-q", "--quiet", action="store_true", help="only results and errors")
    verbosity.add_argument("-v", "--verbose", action="store_true", help="more detail")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("inspect", help="summarise a cavity (grid, geometry, record, speeds)")
    p.add_argument("path", nargs="?", type=Path,
                   help="MITgcm folder or .nc/.zarr file (default: the built-in cavity)")
    p.add_argument("--delta-t", metavar="SECONDS", type=float,
                   help="MITgcm model time step (default: deltaT from the `data` namelist)")
    p.add_argument("--cyclic", action="store_true", help="treat the record as periodic")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("solve", help="build and solve the guidance MDP, write the policy store")
    _add_data_options(p)
    p.add_argument("--out", type=Path, default=Path("icenav-output"), metavar="DIR",
                   help="output folder (default: icenav-output)")
    p.add_argument("--target", metavar="XMIN,XMAX,YMIN,YMAX[,ZMIN,ZMAX]",
                   help="end region in the dataset's horizontal coordinates (degrees on a "
                        "spherical grid, metres on a Cartesian one), z in m negative down "
                        "(default: the grounding zone)")
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("run", help="the paper's Monte Carlo guidance experiment (main job)")
    _add_data_options(p)
    p.add_argument("--out", type=Path, default=Path("icenav-output"), metavar="DIR",
                   help="output folder (default: icenav-output)")
    p.add_argument("--rollouts", type=int, metavar="N", help="vehicles per policy (default 500)")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--horizon-days", type=float, metavar="D", help="time limit (default 90)")
    p.add_argument("--start", metavar="X,Y,Z",
                   help="release point in the dataset's horizontal coordinates, z in m "
                        "(default: the strongest inflow at the ice front)")
    p.add_argument("--target", metavar="XMIN,XMAX,YMIN,YMAX[,ZMIN,ZMAX]",
                   help="end region (default: the grounding zone)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("report", help="re-draw the table and figures of a finished run")
    p.add_argument("out_dir", type=Path, metavar="DIR", help="output folder of `icenav run`")
    p.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``icenav`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else (logging.DEBUG if args.verbose else logging.INFO),
        format="%(message)s",
    )
    from icenav.ocean.grid import CavityDataError

    try:
        return args.func(args)
    except (CavityDataError, UsageError, ValidationError, FileNotFoundError,
            NotADirectoryError, ValueError) as error:
        print(f"icenav: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("icenav: interrupted; finished stages are cached, rerun to resume", file=sys.stderr)
        return 130
    except Exception:  # internal error: show the traceback, exit 1
        log.exception("icenav: internal error")
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
