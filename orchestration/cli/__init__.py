"""The ``flexarm`` command line: one module per command, each with ``add_subcommand(subparsers)`` and
its handler; the exit codes of all of them are in `exit_codes`."""
from flexarm.orchestration.cli.dispatch import main

__all__ = ["main"]
