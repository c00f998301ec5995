"""``flexarm bench``: the timings of `flexarm.orchestration.studies.bench`."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flexarm.orchestration.cli.exit_codes import EXIT_OK
from flexarm.orchestration.engines.runner import write_json
from flexarm.orchestration.studies import bench
from flexarm.orchestration.studies.bench import FULL, QUICK, format_report, run_bench


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    """Register ``flexarm bench``; its handler is ``args.handler``."""
    parser = subparsers.add_parser("bench", help="time the engines, the master and the right-hand sides",
                                   description=bench.__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the report as JSON")
    parser.add_argument("--quick", action="store_true", help="short runs, one repeat (seconds, for CI)")
    parser.add_argument("--reproduce", action="store_true", help="also time `flexarm reproduce`")
    parser.add_argument("--sweep-spec", type=Path, metavar="SPEC", help="also time `flexarm sweep SPEC` with 2 "
                        "workers (e.g. examples/sweeps/stability_map.toml, minutes)")
    parser.add_argument("--sweep", action="store_true", help="also measure sweep throughput with 1 and 2 workers")
    parser.add_argument("--long", action="store_true", help="also run the long runs: 1000 s of each paper "
                        "scenario, energy of the free undamped arm over 1000 s with the plant's default and with tight "
                        "integrator tolerances (minutes)")
    parser.add_argument("--fmus", type=Path, help="directory of <model>.fmu files to use instead of building them")
    parser.set_defaults(handler=bench_command)
    return parser


def bench_command(args) -> int:
    settings = QUICK if args.quick else FULL
    report = run_bench(settings, args.fmus, reproduce=args.reproduce, long=args.long, sweep=args.sweep,
                       sweep_spec=args.sweep_spec,
                       say=lambda line: print(f"bench: {line}", file=sys.stderr, flush=True))
    print(format_report(report))
    if args.json is not None:
        write_json(args.json, report)
        print(f"wrote {args.json}")
    return EXIT_OK
