"""orchestration.build: archive layout, reproducibility, staleness, and the project's FMUs."""
import re
import shutil
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
from fmpy.validation import validate_fmu
from fmpy_host import FmpyInstance

from flexarm.fmus.c_compiler import find_c_compiler
from flexarm.fmus.plant import native_library
from flexarm.orchestration.errors import BuildError
from flexarm.orchestration.packaging import build
from flexarm.orchestration.packaging.build import FMU_REGISTRY, build_fmu, build_fmus, compile_loader, ensure_fmus

TESTS_DIR = Path(__file__).resolve().parents[2]
DEMO = dict(extra_modules={"demo_slave.py": TESTS_DIR / "demo_slave.py"})


def test_archive_layout(demo_fmu):
    with zipfile.ZipFile(demo_fmu) as archive:
        names = archive.namelist()
        assert names == sorted(names)
        assert {info.date_time for info in archive.infolist()} == {build.ZIP_DATE}
        assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
        assert archive.read("resources/requirements.txt") == b"numpy>=1.24\n"
        settings = archive.read("resources/flexarm_python.txt").decode().splitlines()
        assert [line.split("=")[0] for line in settings] == ["LIBPYTHON", "PYTHONHOME", "PYTHONPATH"]
        loader = archive.read("binaries/linux64/DemoSlave.so")
        assert loader.startswith(b"\x7fELF") and b"pythonfmu-export.so" in loader
        assert archive.read("binaries/linux64/pythonfmu-export.so") != loader
        package = build.package_name("DemoSlave")
        assert package == "flexarm_DemoSlave_0_1_0"
        assert f"resources/{package}/base/slave.py" in names and f"resources/{package}/demo_slave.py" in names
        assert archive.read("resources/slavemodule.txt").decode().strip() == "flexarm_DemoSlave_slave"
        script = archive.read("resources/flexarm_DemoSlave_slave.py").decode()
        assert f"from {package}.demo_slave import DemoSlave as _Model" in script


