"""Build the project's FMUs from the sources in ``fmus/``.

Each FMU carries its own copy of the ``fmus`` package under a name unique to the model and version
(``flexarm_FlexibleArm_0_1_0``), so several FMUs can live in one Python process, plus a one-class
slave script that pythonfmu's binary instantiates. The copy holds only what the model runs: the
parts of ``fmus`` (sub-packages, top-level modules) its module imports, directly or not
(`carried_parts`): TipTrajectory.fmu has ``base`` and ``reference``, no plant or controller code.
Each FMU is rebuilt only when its own sources change (`source_digest`, one per model in the
stamp file), so a plant edit rebuilds FlexibleArm.fmu alone. pythonfmu's builder writes the FMU; the result is
then rewritten with sorted entries and fixed timestamps, and on Linux its binary is moved aside to
``binaries/linux64/pythonfmu-export.so`` behind our loader (``fmus/loader/flexarm_loader.c``), which
makes the FMU loadable by C hosts without Python and reports input errors as fmi2Error.
"""
from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Mapping, Optional, Sequence, Set, Tuple

import pythonfmu
from pythonfmu.builder import FmuBuilder

import flexarm.fmus
from flexarm.fmus.base.about import PACKAGE_VERSION
from flexarm.fmus.c_compiler import find_c_compiler
from flexarm.fmus.controller import native_library as controller_library
from flexarm.fmus.plant import native_library as plant_library
from flexarm.fmus.reference import native_library as trajectory_library
from flexarm.orchestration.errors import BuildError

#: Every FMU of the project: (model name = class name = modelIdentifier, module defining the class).
FMU_REGISTRY = (
    ("FlexibleArm", "flexarm.fmus.plant.slave"),
    ("NNTipController", "flexarm.fmus.controller.slave"),
    ("LewisNNController", "flexarm.fmus.controller.slave"),
    ("TipTrajectory", "flexarm.fmus.reference.slave"),
)

FMUS_PACKAGE = flexarm.fmus.__name__
FMUS_DIR = Path(flexarm.fmus.__file__).resolve().parent
LOADER_DIR = "loader"
LOADER_SOURCE = FMUS_DIR / LOADER_DIR / "flexarm_loader.c"
LOADER_FLAGS = ("-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-ffp-contract=off")
LOADER_LIBS = ("-ldl", "-lpthread", "-lm")
INNER_BINARY = "pythonfmu-export.so"
PYTHON_SETTINGS = "flexarm_python.txt"
REQUIREMENTS = "numpy>=1.24\n"
#: {model: source digest} of the FMUs in an output directory, as JSON.
STAMP = ".build-stamp"
#: Timestamp of every zip entry, for reproducible archives (the earliest one zip can store).
ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def package_name(model: str) -> str:
    """Name of the copy of the ``fmus`` package inside the FMU of `model`."""
    return f"flexarm_{model}_{PACKAGE_VERSION.replace('.', '_')}"


def python_settings() -> str:
    """Contents of resources/flexarm_python.txt: where the loader finds Python when the host has none."""
    library = ""
    if sysconfig.get_config_var("Py_ENABLE_SHARED"):
        libdir = Path(sysconfig.get_config_var("LIBDIR") or "")
        for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
            if name and (libdir / name).is_file():
                library = str(libdir / name)
                break
    paths = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    return (f"LIBPYTHON={library}\nPYTHONHOME={sys.base_prefix}\n"
            f"PYTHONPATH={os.pathsep.join(paths)}\n")


def _part_of(relative: str, level: int, module: Optional[str], names: Sequence[str]) -> List[str]:
    """The top-level parts of ``fmus`` that one relative import (``from <level dots><module> import
    <names>``) in the file at package path `relative` refers to."""
    package = Path(relative).parent.parts
    anchor = list(package[:len(package) - (level - 1)])
    target = anchor + (module.split(".") if module else [])
    return [target[0]] if target else list(names)


def _statements(body: Sequence[ast.stmt]) -> Iterator[ast.stmt]:
    """Every statement of `body`, nested ones (functions, classes, branches, handlers) included."""
    for statement in body:
        yield statement
        for field in ("body", "orelse", "finalbody", "handlers"):
            yield from _statements(getattr(statement, field, ()))


@functools.lru_cache(maxsize=None)
def _imported_parts(relative: str, text: str) -> Tuple[str, ...]:
    """The top-level parts of ``fmus`` that the Python source `text` (at package path `relative`)
    imports; the sources inside ``fmus`` import each other relatively only."""
    if "from ." not in text:
        return ()
    return tuple(part for node in _statements(ast.parse(text).body) if isinstance(node, ast.ImportFrom) and node.level
                 for part in _part_of(relative, node.level, node.module, [alias.name for alias in node.names]))


