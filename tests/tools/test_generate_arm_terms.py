"""tools/generate_arm_terms.py: the committed terms are what the generator writes, and --check says so.

The generator needs sympy at the version pinned in pyproject.toml (the test and dev extras); with
none or another version installed, the tests here are skipped and say why.
"""
import importlib.util
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TOOL = REPO / "tools" / "generate_arm_terms.py"
PINNED = re.search(r'^dev = \["sympy==([^"]+)"\]', (REPO / "pyproject.toml").read_text(), re.MULTILINE).group(1)


def _generator():
    sympy = pytest.importorskip("sympy", reason="the generator needs sympy (pip install '.[test]')")
    if sympy.__version__ != PINNED:
        pytest.skip(f"sympy {sympy.__version__} is installed; the generated terms are pinned to sympy {PINNED}")
    spec = importlib.util.spec_from_file_location("generate_arm_terms", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _copy_generated(generator, root: Path) -> None:
    for name in generator.generated_files(REPO):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(REPO / name, root / name)


def test_every_generated_file_starts_with_the_header():
    generator = _generator()
    names = generator.generated_files(REPO)
    assert len(names) == 1 + generator.MAX_MODES ** 2 + 1         # __init__.py, nN1N2.py, arm_terms.c
    for name in names:
        first = (REPO / name).read_text().split("\n", 1)[0]
        assert first in (f"# {generator.HEADER}", f"/* {generator.HEADER} */"), name


def test_differences_name_changed_missing_and_stale_files(tmp_path):
    generator = _generator()
    generated, committed = tmp_path / "generated", tmp_path / "committed"
    _copy_generated(generator, generated)
    _copy_generated(generator, committed)
    assert generator.differences(generated, committed) == {}
    with open(committed / generator.C_FILE, "a") as source:
        source.write("/* edited by hand */\n")
    (committed / generator.PYTHON_DIR / "n23.py").unlink()
    (committed / generator.PYTHON_DIR / "n55.py").write_text("")
    found = generator.differences(generated, committed)
    assert {name.as_posix(): what for name, what in found.items()} == {
        "fmus/plant/native/arm_terms.c": "differs from what the generator writes",
        "fmus/plant/arm_terms/n23.py": "missing in the repository",
        "fmus/plant/arm_terms/n55.py": "not generated any more"}


@pytest.mark.slow
def test_the_committed_terms_are_what_the_generator_writes():
    """A fresh run of the generator (minutes of sympy) writes exactly the committed files."""
    _generator()
    done = subprocess.run([sys.executable, str(TOOL), "--check"], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "the generated files are up to date" in done.stdout
