"""``flexarm build``: the project's FMUs (`flexarm.orchestration.packaging.build`), as FMI 2.0 FMUs in
the output directory and FMI 3.0 FMUs in its ``fmi3`` folder (`packaging.fmi3_build`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from flexarm.orchestration.cli.exit_codes import EXIT_OK
from flexarm.orchestration.packaging.build import build_fmus
from flexarm.orchestration.packaging.fmi3_build import FMI3_FOLDER, build_fmus3

FMI_VERSIONS = ("2", "3", "all")


def add_subcommand(commands) -> argparse.ArgumentParser:
    """Register ``flexarm build``; its handler is ``args.handler``."""
    build = commands.add_parser("build", help="build the FMUs")
    build.add_argument("--out", type=Path, default=Path("build/fmus"),
                       help=f"output directory (default build/fmus; FMI 3.0 FMUs in its {FMI3_FOLDER} folder)")
    build.add_argument("--fmi-version", choices=FMI_VERSIONS, default="all",
                       help="FMI version of the FMUs: 2, 3 or all (default all)")
    build.set_defaults(handler=build_command)
    return build


def build_command(args) -> int:
    if args.fmi_version in ("2", "all"):
        for model, path in build_fmus(args.out).items():
            print(f"{model} (FMI 2.0): {path}")
    if args.fmi_version in ("3", "all"):
        for model, path in build_fmus3(args.out / FMI3_FOLDER).items():
            print(f"{model} (FMI 3.0): {path}")
    return EXIT_OK
