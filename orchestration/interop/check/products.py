"""What ``flexarm check`` checks when given no file: the project's FMUs of each FMI version asked for
(built if missing or stale) and, with ``--all``, the closed-loop FMU and the SSP package of every
case and controller (of the FMI 2.0 FMUs)."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Sequence

from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.engines.scenarios import CASES, CONTROLLER_MODELS, make_scenario
from flexarm.orchestration.interop.container import write_container_fmu
from flexarm.orchestration.interop.ssp import write_ssp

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


def default_fmus(all_products: bool, fmi_versions: Sequence[str] = ("2", "3")) -> List[Path]:
    """The project's FMUs of `fmi_versions` (``2``, ``3``; built if missing or stale); with
    `all_products` also the closed-loop FMUs and SSP packages (`closed_loop_products`)."""
    paths = [path for version in fmi_versions for path in find_fmus(None, version).values()]
    return paths + (closed_loop_products(find_fmus(None)) if all_products else [])