@pytest.mark.needs_fmus
def test_build_is_reproducible(tmp_path, monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    loader = compile_loader(tmp_path)
    first = build_fmu("DemoSlave", "flexarm.fmus.demo_slave", tmp_path / "a", loader, **DEMO).read_bytes()
    second = build_fmu("DemoSlave", "flexarm.fmus.demo_slave", tmp_path / "b", loader, **DEMO).read_bytes()
    assert first == second
    assert not [p for p in (tmp_path / "a").iterdir() if p.name != "DemoSlave.fmu"]


def test_missing_module_is_an_error(tmp_path):
    with pytest.raises(BuildError, match="does not exist"):
        build_fmu("Nothing", "flexarm.fmus.no_such_module", tmp_path, loader=None)


@pytest.mark.needs_fmus
def test_without_compiler_pythonfmu_binary_is_kept(tmp_path, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(build.shutil, "which", lambda name: None)
    with pytest.warns(UserWarning, match="no C compiler"):
        assert compile_loader(tmp_path) is None
    fmu = build_fmu("DemoSlave", "flexarm.fmus.demo_slave", tmp_path, None, **DEMO)
    with zipfile.ZipFile(fmu) as archive:
        assert "binaries/linux64/pythonfmu-export.so" not in archive.namelist()
        assert archive.read("binaries/linux64/DemoSlave.so") == \
            (Path(build.pythonfmu.__file__).parent / "resources/binaries/linux64/libpythonfmu-export.so").read_bytes()


def test_ensure_fmus_rebuilds_only_when_missing_or_stale(tmp_path, monkeypatch):
    built = []

    def fake_build(model, module, out_dir, loader, extra_modules={}):
        built.append(model)
        (out_dir / f"{model}.fmu").write_bytes(b"fmu")
        return out_dir / f"{model}.fmu"

    monkeypatch.setattr(build, "FMU_REGISTRY", (("Base", "flexarm.fmus.base.slave"),))
    monkeypatch.setattr(build, "build_fmu", fake_build)
    assert ensure_fmus(tmp_path) == {"Base": tmp_path / "Base.fmu"}
    ensure_fmus(tmp_path)
    assert built == ["Base"]
    (tmp_path / build.STAMP).write_text("sources changed")
    ensure_fmus(tmp_path)
    (tmp_path / "Base.fmu").unlink()
    ensure_fmus(tmp_path)
    build_fmus(tmp_path, force=True)
    assert built == ["Base"] * 4


def test_every_registered_fmu_is_built_and_valid(fmu_dir):
    assert sorted(fmu_dir) == sorted(model for model, _ in FMU_REGISTRY)
    for model, fmu in fmu_dir.items():
        assert validate_fmu(str(fmu)) == [], model
        root = ET.fromstring(zipfile.ZipFile(fmu).read("modelDescription.xml"))
        assert root.find("CoSimulation").get("modelIdentifier") == model
        assert root.find("DefaultExperiment") is not None
        for variable in root.find("ModelVariables"):
            assert variable.get("description"), (model, variable.get("name"))
            real = variable.find("Real")
            assert real is None or real.get("unit"), (model, variable.get("name"))


def test_project_fmus_share_one_process(fmu_dir, tmp_path):
    """Each FMU carries its own package copy, so all of them run side by side in one Python process."""
    instances = [FmpyInstance(fmu, tmp_path, instance_name=model) for model, fmu in fmu_dir.items()]
    for fmu in instances:
        fmu.initialize(float(fmu.model_description.defaultExperiment.startTime or 0.0))
        fmu.slave.doStep(float(fmu.model_description.defaultExperiment.startTime or 0.0),
                         float(fmu.model_description.defaultExperiment.stepSize))
    for fmu in instances:
        fmu.close()


def test_package_version_matches_the_distribution():
    pyproject = (TESTS_DIR.parent / "pyproject.toml").read_text()
    assert re.search(r'^version = "([^"]+)"', pyproject, re.MULTILINE).group(1) == build.PACKAGE_VERSION


def test_source_digest_follows_the_c_sources(tmp_path, monkeypatch):
    sources = tmp_path / "fmus"
    shutil.copytree(build.FMUS_DIR, sources, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(build, "FMUS_DIR", sources)
    digests = [build.source_digest()]
    for c_source in ("plant/native/integrator.c", "plant/native/arm_terms.h", "loader/flexarm_loader.c"):
        with open(sources / c_source, "a") as source:
            source.write("\n/* changed */\n")
        digests.append(build.source_digest())
    assert len(set(digests)) == len(digests)


def test_plant_fmu_runs_its_own_compiled_library(fmu_dir, tmp_path):
    if find_c_compiler() is None:
        pytest.skip("no C compiler: the plant runs its plain-Python twin")
    package = build.package_name("FlexibleArm")
    member = f"resources/{package}/plant/native/{native_library.LIBRARY_NAME}"
    for model, fmu in fmu_dir.items():
        with zipfile.ZipFile(fmu) as archive:
            assert (member.replace(package, build.package_name(model)) in archive.namelist()) == \
                (model == "FlexibleArm"), model
            if model == "FlexibleArm":
                assert archive.read(member).startswith(b"\x7fELF")
    fmu = FmpyInstance(fmu_dir["FlexibleArm"], tmp_path)
    fmu.initialize()
    fmu.slave.doStep(0.0, 1e-3)
    # the package copy is imported once per process, from the first extracted plant FMU
    library = sys.modules[f"{package}.plant.native_library"].library()
    assert library is not None and Path(library._name).as_posix().endswith(member)
    fmu.close()


def test_c_compiler_lookup(monkeypatch):
    monkeypatch.setenv("CC", "my-cc")
    assert find_c_compiler() == "my-cc"
    monkeypatch.delenv("CC")
    monkeypatch.setattr(shutil, "which", lambda name: f"/opt/bin/{name}" if name == "clang" else None)
    assert find_c_compiler() == "/opt/bin/clang"
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert find_c_compiler() is None


def test_plant_library_is_compiled_with_the_compiler_lookup(monkeypatch, tmp_path):
    """The plant's library lookup uses `find_c_compiler`: here only a `clang` is on the PATH."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "clang"
    fake.write_text('#!/bin/sh\nwhile [ $# -gt 0 ]; do\n  if [ "$1" = "-o" ]; then shift; printf clang > "$1"; fi\n'
                    '  shift\ndone\n')
    fake.chmod(0o755)
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(bin_dir))
    target = tmp_path / "cache" / native_library.LIBRARY_NAME
    assert native_library.compile_library(target) == target and target.read_text() == "clang"
    monkeypatch.setenv("PATH", str(tmp_path / "nothing"))
    assert native_library.compile_library(tmp_path / "other" / native_library.LIBRARY_NAME) is None
