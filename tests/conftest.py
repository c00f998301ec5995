"""Session fixtures: the FMUs are built once per test session, into a temporary directory."""
from pathlib import Path

import pytest

from flexarm.orchestration.packaging.build import build_fmu, build_fmus, compile_loader

TESTS_DIR = Path(__file__).resolve().parent


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> dict:
    """{model name: path} of every FMU of the project, freshly built."""
    return build_fmus(tmp_path_factory.mktemp("fmus"))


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