def _part_files(part: str, extra_modules: Mapping[str, Path]) -> Dict[str, Path]:
    """{path inside the package copy: source file} of one top-level part of ``fmus``: a sub-package
    folder, a module or an added module (`extra_modules`); BuildError if there is no such part."""
    module = f"{part}.py"
    if module in extra_modules:
        return {module: Path(extra_modules[module])}
    folder = FMUS_DIR / part
    if folder.is_dir():
        return {path.relative_to(FMUS_DIR).as_posix(): path for path in sorted(folder.rglob("*"))
                if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc"}
    if (FMUS_DIR / module).is_file():
        return {module: FMUS_DIR / module}
    raise BuildError(f"{part}: no such module or sub-package of the fmus package (it does not exist)")


def carried_parts(module: str, extra_modules: Mapping[str, Path] = {}) -> Dict[str, Path]:
    """{path inside the package copy: source file} of what the FMU of `module` (a module of the
    flexarm.fmus package) carries: the package's ``__init__.py`` and every top-level part of
    ``fmus`` (sub-package or module; `extra_modules` add their own) that `module` imports, directly
    or through other parts. The loader's sources are compiled, never carried."""
    files = {"__init__.py": FMUS_DIR / "__init__.py"}
    todo = [module[len(FMUS_PACKAGE) + 1:].split(".")[0]]
    seen: Set[str] = set()
    while todo:
        part = todo.pop()
        if part not in seen:
            seen.add(part)
            found = _part_files(part, extra_modules)
            files.update(found)
            for relative, source in found.items():
                if relative.endswith(".py"):
                    todo += _imported_parts(relative, source.read_text())
    return files


def source_digest(module: str, wrapper: bytes = b"") -> str:
    """Hash of everything the FMU of `module` is made of: the sources it carries (`carried_parts`),
    the loader's, this builder, the pythonfmu version, the recorded Python settings and `wrapper`
    (what else a builder of another FMI version builds it from)."""
    digest = hashlib.sha256()
    loader = {path.relative_to(FMUS_DIR).as_posix(): path for path in sorted((FMUS_DIR / LOADER_DIR).iterdir())
              if path.is_file()}
    for relative, path in sorted({**carried_parts(module), **loader}.items()):
        digest.update(relative.encode() + b"\0" + path.read_bytes() + b"\0")
    digest.update(Path(__file__).read_bytes())
    digest.update(pythonfmu.__version__.encode() + python_settings().encode() + wrapper)
    return digest.hexdigest()


def compile_c(what: str, compiler: str, arguments) -> None:
    command = [compiler, *map(str, arguments)]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"compiling {what} failed:\n{' '.join(command)}\n{result.stderr}")


def compile_loader(work_dir: Path, source: Path = LOADER_SOURCE, wrapper: str = "pythonfmu",
                   error: str = "fmi2Error", includes: Sequence[Path] = ()) -> Optional[Path]:
    """Compile the loader library `source` (header folders `includes`) with the system C compiler;
    None (with a warning) if there is none (the FMUs then keep the binary of `wrapper`, which reports
    input errors as OK, not as `error`)."""
    if not sys.platform.startswith("linux"):
        return None
    compiler = find_c_compiler()
    if compiler is None:
        warnings.warn(f"no C compiler found: the FMUs keep {wrapper}'s own binary, which C hosts without "
                      f"Python cannot load and which reports input errors as OK, not as {error}")
        return None
    output = work_dir / f"{source.stem}.so"
    compile_c("the FMU loader", compiler, [*LOADER_FLAGS, *(f"-I{folder}" for folder in includes), "-o", output,
                                           source, *LOADER_LIBS])
    return output


def _slave_script(model: str, package_module: str) -> str:
    """The script pythonfmu instantiates: a subclass (deepest in the hierarchy, same name) of the model,
    class `model` of `package_module` (a module of the FMU's package copy).

    If the FMU's package is already imported from a directory that no longer exists, it is imported
    again from this copy.

    pythonfmu 0.7.0's binary executes this file in the module's namespace on every fmi2Instantiate and
    then releases a reference to that namespace which it never took; without a reference to spare, the
    namespace is freed and the next instantiation crashes. The script therefore adds one reference per
    execution.
    """
    return (script_head(model, package_module) +
            "# pythonfmu's binary releases one reference to this namespace per instantiation: provide it.\n"
            '_namespace_references = globals().setdefault("_namespace_references", [])\n'
            "_namespace_references.append(globals())\n\n\n"
            f"class {model}(_Model):\n"
            f'    """{model} as packaged in this FMU."""\n')


