"""The ``stochsynth`` command.

::

    stochsynth run [CASE] [--out DIR] [--json FILE] [--save-values FILE.npz] [--quiet]
    stochsynth cases
    stochsynth export CASE (--prism DIR | --storm DIR) [--max-size SIZE]
    stochsynth --version

CASE is a path to a TOML case file or the name of a shipped case (see ``stochsynth cases``);
``run`` without CASE runs the default case (the car park).  User mistakes (an invalid case
file, a missing file, ...) end with a one-line ``stochsynth: error: ...`` and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ..errors import StochsynthError, one_line
from ..workflow import (
    DEFAULT_CASE,
    export_case,
    format_summary,
    load_case,
    run_case,
    save_values,
    shipped_cases,
    write_json,
)

__all__ = ["main", "build_parser", "EXIT_USER_ERROR"]

PROG = "stochsynth"
#: Exit status of a user mistake (as argparse uses for usage errors).
EXIT_USER_ERROR = 2


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("stochsynth")
    except Exception:  # not installed: fall back to the package attribute
        from .. import __version__

        return __version__


def _add_run(subparsers) -> None:
    run = subparsers.add_parser(
        "run",
        help="synthesise a controller for a case and print a summary",
        description="Load CASE, run the pipeline (abstraction, quantification, synthesis, "
        "waypoints, simulation) and print a summary table.",
    )
    run.add_argument(
        "case",
        nargs="?",
        default=DEFAULT_CASE,
        metavar="CASE",
        help=f"case file or shipped case name (default: {DEFAULT_CASE})",
    )
    run.add_argument("--out", metavar="DIR", help="write summary.txt, report.json and plots to DIR")
    run.add_argument("--json", metavar="FILE", help="write the report as JSON to FILE")
    run.add_argument(
        "--save-values", metavar="FILE.npz", help="save the value arrays (NR, n_states, N) to FILE.npz"
    )
    run.add_argument("--quiet", action="store_true", help="print nothing but errors")
    run.add_argument("--threads", type=int, metavar="N",
                     help="BLAS threads of the hot loops (overrides [synthesis] threads of the case; "
                     "default: that, else the library's measured choice)")
    run.set_defaults(handler=_cmd_run)


def _add_cases(subparsers) -> None:
    cases = subparsers.add_parser(
        "cases",
        help="list the shipped cases",
        description="List the cases shipped with stochsynth (usable as CASE).",
    )
    cases.set_defaults(handler=_cmd_cases)


def _add_export(subparsers) -> None:
    export = subparsers.add_parser(
        "export",
        help="export a case's grid abstraction for a probabilistic model checker",
        description="Write the grid abstraction of CASE in the PRISM language, for PRISM or Storm.",
    )
    export.add_argument("case", metavar="CASE", help="case file or shipped case name")
    target = export.add_mutually_exclusive_group(required=True)
    target.add_argument("--prism", metavar="DIR", help="write PRISM files to DIR")
    target.add_argument("--storm", metavar="DIR", help="write Storm input files to DIR")
    export.add_argument("--max-size", metavar="SIZE", default=None,
                        help="refuse (before writing) an export whose files would exceed SIZE, "
                        "e.g. 2GB, 500MB, 1.5GiB or a number of bytes")
    export.set_defaults(handler=_cmd_export)


def build_parser() -> argparse.ArgumentParser:
    """The ``argparse`` parser of the ``stochsynth`` command."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Certified temporal-logic controller synthesis for linear stochastic systems "
        "(multi-layered grid + waypoint approach).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_run(subparsers)
    _add_cases(subparsers)
    _add_export(subparsers)
    return parser


def _cmd_run(args) -> int:
    case = load_case(args.case)
    report = run_case(case, out=args.out, quiet=args.quiet, threads=args.threads)
    if args.json:
        write_json(report, args.json)
    if args.save_values:
        save_values(report, args.save_values)
    if not args.quiet:
        print(format_summary(report))
    return 0


def _cmd_cases(args) -> int:
    cases = shipped_cases()
    width = max((len(c.name) for c in cases), default=0)
    for c in cases:
        marker = " (default)" if c.name == DEFAULT_CASE else ""
        print(f"{c.name.ljust(width)}  {c.description}{marker}")
    return 0


def _cmd_export(args) -> int:
    case = load_case(args.case)
    written = export_case(case, prism=args.prism, storm=args.storm, max_size=args.max_size)
    print(f"wrote {written}")
    return 0


def _os_error_message(exc: OSError) -> str:
    where = f"{exc.filename}: " if exc.filename else ""
    return f"{where}{exc.strerror or exc}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``stochsynth`` command; returns the exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` by default.
    """
    parser = build_parser()
    args = parser.parse_args(argv)  # exits 2 on usage errors, 0 on --help/--version
    try:
        return args.handler(args)
    except StochsynthError as exc:
        message = one_line(str(exc))
    except OSError as exc:
        message = _os_error_message(exc)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return EXIT_USER_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
