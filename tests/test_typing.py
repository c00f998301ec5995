"""mypy passes the hand-written code of flexarm.fmus and flexarm.orchestration.

The configuration is pyproject.toml's [tool.mypy]: the generated terms and the modules not yet clean
are listed there. mypy cannot follow the installed mapping of the folders fmus/ and orchestration/
to flexarm.fmus and flexarm.orchestration, so the namespace is laid out as symbolic links in
build/mypy_path, where the configuration looks for it.
"""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NAMESPACE = REPO / "build" / "mypy_path" / "flexarm"
FOLDERS = ("fmus", "orchestration")


def _lay_out_namespace() -> None:
    NAMESPACE.mkdir(parents=True, exist_ok=True)
    for folder in FOLDERS:
        link, target = NAMESPACE / folder, Path("..", "..", "..", folder)
        if not (link.is_symlink() and Path(os.readlink(link)) == target):
            link.unlink(missing_ok=True)
            link.symlink_to(target, target_is_directory=True)


@pytest.mark.slow
def test_mypy_passes_the_hand_written_code():
    pytest.importorskip("mypy", reason="mypy is part of the test extra: pip install '.[test]'")
    _lay_out_namespace()
    done = subprocess.run([sys.executable, "-m", "mypy"], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    checked = re.search(r"Success: no issues found in (\d+) source files", done.stdout)
    sources = [path for folder in FOLDERS for path in (REPO / folder).rglob("*.py") if "__pycache__" not in path.parts]
    # every module counts, and the folders without __init__.py (namespace packages) count too
    assert checked is not None and int(checked.group(1)) >= len(sources), done.stdout
