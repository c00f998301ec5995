"""The options shared by ``flexarm export-ssp`` and ``flexarm export-fmu``: which paper case to pack,
its stop time and step, the FMU files, the output file."""
from __future__ import annotations

import argparse
from pathlib import Path

from flexarm.orchestration.engines.scenarios import CASES, CONTROLLER_MODELS, Scenario, make_scenario


def add_case_options(parser: argparse.ArgumentParser, step_help: str, out_help: str) -> None:
    parser.add_argument("--case", type=int, choices=sorted(CASES), required=True)
    parser.add_argument("--controller", choices=sorted(CONTROLLER_MODELS), required=True)
    parser.add_argument("--alpha", type=float, help="output redefinition factor (default: the case's first)")
    parser.add_argument("--stop-time", type=float, help="stop time of the DefaultExperiment, s (default 20)")
    parser.add_argument("--step", type=float, help=step_help)
    parser.add_argument("--fmus", type=Path, help="directory of <model>.fmu files to pack instead of building them")
    parser.add_argument("--out", type=Path, required=True, help=out_help)


def exported_scenario(args: argparse.Namespace, **options) -> Scenario:
    """The scenario the options name, with `options` (other fields of the scenario); stop time and
    step not given are the scenario's defaults."""
    given = {key: value for key, value in (("stop_time", args.stop_time), ("step", args.step)) if value is not None}
    return make_scenario(args.case, args.controller, args.alpha, **given, **options)
