"""The ``flexarm`` command: build the FMUs, run the paper's cases or SSP packages, studies and exports.

Each command is a module of this package with ``add_subcommand(subparsers)``, which adds its parser
with ``handler(args) -> exit code`` as a default (exit codes: `exit_codes`). A module is imported only
when its command is given, so that a slow import (Dask, matplotlib) never slows another command.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import List, Optional

from flexarm.orchestration.cli.exit_codes import EXIT_CONFIGURATION, EXIT_FAILED
from flexarm.orchestration.errors import BuildError, ConfigurationError, ResultsWriteError

#: command -> (module of this package, help line of ``flexarm --help``).
COMMAND_MODULES = {
    "build": ("build", "build the FMUs"),
    "run": ("run", "run one of the paper's cases, or an SSP package"),
    "reproduce": ("reproduce", "run every case of the paper's section 5, draw Figs. 2-9 and write a report"),
    "check": ("check", "check FMUs: validation, FMI rules, C host, simulation"),
    "export-fmu": ("export_fmu", "pack a paper case into one closed-loop FMU"),
    "export-ssp": ("export_ssp", "write a paper case as an SSP 1.0 package"),
    "sweep": ("sweep", "run a parameter sweep on a Dask cluster, or plot one"),
    "masters": ("masters", "compare the co-simulation masters with the monolithic engine"),
    "bench": ("bench", "time the engines, the master and the right-hand sides"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(EXIT_CONFIGURATION, f"{self.prog}: error: {message}\n")


def _parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The parser; only the module of `command` (one of COMMAND_MODULES) is imported to register its own."""
    parser = _Parser(prog="flexarm", description="NN tip control of a two-link flexible arm, "
                     "as FMI 2.0 and FMI 3.0 co-simulation units.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module, help_line) in COMMAND_MODULES.items():
        if name == command:
            importlib.import_module(f"{__package__}.{module}").add_subcommand(commands)
        else:
            commands.add_parser(name, help=help_line, add_help=False)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = _parser(command).parse_args(argv)
    try:
        return args.handler(args)
    except ConfigurationError as e:
        print(f"flexarm: error: {e}", file=sys.stderr)
        return EXIT_CONFIGURATION
    except ResultsWriteError as e:
        print(f"flexarm: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    except BuildError as e:
        print(f"flexarm: error: building the FMUs failed: {e}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
