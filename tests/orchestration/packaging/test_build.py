"""orchestration.build: archive layout, reproducibility, staleness, and the project's FMUs."""
import math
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
    """Each FMU carries its own package copy, so all of them run side by side in one Python process:
    every instance steps with finite outputs, running the code of its own FMU's package (once loaded,
    a package stays in the process, so an earlier extraction of the same FMU may be the one found)."""
    instances = {model: FmpyInstance(fmu, tmp_path, instance_name=model) for model, fmu in fmu_dir.items()}
    for model, fmu in instances.items():
        experiment = fmu.model_description.defaultExperiment
        start = float(experiment.startTime or 0.0)
        fmu.initialize(start)
        fmu.slave.doStep(start, float(experiment.stepSize))     # fmpy raises for a status above fmi2Warning
        outputs = [v.valueReference for v in fmu.model_description.modelVariables
                   if v.causality == "output" and v.type == "Real"]
        assert outputs and all(math.isfinite(y) for y in fmu.slave.getReal(outputs)), model
    for model in instances:     # the FMUs' code runs in this process, each from its FMU's resources
        package = Path(sys.modules[build.package_name(model)].__file__).parent
        assert package.parent.name == "resources" and package.name == build.package_name(model), model
    assert set(instances) == {model for model, _ in FMU_REGISTRY}                # all four side by side
    for fmu in instances.values():
        fmu.close()


def test_package_version_matches_the_distribution():
    pyproject = (TESTS_DIR.parent / "pyproject.toml").read_text()
    assert re.search(r'^version = "([^"]+)"', pyproject, re.MULTILINE).group(1) == build.PACKAGE_VERSION


#: The parts of the fmus package (top-level folders and modules) each project FMU must not carry.
FOREIGN_PARTS = {
    "FlexibleArm": {"controller", "reference", "loader"},
    "NNTipController": {"plant", "reference", "loader"},
    "LewisNNController": {"plant", "reference", "loader"},
    "TipTrajectory": {"plant", "controller", "loader"},
}
OWN_PART = {"FlexibleArm": "plant", "NNTipController": "controller", "LewisNNController": "controller",
            "TipTrajectory": "reference"}


def _package_entries(fmu: Path, model: str):
    """{path inside the FMU's package copy: uncompressed size}."""
    prefix = f"resources/{build.package_name(model)}/"
    with zipfile.ZipFile(fmu) as archive:
        return {info.filename[len(prefix):]: info.file_size for info in archive.infolist()
                if info.filename.startswith(prefix)}


def test_each_fmu_carries_only_its_own_code(fmu_dir):
    for model, fmu in fmu_dir.items():
        entries = _package_entries(fmu, model)
        parts = {name.split("/")[0] for name in entries}
        assert {"__init__.py", "base", OWN_PART[model]} <= parts, model
        assert not parts & FOREIGN_PARTS[model], (model, parts & FOREIGN_PARTS[model])
        assert ("arm_terms" in " ".join(entries)) == (model == "FlexibleArm"), model


def test_the_fmus_without_the_plant_are_small(fmu_dir):
    """The plant's generated terms (Python and C) and compiled library are most of its FMU; the other
    FMUs, without them, have package copies under a tenth of the plant's."""
    copy_size = {model: sum(_package_entries(fmu, model).values()) for model, fmu in fmu_dir.items()}
    for model in ("NNTipController", "LewisNNController", "TipTrajectory"):
        assert copy_size[model] < copy_size["FlexibleArm"] / 10, copy_size
        assert fmu_dir[model].stat().st_size < fmu_dir["FlexibleArm"].stat().st_size / 2, model
    assert copy_size["TipTrajectory"] < copy_size["NNTipController"]


def test_carried_parts_follow_the_imports():
    demo = {name: TESTS_DIR / name for name in ("demo_slave.py", "failing_slaves.py")}
    carried = build.carried_parts("flexarm.fmus.failing_slaves", demo)
    assert {name.split("/")[0] for name in carried} == {"__init__.py", "base", "demo_slave.py", "failing_slaves.py"}
    assert carried["demo_slave.py"] == demo["demo_slave.py"]
    plant = build.carried_parts("flexarm.fmus.plant.slave")
    assert "c_compiler.py" in plant and "plant/native/arm_terms.c" in plant     # through plant.native_library
    with pytest.raises(BuildError, match="demo_slave: no such module"):    # imported, not given
        build.carried_parts("flexarm.fmus.failing_slaves", {"failing_slaves.py": demo["failing_slaves.py"]})


@pytest.fixture
def source_copy(tmp_path, monkeypatch) -> Path:
    """A copy of the fmus sources that the builder reads instead of the real ones."""
    sources = tmp_path / "fmus"
    shutil.copytree(build.FMUS_DIR, sources, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(build, "FMUS_DIR", sources)
    return sources


def _edit(path: Path) -> None:
    with open(path, "a") as source:
        source.write("\n/* changed */\n" if path.suffix in (".c", ".h") else "\n# changed\n")


def test_source_digests_follow_what_each_fmu_carries(source_copy):
    """Editing one source changes the digests of exactly the FMUs that carry it (or, for the
    loader, have it compiled into their binary)."""
    controllers = {"NNTipController", "LewisNNController"}
    expected = {"plant/native/integrator.c": {"FlexibleArm"}, "plant/native/arm_terms.h": {"FlexibleArm"},
                "c_compiler.py": set(OWN_PART), "controller/laws.py": controllers,
                "reference/trajectory.py": {"TipTrajectory"}, "reference/native/trajectory.c": {"TipTrajectory"},
                "base/units.py": set(OWN_PART),
                "loader/flexarm_loader.c": set(OWN_PART)}

    def digests():
        return {model: build.source_digest(module) for model, module in FMU_REGISTRY}

    before, changed = digests(), {}
    for source in expected:
        _edit(source_copy / source)
        after = digests()
        changed[source] = {model for model in after if after[model] != before[model]}
        before = after
    assert changed == expected


def test_a_plant_edit_rebuilds_only_the_plant_fmu(source_copy, tmp_path, monkeypatch):
    built = []

    def fake_build(model, module, out_dir, loader, extra_modules={}):
        built.append(model)
        (out_dir / f"{model}.fmu").write_bytes(b"fmu")
        return out_dir / f"{model}.fmu"

    monkeypatch.setattr(build, "build_fmu", fake_build)
    monkeypatch.setattr(build, "compile_loader", lambda work_dir: None)
    out_dir = tmp_path / "out"
    ensure_fmus(out_dir)
    assert sorted(built) == sorted(OWN_PART)
    built.clear()
    _edit(source_copy / "plant" / "arm_model.py")
    ensure_fmus(out_dir)
    assert built == ["FlexibleArm"]
    built.clear()
    ensure_fmus(out_dir)
    assert built == []
    _edit(source_copy / "base" / "slave.py")
    ensure_fmus(out_dir)
    assert sorted(built) == sorted(OWN_PART)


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
