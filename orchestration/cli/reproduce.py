"""``flexarm reproduce``: every case of the paper's section 5 (`flexarm.orchestration.studies.reproduce`)."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from flexarm.orchestration.cli.exit_codes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.engines.scenarios import DEFAULT_STEP, DEFAULT_STOP_TIME
from flexarm.orchestration.errors import FAILED, INTERRUPTED, NOT_RUN, ConfigurationError
from flexarm.orchestration.studies.reproduce import CLI_DESCRIPTION, REPORT_MD, reproduce


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    """Register ``reproduce`` on the ``flexarm`` subparsers; its handler is ``args.handler``."""
    parser = subparsers.add_parser("reproduce", help="run every case of the paper's section 5, draw Figs. 2-9 "
                                   "and write a report", description=CLI_DESCRIPTION)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--stop-time", type=float, default=DEFAULT_STOP_TIME,
                        help=f"s (default {DEFAULT_STOP_TIME:g}, the paper's)")
    parser.add_argument("--step", type=float, default=DEFAULT_STEP,
                        help=f"communication step, s (default {DEFAULT_STEP:g})")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="runs in parallel, one process each (default: the number of CPUs)")
    parser.add_argument("--fmus", type=Path, help="directory of <model>.fmu files to use instead of building them")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--reuse", action="store_true",
                        help="run nothing: rebuild the evidence, figures, metrics.json and report.md from the runs "
                             "already in --out (made with the same --stop-time and --step)")
    parser.set_defaults(handler=run_command)
    return parser


def run_command(args) -> int:
    """Handler of ``flexarm reproduce``. Exit code (those of `cli`): 0 when every run completed or
    diverged, 1 when one failed, 130 when interrupted (what was computed is written);
    ConfigurationError propagates to the caller."""
    if args.workers < 1:
        raise ConfigurationError(f"--workers must be at least 1, not {args.workers}")
    if args.reuse and args.fmus:
        raise ConfigurationError("--reuse runs nothing, so it takes no --fmus")
    summary = reproduce(args.out, None if args.reuse else find_fmus(args.fmus), stop_time=args.stop_time,
                        step=args.step, workers=args.workers, quiet=args.quiet)
    statuses = {entry["status"] for entry in summary["scenarios"]}
    for claim in summary["claims"]:
        reference = (f" (on the reference runs: {claim['reference_verdict']})"
                     if claim["reference_runs"] != claim["runs"] else "")
        print(f"claim {claim['number']}: {claim['verdict']}{reference} - {claim['paper']}")
    print(f"wrote {args.out / REPORT_MD}")
    if INTERRUPTED in statuses or NOT_RUN in statuses:
        return EXIT_INTERRUPTED
    return EXIT_FAILED if FAILED in statuses else EXIT_OK
