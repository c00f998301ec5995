"""The stand-in FMUs of `packaging.stand_ins`, built once per test session."""
from __future__ import annotations

from pathlib import Path
from typing import Dict

from flexarm.orchestration.packaging.stand_ins import build_stand_ins, stand_in_dir  # noqa: F401 - re-exported for the tests

_built: Dict[str, Path] = {}


def loop_fmus(tmp_path_factory) -> Dict[str, Path]:
    """{model: FMU path} of every stand-in model (built on the first call of the session)."""
    if not _built:
        _built.update(build_stand_ins(tmp_path_factory.mktemp("loop_fmus")))
    return dict(_built)
