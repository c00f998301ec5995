"""Session fixtures and the test tiers.

The FMUs are built once per test session, into temporary directories. Tiers (markers registered in
pyproject.toml): ``needs_fmus`` for a test that builds or runs FMUs (given automatically to every
test using one of `FMU_FIXTURES`; a test that builds FMUs without being marked fails, so
``pytest -m "not needs_fmus"`` never needs a C compiler or an FMU build), ``slow`` for the longest
tests, ``dask`` for tests that start a Dask cluster.
"""
import subprocess
import uuid
from pathlib import Path

import pytest
from pythonfmu.builder import FmuBuilder

from flexarm.orchestration.packaging import fmi3_build
from flexarm.orchestration.packaging.build import build_fmu, build_fmus, compile_loader
from flexarm.orchestration.packaging.stand_ins import build_stand_ins

TESTS_DIR = Path(__file__).resolve().parent
#: Fixtures that build FMUs: a test using one of them is in the needs_fmus tier.
FMU_FIXTURES = {"fmu_dir", "fmu3_dir", "demo_fmu", "failing_fmus", "loop_fmus"}
#: Fixtures that start a Dask cluster (tests/orchestration/studies/test_sweep.py): the dask tier.
DASK_FIXTURES = {"client", "compared_sweep"}


def pytest_collection_modifyitems(items):
    for item in items:
        fixtures = set(getattr(item, "fixturenames", ()))
        if FMU_FIXTURES & fixtures:
            item.add_marker(pytest.mark.needs_fmus)
        if DASK_FIXTURES & fixtures:
            item.add_marker(pytest.mark.dask)


@pytest.fixture(autouse=True)
def _fmu_builds_only_in_the_fmu_tier(request, monkeypatch):
    """Outside the needs_fmus tier, building an FMU is an error that names the marker to add."""
    if request.node.get_closest_marker("needs_fmus") is None:
        def refuse(*args, **kwargs):
            raise AssertionError(f"{request.node.nodeid} builds an FMU: mark it needs_fmus")
        monkeypatch.setattr(FmuBuilder, "build_FMU", refuse)
        monkeypatch.setattr(fmi3_build, "build_fmu3", refuse)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> dict:
    """{model name: path} of every FMU of the project, freshly built."""
    return build_fmus(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def fmu3_dir(tmp_path_factory) -> dict:
    """{model name: path} of every FMU of the project as an FMI 3.0 FMU, freshly built."""
    return fmi3_build.build_fmus3(tmp_path_factory.mktemp("fmus3"))


@pytest.fixture(scope="session")
def loop_fmus(tmp_path_factory) -> dict:
    """{model name: path} of the stand-in FMUs of `packaging.stand_ins` (trivial dynamics)."""
    return build_stand_ins(tmp_path_factory.mktemp("loop_fmus"))


@pytest.fixture(scope="session")
def demo_fmu(tmp_path_factory) -> Path:
    """The test model tests/demo_slave.py built into an FMU like the project's own."""
    out_dir = tmp_path_factory.mktemp("demo_fmu")
    loader = compile_loader(out_dir)
    return build_fmu("DemoSlave", "flexarm.fmus.demo_slave", out_dir, loader,
                     extra_modules={"demo_slave.py": TESTS_DIR / "demo_slave.py"})


@pytest.fixture(scope="session")
def failing_fmus(tmp_path_factory) -> dict:
    """{model name: path} of the models of tests/failing_slaves.py, built like the project's FMUs."""
    out_dir = tmp_path_factory.mktemp("failing_fmus")
    loader = compile_loader(out_dir)
    modules = {name: TESTS_DIR / name for name in ("demo_slave.py", "failing_slaves.py")}
    return {model: build_fmu(model, "flexarm.fmus.failing_slaves", out_dir, loader, extra_modules=modules)
            for model in ("LoggedDiscard", "SilentDiscard", "ErrorInStep")}


@pytest.fixture
def small_filesystem(tmp_path):
    """A 192 kB tmpfs folder (needs the right to mount, as root has); skipped where it cannot be made."""
    folder = tmp_path / f"small-{uuid.uuid4().hex[:6]}"
    folder.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=192k", "tmpfs", str(folder)], capture_output=True,
                          text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {made.stderr.strip()}")
    yield folder
    subprocess.run(["umount", str(folder)], check=True)
