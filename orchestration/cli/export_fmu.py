"""``flexarm export-fmu``: a paper case packed as one closed-loop FMU (`flexarm.orchestration.interop.container`)."""
from __future__ import annotations

from flexarm.orchestration.cli.case_options import add_case_options, exported_scenario
from flexarm.orchestration.cli.exit_codes import EXIT_OK
from flexarm.orchestration.cosim.stepwise import STEPWISE_MASTERS
from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.engines.scenarios import DEFAULT_MASTER
from flexarm.orchestration.interop.container import write_container_fmu


def _export(args) -> int:
    scenario = exported_scenario(args, master=args.master)
    path = write_container_fmu(scenario, find_fmus(args.fmus), args.out)
    print(f"{scenario.name}: wrote {path} (master {scenario.master}, internal step {scenario.step:g} s)")
    return EXIT_OK


def add_subcommand(subparsers) -> None:
    """Register ``flexarm export-fmu`` on the CLI's subparsers; the handler is ``args.handler(args)``."""
    parser = subparsers.add_parser(
        "export-fmu", help="pack a paper case into one closed-loop FMU",
        description="Pack one of the paper's cases (trajectory, controller and plant FMUs, connections, start "
                    "values) into one FMI 2.0 co-simulation FMU that runs this project's master over them; "
                    "`fmpy simulate` runs it. It takes any communication step: inside, the master steps at "
                    "--step and lands exactly on the host's communication points.")
    add_case_options(parser, step_help="internal step of the loop's master, s (default 1e-4)",
                     out_help="the .fmu file to write")
    parser.add_argument("--master", choices=STEPWISE_MASTERS, default=DEFAULT_MASTER,
                        help=f"the master run inside the FMU (default {DEFAULT_MASTER})")
    parser.set_defaults(handler=_export)