def script_head(model: str, package_module: str) -> str:
    """The start of an FMU's slave script: docstring, a fresh import of the FMU's package if a copy
    imported before was removed, and the model class of `package_module` imported as ``_Model``."""
    package = package_module.split(".")[0]
    return (f'"""FMU entry point of {model}."""\n'
            "import os\nimport sys\n\n"
            "# A copy of this FMU extracted elsewhere may have been imported into this interpreter and its\n"
            "# directory removed since (fmpy deletes what it extracted): its modules could no longer import\n"
            "# the submodules they load on demand, so this copy is imported afresh.\n"
            f'_loaded = sys.modules.get("{package}")\n'
            "if _loaded is not None and not all(os.path.isdir(p) for p in _loaded.__path__):\n"
            f'    for _name in [n for n in sys.modules if n == "{package}" or n.startswith("{package}.")]:\n'
            "        del sys.modules[_name]\n\n"
            f"from {package_module} import {model} as _Model\n\n")


def _module_file(package_dir: Path, package_module: str) -> Path:
    relative = Path(*package_module.split(".")[1:])
    return package_dir / relative.with_suffix(".py")


def forget_modules(*prefixes: str) -> None:
    """Drop modules imported from the temporary build directory, so a later build imports afresh."""
    for name in [n for n in sys.modules if any(n == p or n.startswith(p + ".") for p in prefixes)]:
        del sys.modules[name]


def write_zip_entry(archive: zipfile.ZipFile, name: str, data: bytes, executable: bool = False) -> None:
    """Add `name` with the fixed timestamp and permissions of a reproducible archive."""
    info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = (0o755 if executable else 0o644) << 16
    archive.writestr(info, data)


def _finish_archive(raw: Path, target: Path, model: str, loader: Optional[Path]) -> None:
    """Rewrite pythonfmu's FMU: sorted entries, fixed timestamps, requirements, Python settings and loader."""
    native = f"binaries/linux64/{model}.so"
    with zipfile.ZipFile(raw) as source:
        entries = {name: source.read(name) for name in source.namelist() if not name.endswith("/")}
    entries["resources/requirements.txt"] = REQUIREMENTS.encode()
    entries[f"resources/{PYTHON_SETTINGS}"] = python_settings().encode()
    if loader is not None:
        entries[f"binaries/linux64/{INNER_BINARY}"] = entries.pop(native)
        entries[native] = loader.read_bytes()
    write_archive(target, entries)


def write_archive(target: Path, entries: Mapping[str, bytes]) -> None:
    """Write the FMU `target` from {name: contents}: sorted entries, fixed timestamps, binaries
    executable; written aside first, so an interrupted build leaves no partial FMU."""
    partial = target.with_name(f".{target.name}.partial")
    with zipfile.ZipFile(partial, "w") as archive:
        for name in sorted(entries):
            write_zip_entry(archive, name, entries[name], executable=name.startswith("binaries/"))
    os.replace(partial, target)


def build_fmu(model: str, module: str, out_dir: Path, loader: Optional[Path],
              extra_modules: Mapping[str, Path] = {}) -> Path:
    """Build ``<out_dir>/<model>.fmu`` from class `model` of `module` (a module of the flexarm.fmus package).

    `extra_modules` maps paths inside the package copy to files added to it (used for test models).
    `loader` is the compiled loader library, or None to keep pythonfmu's binary.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    return assemble_fmu(model, fmus_package_module(model, module), fmus_package_files(module, extra_modules),
                        out_dir / f"{model}.fmu", loader, prepare=add_native_libraries(module))


def assemble_fmu(model: str, package_module: str, files: Mapping[str, Path], target: Path, loader: Optional[Path],
                 resources: Sequence[Path] = (), prepare: Optional[Callable[[Path], None]] = None) -> Path:
    """Write the FMU `target` of class `model` of `package_module`, a module of the package copy
    made of `files` (path inside the copy -> source file; the copy's name is the first part of
    `package_module`), with the files and folders `resources` added to its resources and, after
    the copy is laid out, ``prepare(package_dir)``; returns `target`."""
    package = package_module.split(".")[0]
    with tempfile.TemporaryDirectory(prefix="flexarm_build_") as work:
        work_dir = Path(work)
        package_dir = copy_package(work_dir, model, package_module, files, prepare)
        script = work_dir / f"flexarm_{model}_slave.py"
        script.write_text(_slave_script(model, package_module))
        raw = work_dir / "raw" / f"{model}.fmu"
        try:
            FmuBuilder.build_FMU(script, dest=raw, project_files=[package_dir, *resources])
        finally:
            if str(work_dir) in sys.path:
                sys.path.remove(str(work_dir))
            forget_modules(package, script.stem)
        _finish_archive(raw, Path(target), model, loader)
    return Path(target)


def copy_package(work_dir: Path, model: str, package_module: str, files: Mapping[str, Path],
                 prepare: Optional[Callable[[Path], None]] = None) -> Path:
    """The FMU's package copy in `work_dir`, named by the first part of `package_module`, made of
    `files` (path inside the copy -> source file), then ``prepare(package_dir)``; BuildError if
    `package_module` is not in it."""
    package_dir = work_dir / package_module.split(".")[0]
    for relative, source in files.items():
        (package_dir / relative).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, package_dir / relative)
    if not _module_file(package_dir, package_module).is_file():
        raise BuildError(f"{model}: module {package_module} does not exist in its package copy")
    if prepare is not None:
        prepare(package_dir)
    return package_dir


def fmus_package_module(model: str, module: str) -> str:
    """The name of `module` (of flexarm.fmus) in the package copy of `model`'s FMU."""
    return package_name(model) + module[len(FMUS_PACKAGE):]


