"""Builds the test models of `loop_models.py` into FMUs, once per test session."""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Dict

from orchestration.build import build_fmu, compile_loader

HERE = Path(__file__).resolve().parent
MODELS = ("FakeTrajectory", "FakeController", "FakeArm", "FeedthroughArm", "ForceArm")
#: Which fake stands in for which project model in a directory given to ``--fmus``.
STAND_INS = {"TipTrajectory": "FakeTrajectory", "NNTipController": "FakeController",
             "LewisNNController": "FakeController", "FlexibleArm": "FakeArm"}

_built: Dict[str, Path] = {}


def loop_fmus(tmp_path_factory) -> Dict[str, Path]:
    """{model: FMU path} of every test model (built on the first call of the session)."""
    if not _built:
        out_dir = tmp_path_factory.mktemp("loop_fmus")
        loader = compile_loader(out_dir)
        for model in MODELS:
            _built[model] = build_fmu(model, "fmus.loop_models", out_dir, loader,
                                      extra_modules={"loop_models.py": HERE / "loop_models.py"})
    return dict(_built)


def stand_in_dir(fmus: Dict[str, Path], out_dir: Path, **replacements: str) -> Path:
    """A directory of ``<project model>.fmu`` files that are the fakes (for ``--fmus``).

    replacements: project model -> test model to use instead of the default stand-in.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    for model, fake in {**STAND_INS, **replacements}.items():
        shutil.copyfile(fmus[fake], out_dir / f"{model}.fmu")
    return out_dir
