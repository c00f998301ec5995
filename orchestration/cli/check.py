"""``flexarm check``: conformance checks of FMU and SSP files (`flexarm.orchestration.interop.check`)."""
from __future__ import annotations

from pathlib import Path

from flexarm.orchestration.cli.exit_codes import EXIT_CONFIGURATION, EXIT_FAILED, EXIT_OK
from flexarm.orchestration.interop.check import CLOSED_LOOP_DIR, check_fmus, default_fmus, format_report, passed


def _command(args) -> int:
    paths = args.fmus or default_fmus(args.all, ("2", "3") if args.fmi_version == "all" else (args.fmi_version,))
    missing = [str(p) for p in paths if not Path(p).is_file()]
    if missing:
        print(f"flexarm check: no such file: {', '.join(missing)}")
        return EXIT_CONFIGURATION
    results = check_fmus(paths, stop_time=args.stop_time)
    print(format_report(results))
    return EXIT_OK if passed(results) else EXIT_FAILED


def add_subcommand(subparsers) -> None:
    """Register ``flexarm check`` on the CLI's subparsers; the handler is ``args.handler(args)``."""
    parser = subparsers.add_parser("check", help="check FMUs: validation, FMI rules, C host, simulation",
                                   description="Conformance checks of FMUs, one table row per FMU (see the "
                                               "flexarm.orchestration.interop.check module for what each column checks).",
                                   epilog="Exit status: 0 all checks passed (or were skipped), 1 a check failed, "
                                          "2 a file is missing.")
    parser.add_argument("fmus", nargs="*", type=Path, metavar="FILE",
                        help="FMU or SSP files, FMI 2.0 or 3.0 (default: the project's FMUs, built if needed)")
    parser.add_argument("--fmi-version", choices=("2", "3", "all"), default="all",
                        help="without FILE: check the project's FMI 2.0 FMUs, its FMI 3.0 FMUs or both (default)")
    parser.add_argument("--all", action="store_true",
                        help=f"also write the closed-loop FMU and SSP package of every case and controller into "
                             f"{CLOSED_LOOP_DIR} and check them")
    parser.add_argument("--stop-time", type=float,
                        help="simulate only up to this time, s (default: each FMU's DefaultExperiment)")
    parser.set_defaults(handler=_command)
