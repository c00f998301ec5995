"""``flexarm masters``: every master against the monolithic engine on the implicit master's accuracy
targets (`flexarm.orchestration.studies.master_comparison`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from flexarm.orchestration.cli.exit_codes import EXIT_OK
from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.studies import master_comparison
from flexarm.orchestration.studies.master_comparison import TARGETS, compare_masters


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    """Register ``masters`` on the ``flexarm`` subparsers; its handler is ``args.handler``."""
    parser = subparsers.add_parser("masters", help="compare the co-simulation masters with the monolithic engine",
                                   description=master_comparison.__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--targets", type=int, nargs="+", metavar="N", choices=[t.number for t in TARGETS],
                        help="only these targets (default: all)")
    parser.add_argument("--scale", type=float, default=1.0,
                        help="stop times and windows times this factor (default 1: the targets' own)")
    parser.add_argument("--workers", type=int, default=2, help="runs in parallel, one process each (default 2)")
    parser.add_argument("--fmus", type=Path, help="directory of <model>.fmu files to use instead of building them")
    parser.set_defaults(handler=run_command)
    return parser


def run_command(args) -> int:
    """Handler of ``flexarm masters``: prints the table (also in DIR/masters.md); exit 0 whether or not
    the targets are met (the table says which)."""
    if args.workers < 1 or not 0 < args.scale <= 1:
        raise ConfigurationError(f"--workers must be at least 1 and --scale in (0, 1], not {args.workers} and "
                                 f"{args.scale:g}")
    args.out.mkdir(parents=True, exist_ok=True)
    compare_masters(args.out, find_fmus(args.fmus), workers=args.workers, scale=args.scale, targets=args.targets)
    print((args.out / "masters.md").read_text(), end="")
    print(f"wrote {args.out / 'masters.md'} and {args.out / 'masters.csv'}")
    return EXIT_OK
