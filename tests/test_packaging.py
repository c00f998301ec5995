"""The installed distribution: one import namespace (flexarm), holding every source file of the project."""
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    source = tmp_path_factory.mktemp("source")           # a clean copy: no build/ left over from earlier builds
    for name in ("pyproject.toml", "README.md", "fmus", "orchestration"):
        copy = shutil.copytree if (REPO / name).is_dir() else shutil.copy2
        copy(REPO / name, source / name, **({"ignore": shutil.ignore_patterns("__pycache__")} if copy is shutil.copytree else {}))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(source)],
                   check=True, capture_output=True)
    (found,) = out.glob("flexarm_cosim-*.whl")
    return found


def test_the_wheel_installs_only_the_flexarm_namespace(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top_level = {name.split("/")[0] for name in names if not name.split("/")[0].endswith((".dist-info", ".data"))}
    assert top_level == {"flexarm"}
    assert not [n for n in names if n.startswith(("orchestration/", "fmus/"))]


def test_the_wheel_carries_every_source_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in ("fmus", "orchestration"):
        for path in (REPO / folder).rglob("*"):
            if path.suffix in (".py", ".c", ".h") and "__pycache__" not in path.parts:
                assert f"flexarm/{path.relative_to(REPO)}" in names, path


def test_the_console_script_names_the_namespace(wheel):
    with zipfile.ZipFile(wheel) as archive:
        (entry_points,) = [n for n in archive.namelist() if n.endswith("entry_points.txt")]
        assert "flexarm = flexarm.orchestration.cli:main" in archive.read(entry_points).decode()
