"""``flexarm export-ssp``: a paper case written as an SSP 1.0 package (`flexarm.orchestration.interop.ssp`)."""
from __future__ import annotations

from flexarm.orchestration.cli.case_options import add_case_options, exported_scenario
from flexarm.orchestration.cli.exit_codes import EXIT_OK
from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.interop.ssp import write_ssp


def _export(args) -> int:
    scenario = exported_scenario(args)
    path = write_ssp(scenario, find_fmus(args.fmus, args.fmi_version), args.out)
    print(f"{scenario.name}: wrote {path}")
    return EXIT_OK


def add_subcommand(subparsers) -> None:
    """Register ``flexarm export-ssp`` on the CLI's subparsers; the handler is ``args.handler(args)``."""
    parser = subparsers.add_parser(
        "export-ssp", help="write a paper case as an SSP 1.0 package",
        description="Write one of the paper's cases (FMUs, connections, start values) as an SSP 1.0 package "
                    "that fmpy.ssp.simulation.simulate_ssp, OMSimulator and `flexarm run --ssp` can run "
                    "(with FMI 3.0 components: `flexarm run --ssp`).")
    add_case_options(parser, step_help="communication step stored with the package, s (default 1e-4)", out_help="the .ssp file to write")
    parser.add_argument("--fmi-version", choices=("2", "3"), default="2",
                        help="pack the project's FMI 2.0 (default) or FMI 3.0 FMUs (with --fmus: the directory's)")
    parser.set_defaults(handler=_export)
