"""``flexarm build``: the project's FMUs (`flexarm.orchestration.packaging.build`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from flexarm.orchestration.cli.exit_codes import EXIT_OK
from flexarm.orchestration.packaging.build import build_fmus


def add_subcommand(commands) -> argparse.ArgumentParser:
    """Register ``flexarm build``; its handler is ``args.handler``."""
    build = commands.add_parser("build", help="build the FMUs")
    build.add_argument("--out", type=Path, default=Path("build/fmus"), help="output directory (default build/fmus)")
    build.set_defaults(handler=build_command)
    return build


def build_command(args) -> int:
    for model, path in build_fmus(args.out).items():
        print(f"{model}: {path}")
    return EXIT_OK
