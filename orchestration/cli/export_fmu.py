"""``flexarm export-fmu``: a paper case packed as one closed-loop FMU (`flexarm.orchestration.interop.container`)."""
from __future__ import annotations

from flexarm.orchestration.cli.case_options import add_case_options, exported_scenario
from flexarm.orchestration.cli.exit_codes import EXIT_OK
from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.interop.container import power_of_two_step, write_container_fmu


def _export(args) -> int:
    scenario = exported_scenario(args)
    path = write_container_fmu(scenario, find_fmus(args.fmus), args.out)
    print(f"{scenario.name}: wrote {path} (internal step {power_of_two_step(scenario.step):g} s)")
    return EXIT_OK


def add_subcommand(subparsers) -> None:
    """Register ``flexarm export-fmu`` on the CLI's subparsers; the handler is ``args.handler(args)``."""
    parser = subparsers.add_parser(
        "export-fmu", help="pack a paper case into one closed-loop FMU",
        description="Pack one of the paper's cases (trajectory, controller and plant FMUs, connections, start "
                    "values) into one FMI 2.0 co-simulation FMU built on fmpy's container; `fmpy simulate` "
                    "runs it. Its internal step is the communication step rounded down to a power of two.")
    add_case_options(parser, step_help="communication step of the loop, s (default 1e-4)", out_help="the .fmu file to write")
    parser.set_defaults(handler=_export)
