"""Stand-in FMUs of the paper's loop with trivial dynamics (models in ``loop_models.py``).

Used by the tests of the master and by ``flexarm bench`` (the master's cost per step against
FMUs that cost almost nothing). `build_stand_ins` builds them like the project's own FMUs;
`stand_in_dir` lays them out under the project's model names, as ``--fmus`` expects.
"""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Dict, Mapping

from flexarm.orchestration.packaging.build import build_fmu, compile_loader

SOURCE = Path(__file__).resolve().parent / "loop_models.py"
MODELS = ("FakeTrajectory", "FakeController", "FakeArm", "FeedthroughArm", "ForceArm")
#: Which stand-in replaces which project model in a directory given to ``--fmus``.
STAND_INS = {"TipTrajectory": "FakeTrajectory", "NNTipController": "FakeController",
             "LewisNNController": "FakeController", "FlexibleArm": "FakeArm"}


def build_stand_ins(out_dir: Path) -> Dict[str, Path]:
    """Build every stand-in model into ``out_dir/<model>.fmu``; {model: FMU path}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    loader = compile_loader(out_dir)
    return {model: build_fmu(model, "flexarm.fmus.loop_models", out_dir, loader,
                             extra_modules={"loop_models.py": SOURCE})
            for model in MODELS}


def stand_in_dir(fmus: Mapping[str, Path], out_dir: Path, **replacements: str) -> Path:
    """A directory of ``<project model>.fmu`` files that are the stand-ins (for ``--fmus``).

    fmus: the result of `build_stand_ins`; replacements: project model -> stand-in model to use
    instead of the default one.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for model, fake in {**STAND_INS, **replacements}.items():
        shutil.copyfile(fmus[fake], out_dir / f"{model}.fmu")
    return out_dir
