"""What ``flexarm check`` checks when given no file: the project's FMUs (built if missing or stale)
and, with ``--all``, the closed-loop FMU and the SSP package of every case and controller."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List

from flexarm.orchestration.engines.runner import DEFAULT_FMU_DIR
from flexarm.orchestration.engines.scenarios import CASES, CONTROLLER_MODELS, make_scenario
from flexarm.orchestration.interop.container import write_container_fmu
from flexarm.orchestration.interop.ssp import write_ssp
from flexarm.orchestration.packaging.build import ensure_fmus

#: Where ``flexarm check --all`` writes the closed-loop FMUs and SSP packages.
CLOSED_LOOP_DIR = Path("build") / "closed_loop"


def closed_loop_products(fmus: Dict[str, Path], out_dir: Path = CLOSED_LOOP_DIR) -> List[Path]:
    """Write the closed-loop FMU and the SSP package of every case and controller (default alpha)
    into `out_dir`; their paths."""
    products = []
    for case in sorted(CASES):
        for controller in sorted(CONTROLLER_MODELS):
            scenario = make_scenario(case, controller)
            products.append(write_container_fmu(scenario, fmus, out_dir / f"ClosedLoop_{scenario.name}.fmu"))
            products.append(write_ssp(scenario, fmus, out_dir / f"{scenario.name}.ssp"))
    return products


def default_fmus(all_products: bool) -> List[Path]:
    """The project's FMUs (built if missing or stale); with `all_products` also the closed-loop
    FMUs and SSP packages (`closed_loop_products`)."""
    fmus = ensure_fmus(DEFAULT_FMU_DIR)
    return list(fmus.values()) + (closed_loop_products(fmus) if all_products else [])
