"""Build the FMI 3.0 co-simulation FMUs: the same slave classes and native code as the FMI 2.0 FMUs
(`build`), in pythonfmu3's wrapper.

Each FMU carries the same copy of the ``fmus`` package as its FMI 2.0 twin, and a slave script whose
class is ``class <Model>(Fmi3Slave, _Model)``: the model with the FMI 3.0 entry points of
``fmus/base/fmi3_slave.py`` in front. pythonfmu3's binary runs it (its C++ wrapper imports the
script named in resources/slavemodule.txt and finds the class by the word ``Fmi3Slave``); on Linux it
sits behind our FMI 3.0 loader (``fmus/loader/flexarm_loader3.c``) as
``binaries/x86_64-linux/pythonfmu3-export.so``, as the FMI 2.0 FMUs do with pythonfmu's. The FMU
also carries the Python sources of pythonfmu3 (the log record its binary reads) and of pythonfmu
(the base class of the models).

pythonfmu3's own builder is not used: it accepts only subclasses of its ``Fmi3SlaveBase``, while
our models keep one base for both versions. The archive is assembled here instead, with the
modelDescription.xml the slave writes (``fmus/base/fmi3_model_description.py``).
"""
from __future__ import annotations

import importlib.util
import sys
import tempfile
from pathlib import Path
from typing import Dict, Optional
from xml.dom.minidom import parseString
from xml.etree.ElementTree import tostring

import pythonfmu
import pythonfmu3

from flexarm.orchestration.errors import BuildError
from flexarm.orchestration.packaging.build import (
    FMUS_DIR,
    LOADER_DIR,
    PYTHON_SETTINGS,
    REQUIREMENTS,
    add_native_libraries,
    build_registry,
    compile_loader,
    copy_package,
    fmus_package_files,
    fmus_package_module,
    forget_modules,
    package_name,
    python_settings,
    script_head,
    write_archive,
)

LOADER3_SOURCE = FMUS_DIR / LOADER_DIR / "flexarm_loader3.c"
#: FMI 3.0's name of the platform folder under binaries/.
PLATFORM = "x86_64-linux"
INNER3_BINARY = "pythonfmu3-export.so"
PYTHONFMU3_DIR = Path(pythonfmu3.__file__).resolve().parent
PYTHONFMU_DIR = Path(pythonfmu.__file__).resolve().parent
#: The FMI 3.0 standard's C headers (fmi3Functions.h ...), as pythonfmu3 ships them.
FMI3_HEADERS = PYTHONFMU3_DIR / "pythonfmu-export" / "src" / "fmi"
#: The FMI 3.0 FMUs' folder inside the output directory of `build_fmus3`'s caller.
FMI3_FOLDER = "fmi3"


def fmi3_slave_script(model: str, module: str) -> str:
    """The script pythonfmu3's binary imports: the model class with the FMI 3.0 entry points first."""
    return (script_head(model, fmus_package_module(model, module)) +
            f"from {package_name(model)}.base.fmi3_slave import Fmi3Slave\n\n\n"
            f"class {model}(Fmi3Slave, _Model):\n"
            f'    """{model} as packaged in this FMI 3.0 FMU."""\n')


def _model_description(script: Path, model: str) -> bytes:
    """modelDescription.xml of the slave class in `script`, written by a fresh instance of it."""
    sys.path.insert(0, str(script.parent))
    try:
        spec = importlib.util.spec_from_file_location(script.stem, script)
        assert spec is not None and spec.loader is not None
        namespace = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(namespace)
        slave = getattr(namespace, model)(instance_name="modelDescription", resources=str(script.parent))
        return parseString(tostring(slave.to_xml(), "utf-8")).toprettyxml(encoding="UTF-8")
    finally:
        sys.path.remove(str(script.parent))
        forget_modules(package_name(model))


def _python_sources(folder: Path, name: str) -> Dict[str, bytes]:
    """The Python modules of the package in `folder`, as resources/<name>/<module>.py entries."""
    return {f"resources/{name}/{path.name}": path.read_bytes() for path in sorted(folder.glob("*.py"))}


def build_fmu3(model: str, module: str, out_dir: Path, loader: Optional[Path]) -> Path:
    """Build the FMI 3.0 ``<out_dir>/<model>.fmu`` from class `model` of `module` (a module of the
    flexarm.fmus package); `loader` is the compiled FMI 3.0 loader, or None to keep pythonfmu3's binary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    binary = PYTHONFMU3_DIR / "resources" / "binaries" / PLATFORM / "libpythonfmu-export.so"
    if not binary.is_file():
        raise BuildError(f"pythonfmu3 {pythonfmu3.__version__} has no binary for {PLATFORM}")
    with tempfile.TemporaryDirectory(prefix="flexarm_build3_") as work:
        work_dir = Path(work)
        package_dir = copy_package(work_dir, model, fmus_package_module(model, module), fmus_package_files(module),
                                   add_native_libraries(module))
        # not the FMI 2.0 script's name: both may run in one process, each imports its own
        script = work_dir / f"flexarm_{model}_fmi3_slave.py"
        script.write_text(fmi3_slave_script(model, module))
        entries = {f"resources/{path.relative_to(work_dir).as_posix()}": path.read_bytes()
                   for path in sorted(package_dir.rglob("*")) if path.is_file() and "__pycache__" not in path.parts}
        entries[f"resources/{script.name}"] = script.read_bytes()
        entries["modelDescription.xml"] = _model_description(script, model)
    entries.update(_python_sources(PYTHONFMU3_DIR, "pythonfmu3"))
    entries.update(_python_sources(PYTHONFMU_DIR, "pythonfmu"))
    entries["resources/slavemodule.txt"] = script.stem.encode()
    entries["resources/requirements.txt"] = REQUIREMENTS.encode()
    entries[f"resources/{PYTHON_SETTINGS}"] = python_settings().encode()
    native = f"binaries/{PLATFORM}/{model}.so"
    if loader is None:
        entries[native] = binary.read_bytes()
    else:
        entries[native] = loader.read_bytes()
        entries[f"binaries/{PLATFORM}/{INNER3_BINARY}"] = binary.read_bytes()
    target = out_dir / f"{model}.fmu"
    write_archive(target, entries)
    return target


def compile_loader3(work_dir: Path) -> Optional[Path]:
    """The compiled FMI 3.0 loader, None without a C compiler (see `build.compile_loader`)."""
    return compile_loader(work_dir, LOADER3_SOURCE, "pythonfmu3", "fmi3Error", [FMI3_HEADERS])


def build_fmus3(out_dir: Path, force: bool = False) -> Dict[str, Path]:
    """Build every FMU of the registry as an FMI 3.0 FMU into `out_dir` (stale ones only, unless
    `force`, as `build.build_fmus`). Returns {model name: FMU path}."""
    wrapper = b"fmi3" + pythonfmu3.__version__.encode() + Path(__file__).read_bytes()
    return build_registry(Path(out_dir), force, compile_loader3, build_fmu3, wrapper)