def fmus_package_files(module: str, extra_modules: Mapping[str, Path] = {}) -> Dict[str, Path]:
    """The files of the flexarm.fmus copy an FMU of `module` carries (`carried_parts`), and `extra_modules`."""
    return {**carried_parts(module, extra_modules), **extra_modules}


#: The compiled library of each FMU package: (its subpackage, its native_library module, what the FMU
#: does without it - without a C compiler it runs the library's plain-Python twin).
NATIVE_LIBRARIES = (
    ("plant", plant_library, "FlexibleArm.fmu will run its slow plain-Python integrator"),
    ("controller", controller_library, "the controller FMUs will run their slow plain-Python laws"),
    ("reference", trajectory_library, "TipTrajectory.fmu will compute its outputs in Python"),
)


def add_native_libraries(module: str) -> Callable[[Path], None]:
    """What puts the compiled library of `module`'s subpackage (`NATIVE_LIBRARIES`) into the FMU's
    package copy, as ``<subpackage>/native/<library>``; without a C compiler, a warning."""
    def add(package_dir: Path) -> None:
        for subpackage, library_module, without in NATIVE_LIBRARIES:
            if not module.startswith(f"{FMUS_PACKAGE}.{subpackage}."):
                continue
            library = library_module.cached_library()
            if library is None:
                warnings.warn(f"no C compiler: {without}")
                return
            shutil.copy2(library, package_dir / subpackage / "native" / library_module.LIBRARY_NAME)
    return add


def _read_stamp(out_dir: Path) -> Dict[str, str]:
    """{model: source digest} of the FMUs built into `out_dir`; empty if unknown."""
    try:
        stamp = json.loads((out_dir / STAMP).read_text())
    except (OSError, ValueError):
        return {}
    return stamp if isinstance(stamp, dict) else {}


def build_fmus(out_dir: Path = Path("build/fmus"), force: bool = False) -> Dict[str, Path]:
    """Build every FMU of `FMU_REGISTRY` into `out_dir`.

    Unless `force`, an FMU already built from identical sources (see `source_digest`) is kept.
    Returns {model name: FMU path}; raises BuildError when a compiler or pythonfmu step fails.
    """
    return build_registry(Path(out_dir), force, compile_loader, build_fmu)


def build_registry(out_dir: Path, force: bool, compile_: Callable[[Path], Optional[Path]],
                   build_one: Callable[[str, str, Path, Optional[Path]], Path], wrapper: bytes = b"") -> Dict[str, Path]:
    """Build the stale FMUs of `FMU_REGISTRY` into `out_dir` with `build_one(model, module, out_dir,
    loader)`, the loader compiled by `compile_(work_dir)`; `wrapper` as for `source_digest`."""
    digests = {model: source_digest(module, wrapper) for model, module in FMU_REGISTRY}
    built = {} if force else _read_stamp(out_dir)
    stale = [(model, module) for model, module in FMU_REGISTRY
             if built.get(model) != digests[model] or not (out_dir / f"{model}.fmu").is_file()]
    if stale:
        out_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="flexarm_loader_") as work:
            loader = compile_(Path(work))
            for model, module in stale:
                build_one(model, module, out_dir, loader)
                built[model] = digests[model]
                (out_dir / STAMP).write_text(json.dumps(built, indent=1, sort_keys=True) + "\n")
    return {model: out_dir / f"{model}.fmu" for model, _ in FMU_REGISTRY}


def ensure_fmus(out_dir: Path = Path("build/fmus")) -> Dict[str, Path]:
    """The FMUs in `out_dir`, rebuilt only if missing or built from other sources."""
    return build_fmus(out_dir, force=False)
