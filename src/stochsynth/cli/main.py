"""The ``stochsynth`` command.

::

    stochsynth run [CASE] [--out DIR] [--json FILE] [--save-values FILE.npz] [--save-controller FILE] [--quiet]
    stochsynth cases
    stochsynth export CASE (--prism DIR | --storm DIR) [--max-size SIZE]
    stochsynth simulate FILE --x0 X [X ...] [--runs N] [--horizon H] [--seed S]
    stochsynth verify FILE
    stochsynth table FILE [--csv FILE] [--c-header FILE]
    stochsynth --version

CASE is a path to a TOML case file or the name of a shipped case (see ``stochsynth cases``);
``run`` without CASE runs the default case (the car park).  FILE of ``simulate``, ``verify`` and
``table`` is a controller file written by ``run --save-controller``.  User mistakes (an invalid
case file, a missing or damaged file, ...) end with a one-line ``stochsynth: error: ...`` and
exit status 2; a ``verify`` that fails exits with status 1.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ..controller import verify_controller, write_policy_table
from ..errors import InvalidValueError, StochsynthError, one_line
from ..export import ExportLimits
from ..workflow import (
    DEFAULT_CASE,
    export_case,
    format_summary,
    load_case,
    run_case,
    save_values,
    shipped_cases,
    simulate_controller,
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
    run.add_argument("--save-controller", metavar="FILE",
                     help="write the controller (policy, relation, certified values) to one file: "
                     "stochsynth simulate / verify / table read it, stochsynth.load_controller loads it")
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


def _add_controller_commands(subparsers) -> None:
    sim = subparsers.add_parser("simulate", help="Monte Carlo of a saved controller from x0",
                                description="Load a controller file and run its closed loop from X0.")
    sim.add_argument("file", metavar="FILE", help="controller file (run --save-controller)")
    sim.add_argument("--x0", type=float, nargs="+", required=True, metavar="X", help="initial state")
    sim.add_argument("--runs", type=int, default=1000, metavar="N", help="runs (default 1000)")
    sim.add_argument("--horizon", type=int, default=None, metavar="H",
                     help="steps (default: the stored horizon, else 1000)")
    sim.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the noise (default 0)")
    sim.set_defaults(handler=_cmd_simulate)
    verify = subparsers.add_parser("verify", help="re-evaluate a saved controller on a rebuilt abstraction",
                                   description="Rebuild the abstraction and the relation from a controller file, "
                                   "evaluate the stored policy and compare with the stored certified values.")
    verify.add_argument("file", metavar="FILE", help="controller file")
    verify.set_defaults(handler=_cmd_verify)
    table = subparsers.add_parser("table", help="write a saved stationary grid policy as a plain table",
                                  description="Write the policy table of a controller file as CSV and/or a C "
                                  "header with the grid, the DFA, the regions and a step function.")
    table.add_argument("file", metavar="FILE", help="controller file")
    table.add_argument("--csv", metavar="FILE", help="CSV: one row per (DFA state, cell)")
    table.add_argument("--c-header", metavar="FILE", help="C header with the tables and stochsynth_step()")
    table.set_defaults(handler=_cmd_table)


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
    _add_controller_commands(subparsers)
    return parser


def _cmd_run(args) -> int:
    case = load_case(args.case)
    report = run_case(case, out=args.out, quiet=args.quiet, threads=args.threads)
    if args.json:
        write_json(report, args.json)
    if args.save_values:
        save_values(report, args.save_values)
    if args.save_controller:
        assert report.result is not None  # run_case sets it
        report.result.save(args.save_controller)
    if not args.quiet:
        print(format_summary(report))
        if args.save_controller:
            print(f"wrote the controller to {args.save_controller}")
    return 0


def _cmd_simulate(args) -> int:
    print(simulate_controller(args.file, args.x0, runs=args.runs, horizon=args.horizon, seed=args.seed))
    return 0


def _cmd_verify(args) -> int:
    report = verify_controller(args.file)
    print(report)
    return 0 if report.passed else 1


def _cmd_table(args) -> int:
    if not args.csv and not args.c_header:
        raise InvalidValueError("table needs --csv FILE and/or --c-header FILE")
    for path in write_policy_table(args.file, csv=args.csv, c_header=args.c_header):
        print(f"wrote {path}")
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
    written = export_case(case, prism=args.prism, storm=args.storm, limits=ExportLimits(max_size=args.max_size))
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
