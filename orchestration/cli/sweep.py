"""``flexarm sweep``: a parameter sweep on a Dask cluster (`flexarm.orchestration.studies.sweep`), or its plots."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flexarm.orchestration.cli.exit_codes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.studies.sweep import RUNS_CSV, load_spec, run_sweep

SWEEP_HELP = """\
Writes DIR/runs.csv (one row per run: run id, status, message, settings, swept FMU variables,
every metric of `flexarm run`), appended as runs finish, and DIR/sweep.toml (the spec); when
the runs are done, PNG figures of the metrics against the swept parameters and DIR/summary.md.
--plot DIR draws those again from the table in DIR (e.g. of an interrupted sweep).
Spec format, cluster use and FMU files: see the docstring of flexarm.orchestration.studies.sweep
(python -m pydoc flexarm.orchestration.studies.sweep) and the examples in examples/sweeps/."""


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    """Add ``sweep`` to the ``flexarm`` command's subparsers; the handler is ``args.handler(args)``."""
    parser = subparsers.add_parser("sweep", help="run a parameter sweep on a Dask cluster, or plot one",
                                   description="Run the runs of a sweep spec (TOML) on a Dask cluster.",
                                   epilog=SWEEP_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("spec", nargs="?", type=Path, metavar="SPEC", help="sweep spec (TOML)")
    parser.add_argument("--out", type=Path, metavar="DIR", help="output directory of the sweep")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="Dask scheduler to use, e.g. tcp://host:8786 (default: a local cluster)")
    parser.add_argument("--workers", type=int, metavar="N", help="worker processes of the local cluster (default: one per CPU)")
    parser.add_argument("--resume", action="store_true", help="continue the sweep in --out, skipping done runs")
    parser.add_argument("--fmus", type=Path, metavar="DIR",
                        help="directory of <model>.fmu files to use instead of building them (on a cluster: a "
                             "directory every worker reads at the same path)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="plot the sweep in DIR instead of running one")
    parser.set_defaults(handler=command)
    return parser


def command(args) -> int:
    """``flexarm sweep``: exit 0 when every run completed or diverged, 1 when some run failed
    (its row says why) or a file could not be written (no space left: the rows so far are kept, one
    line names the file), 2 when the sweep cannot start (e.g. DIR in use by another command, a spec
    that --resume would mix with the table's), 130 on Ctrl-C (rows so far are kept)."""
    if args.plot is not None:
        if args.spec is not None or args.out is not None:
            raise ConfigurationError("--plot DIR takes no SPEC and no --out")
        _write_plots(args.plot)
        return EXIT_OK
    if args.spec is None or args.out is None:
        raise ConfigurationError("flexarm sweep needs SPEC and --out DIR (or --plot DIR)")
    spec = load_spec(args.spec)
    fmus = find_fmus(args.fmus)
    try:
        report = run_sweep(spec, args.out, fmus=fmus, scheduler=args.scheduler, workers=args.workers,
                           resume=args.resume, quiet=args.quiet)
    except KeyboardInterrupt:
        print(f"flexarm: sweep interrupted; the finished runs are in {args.out / RUNS_CSV}, continue with --resume",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"{report.total} runs: {report.skipped} already done, {report.executed} run now "
          f"({report.failed} failed) in {report.wall_time_s:.0f} s; wrote {report.table}")
    _write_plots(args.out)
    return EXIT_FAILED if report.failed else EXIT_OK


def _write_plots(out_dir: Path) -> None:
    """The figures and summary of `sweep.plot` (imported here: matplotlib is needed only to plot)."""
    from flexarm.orchestration.studies.sweep.plot import plot_sweep
    for path in plot_sweep(out_dir):
        print(f"wrote {path}")
