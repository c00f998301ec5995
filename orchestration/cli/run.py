"""``flexarm run``: one of the paper's cases, or the system of an SSP package."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List

from flexarm.orchestration.cli.exit_codes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from flexarm.orchestration.cosim.masters import MASTERS
from flexarm.orchestration.cosim.step_control import DEFAULT_RTOL
from flexarm.orchestration.engines.runner import ENGINES, METRICS_JSON, RESULTS_CSV, find_fmus, run_scenario
from flexarm.orchestration.engines.scenarios import (
    CASES,
    CONTROLLER_MODELS,
    DEFAULT_MASTER,
    DEFAULT_OUTPUT_INTERVAL,
    DEFAULT_STEP,
    DEFAULT_STOP_TIME,
    make_scenario,
)
from flexarm.orchestration.errors import FAILED, INTERRUPTED, ConfigurationError
from flexarm.orchestration.interop.ssp_run import run_ssp

#: Warnings printed on stderr (all of them are in metrics.json).
MAX_WARNINGS_SHOWN = 10

CSV_HELP = """\
results.csv: first column "time", then one column per recorded signal named instance.variable
(every connected output, every plant output, controller e, W_norm, V_norm, and --record); FMI
names with two indices use a semicolon, plant.delta[1;2] for plant.delta[1,2]. Readable with
fmpy.util.read_csv. metrics.json: run settings, status, t_end, message, the metrics of
flexarm.orchestration.engines.metrics and, with --step-control, its statistics (step_control)."""


def add_subcommand(commands) -> argparse.ArgumentParser:
    """Register ``flexarm run``; its handler is ``args.handler``."""
    run = commands.add_parser("run", help="run one of the paper's cases, or an SSP package", epilog=CSV_HELP,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("--case", type=int, choices=sorted(CASES),
                     help="1: no payload, damping 0.2; 2: payload, damping 0.6 (needed unless --ssp)")
    run.add_argument("--controller", choices=sorted(CONTROLLER_MODELS),
                     help="proposed: eq. (8); lewis: extended Lewis controller, eq. (11) (needed unless --ssp)")
    run.add_argument("--ssp", type=Path, metavar="FILE.ssp",
                     help="run the system of an SSP 1.0 package (e.g. from flexarm export-ssp) instead of a case; "
                          "stop time, step, master and output interval not given are the package's")
    run.add_argument("--alpha", type=float, help="output redefinition factor (default 1)")
    run.add_argument("--stop-time", type=float, help=f"s (default {DEFAULT_STOP_TIME:g})")
    run.add_argument("--step", type=float, help=f"communication step, s (default {DEFAULT_STEP:g})")
    run.add_argument("--output-interval", type=float,
                     help=f"time between written rows, a whole number of steps (default {DEFAULT_OUTPUT_INTERVAL:g} "
                          f"s when it is one, else every step)")
    run.add_argument("--step-control", nargs="?", type=float, const=DEFAULT_RTOL, metavar="RTOL",
                     help=f"vary the communication step, --step the largest: halve it when an FMU discards a "
                          f"step or a step-doubling comparison of the plant's outputs exceeds RTOL (default "
                          f"{DEFAULT_RTOL:g}), double it again when safe")
    run.add_argument("--master", choices=MASTERS, help=f"(default {DEFAULT_MASTER})")
    run.add_argument("--engine", choices=ENGINES, default="cosim", help="(default cosim)")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                     help="start value of a parameter, e.g. plant.m_p=0.02 (repeatable)")
    run.add_argument("--record", action="append", default=[], metavar="NAME",
                     help="also record instance.variable, e.g. plant.tip_x or plant.delta (repeatable)")
    run.add_argument("--fmus", type=Path, help="directory of <model>.fmu files (FMI 2.0 or 3.0, mixed as they "
                     "come) to use instead of building them")
    run.add_argument("--fmi-version", choices=("2", "3"), default="2",
                     help="FMI version of the project's FMUs built and run when --fmus is not given (default 2)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--out", type=Path, required=True, help="output directory")

    run.set_defaults(handler=run_command)
    return run


def _overrides(items: List[str]):
    pairs = []
    for item in items:
        name, equals, value = item.partition("=")
        if not equals or not name.strip() or not value.strip():
            raise ConfigurationError(f"--set {item}: expected NAME=VALUE, e.g. plant.m_p=0.02")
        pairs.append((name.strip(), value.strip()))
    return tuple(pairs)


def run_command(args) -> int:
    if args.ssp is not None:
        label, metrics = _run_package(args)
    else:
        label, metrics = _run_case(args)
    for warning in metrics["warnings"][:MAX_WARNINGS_SHOWN]:
        print(f"flexarm: warning: {warning}", file=sys.stderr)
    summary = f"{label}: {metrics['status']} at t={metrics['t_end']:g} s"
    print(summary + (f": {metrics['message']}" if metrics["message"] else ""))
    print(f"wrote {args.out / RESULTS_CSV} and {args.out / METRICS_JSON}")
    return {FAILED: EXIT_FAILED, INTERRUPTED: EXIT_INTERRUPTED}.get(metrics["status"], EXIT_OK)


def _run_case(args):
    if args.case is None or args.controller is None:
        raise ConfigurationError("give --case and --controller, or --ssp FILE.ssp")
    given = dict(stop_time=args.stop_time, step=args.step, master=args.master)
    scenario = make_scenario(args.case, args.controller, args.alpha, output_interval=args.output_interval,
                             engine=args.engine, overrides=_overrides(args.overrides), record=tuple(args.record),
                             step_tolerance=args.step_control,
                             **{name: value for name, value in given.items() if value is not None})
    return scenario.name, run_scenario(scenario, args.out, fmus=find_fmus(args.fmus, args.fmi_version), quiet=args.quiet)


def _run_package(args):
    not_applying = [option for option, value in (("--case", args.case), ("--controller", args.controller),
                                                 ("--alpha", args.alpha), ("--fmus", args.fmus))
                    if value is not None]
    if args.engine != "cosim":
        not_applying.append("--engine")
    if not_applying:
        raise ConfigurationError(f"--ssp runs the package's FMUs and start values with the co-simulation master; "
                                 f"{', '.join(not_applying)} cannot be used with it (change start values with --set)")
    metrics = run_ssp(args.ssp, args.out, stop_time=args.stop_time, step=args.step, master_name=args.master,
                      output_interval=args.output_interval, step_tolerance=args.step_control,
                      overrides=_overrides(args.overrides), record=args.record, quiet=args.quiet)
    return args.ssp.stem, metrics
