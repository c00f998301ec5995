"""Parameter sweeps of the paper's loop on a Dask cluster: ``flexarm sweep``.

A sweep runs one base scenario (`scenarios.make_scenario`) many times with some run options or
FMU parameters changed, one full closed-loop run each (a co-simulation, or the monolithic engine
where the spec sets ``engine``), and collects one row per run in ``DIR/runs.csv``; when the runs
are done it draws the metrics against the swept parameters (`sweep_plot`: PNG figures and
``DIR/summary.md``), which ``flexarm sweep --plot DIR`` redraws.

Spec format (TOML)
------------------
::

    description = "What the sweep asks"   # optional, quoted in DIR/summary.md
    keep_results = false                   # optional: keep each run's results.csv and
                                           # metrics.json in DIR/runs/<run_id>/

    [base]                     # the scenario every run starts from, as `flexarm run` options
    case = 2                   # 1 or 2 (the paper's cases)
    controller = "proposed"    # "proposed" (eq. 8) or "lewis" (eq. 11)
    alpha = 1.0                # default: the case's alpha
    stop_time = 20.0           # s
    step = 1e-4                # communication step, s
    output_interval = 1e-3     # optional; the metrics are taken over the written rows
    master = "gauss-seidel"    # or "jacobi"
    engine = "cosim"

    [base.set]                 # start values of FMU variables in every run (like --set)
    "plant.N[1]" = 2

    [grid]                     # the Cartesian product of its axes (the last one varies fastest)
    alpha = [0.0, 0.5, 1.0]                            # a run option of [base] ...
    "plant.m_p" = [0.0, 0.01]                          # ... or an FMU variable instance.variable
    "controller.E & controller.Q" = [30.0, 90.0]       # linked: both names take each value
    "plant.m_p & plant.J_p" = [[0.0, 0.0], [0.01, 5e-4]]   # zipped: one value per name

    [random]                   # n samples drawn with numpy's default_rng(seed)
    n = 20
    seed = 1
    "plant.m_p" = { uniform = [0.0, 0.05] }
    "plant.damping" = { log_uniform = [0.1, 1.0] }
    "plant.N[1]" = { integers = [1, 4] }               # both ends included
    controller = { choice = ["proposed", "lewis"] }

An axis is a run option (case, controller, alpha, stop_time, step, output_interval, master,
engine) or an FMU variable of an instance of the loop (``plant``, ``controller``,
``trajectory``; array elements by FMI name, ``controller.Kp[1]``, ``plant.delta0[1,2]``); several
names joined with ``&`` form one axis. ``[[grid]]`` may be given several times: the runs are the
union of the grids (e.g. one grid per controller when they have different gains). With both a
grid and ``[random]``, every grid point is combined with each of the same n samples, so
compared runs see the same random draws. A name may appear once per grid-and-random
combination. Values of run options are checked when the spec is read (a spec error stops the
sweep before it starts); an FMU value the FMU rejects (unknown variable, out of range) makes
that run an error row.

Runs and results
----------------
Each run has an id derived from its complete scenario (a hash of the settings and every start
value; equal settings give the same id whatever spec they come from). ``DIR/runs.csv`` has one
row per run, appended as runs finish (in completion order), columns: ``run_id``, ``status``,
``message``, the run settings (case, controller, alpha, engine, master, stop_time, step,
output_interval), one column per swept FMU variable (empty when the run's grid does not set
it), every metric of ``flexarm run`` (`runner.run_scenario`; a metric per link ``name[i]``),
``warnings`` and ``fmus`` (a digest of the FMU files used). Status: that of the run
(completed, diverged, failed, interrupted), ``error`` when the run could not start (the message
says why: a rejected value, a missing FMU) and ``lost`` when the worker running it died.
The spec is copied to ``DIR/sweep.toml``.

``--resume`` continues a sweep in DIR: runs already in the table are skipped, rows with status
interrupted, lost or error are run again. A spec with more values (a finer grid, more samples) can be
resumed into the same DIR as long as it sweeps the same FMU variables: only the new runs run.

Workers and FMU files
---------------------
Runs are Dask (``dask.distributed``) tasks. Without ``--scheduler`` a LocalCluster of worker
processes with one thread each is started on this machine (default: one worker per CPU, at
most one per run): the FMUs are pythonfmu slaves living in the Python interpreter of the
process that loads them, so a process gains nothing from running two co-simulations at once.
With ``--scheduler ADDRESS`` the sweep runs on an existing cluster, whose workers should also
have one thread each (a worker process with more threads still runs one co-simulation at a
time)::

    dask scheduler                                        # on one machine
    dask worker tcp://HOST:8786 --nworkers 4 --nthreads 1 # on each machine, same Python environment
    flexarm sweep spec.toml --out DIR --scheduler tcp://HOST:8786 --fmus /shared/fmus

Every FMU is instantiated in the worker that runs the co-simulation, from the FMU files at the
absolute paths the client gives (``--fmus DIR``, or the project's FMUs built in build/fmus):
on a cluster the FMU directory must be on a filesystem shared by the client and all workers,
at the same path. The client sends the SHA-256 of each file with the run; a worker that cannot
read a file, or reads different bytes, records the run as an error instead of running other
models. ``DIR`` is written by the client only, except with ``keep_results`` where the workers
write ``DIR/runs/<run_id>/`` (then DIR must be shared too).
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import itertools
import json
import logging
import math
import os
import socket
import sys
import tempfile
import threading
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, TextIO, Tuple

import numpy as np

from flexarm.orchestration.cosim.progress import ProgressBar
from flexarm.orchestration.cosim.recorder import column_name
from flexarm.orchestration.cosim.system import VariableRef
from flexarm.orchestration.engines.metrics import LoopMetrics
from flexarm.orchestration.engines.runner import find_fmus, run_scenario
from flexarm.orchestration.engines.scenarios import LINKS, Scenario, make_scenario
from flexarm.orchestration.errors import COMPLETED, DIVERGED, INTERRUPTED, ConfigurationError

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

RUNS_CSV = "runs.csv"
SPEC_COPY = "sweep.toml"
RUNS_DIR = "runs"
ERROR, LOST = "error", "lost"
#: Statuses of rows that --resume runs again (an error row costs nothing to retry and may come
#: from a worker that could not read the FMUs).
RETRIED = (INTERRUPTED, LOST, ERROR)
#: Options of `make_scenario` an axis may change, with their types.
RUN_OPTIONS = {"case": int, "controller": str, "alpha": float, "stop_time": float, "step": float,
               "output_interval": float, "master": str, "engine": str}
#: Run settings in the table, from the run's metrics or, for a run that did not start, its scenario.
SETTINGS = ("case", "controller", "alpha", "engine", "master", "stop_time", "step", "output_interval")
#: Scalar results of `run_scenario` in the table, after the swept FMU variables.
OUTCOME = ("t_end", "macro_steps", "wall_time_s", "deflection_ratio_limit")
#: Metrics of `metrics.LoopMetrics` with one value per link (the others have one value per run).
PER_LINK_METRICS = ("rms_output_error", "rms_tip_error", "tail_max_output_error", "tail_max_tip_error",
                    "peak_torque", "peak_mode")
LINKED = "&"
DISTRIBUTIONS = ("uniform", "log_uniform", "integers", "choice")


# -- spec -------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Axis:
    """One swept quantity: a run option or FMU variable, or several names taking linked values."""

    label: str                  # as written in the spec
    names: Tuple[str, ...]      # run options or ``instance.variable``

    @classmethod
    def parse(cls, key: str) -> "Axis":
        names = tuple(n.strip() for n in key.split(LINKED))
        for name in names:
            if name not in RUN_OPTIONS:
                VariableRef.parse(name)
        if len(set(names)) != len(names):
            raise ConfigurationError(f"axis '{key}' names a variable twice")
        return cls(key, names)

    def assign(self, value: Any) -> Dict[str, Any]:
        """Name -> value for one value of the axis: a list gives one value per name, a scalar all."""
        if isinstance(value, list):
            if len(value) != len(self.names):
                raise ConfigurationError(f"axis '{self.label}': {value} has {len(value)} values for "
                                         f"{len(self.names)} names")
            return dict(zip(self.names, value))
        return {name: value for name in self.names}


@dataclass(frozen=True)
class Distribution:
    kind: str
    arguments: Tuple[Any, ...]

    def draw(self, rng: np.random.Generator) -> Any:
        if self.kind == "uniform":
            return float(rng.uniform(*self.arguments))
        if self.kind == "log_uniform":
            low, high = self.arguments
            return float(math.exp(rng.uniform(math.log(low), math.log(high))))
        if self.kind == "integers":
            return int(rng.integers(*self.arguments, endpoint=True))
        return self.arguments[int(rng.integers(len(self.arguments)))]


@dataclass(frozen=True)
class SweepSpec:
    """A parsed spec (see the module docstring); `source` is its TOML text."""

    source: str
    description: str
    keep_results: bool
    base: Dict[str, Any]
    base_values: Dict[str, Any]
    grids: Tuple[Tuple[Tuple[Axis, Tuple[Any, ...]], ...], ...]
    random_axes: Tuple[Tuple[Axis, Distribution], ...]
    samples: int
    seed: int

    @property
    def axes(self) -> List[Axis]:
        """Every swept axis, in the order of the spec, each once."""
        found = [axis for grid in self.grids for axis, _ in grid] + [axis for axis, _ in self.random_axes]
        return list(dict.fromkeys(found))

    @property
    def variable_columns(self) -> List[str]:
        """Table columns of the swept FMU variables."""
        names = [n for axis in self.axes for n in axis.names if n not in RUN_OPTIONS]
        return list(dict.fromkeys(variable_column(n) for n in names))


def variable_column(name: str) -> str:
    """Table column of the FMU variable ``instance.variable`` (the spelling of results.csv)."""
    ref = VariableRef.parse(name)
    return column_name(ref.instance, ref.name)


def _table(value: Any, where: str) -> Dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigurationError(f"{where} must be a table")
    return value


def _check_keys(table: Dict[str, Any], allowed: Sequence[str], where: str) -> None:
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise ConfigurationError(f"{where}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(allowed)})")


def _option(name: str, value: Any) -> Any:
    """A run option converted to its type (so 20 and 20.0 are the same stop time)."""
    kind = RUN_OPTIONS[name]
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not (isinstance(value, str) if kind is str else number and (kind is float or float(value).is_integer())):
        raise ConfigurationError(f"run option {name}: {value!r} is not a {kind.__name__}")
    return kind(value)


def _scalar_or_list(value: Any) -> bool:
    """A value an axis can take: a string, number or boolean, or a list of them (zipped names)."""
    scalar = (str, int, float, bool)
    return isinstance(value, scalar) or (isinstance(value, list) and all(isinstance(v, scalar) for v in value))


def _grid(table: Dict[str, Any], where: str) -> Tuple[Tuple[Axis, Tuple[Any, ...]], ...]:
    axes = []
    for key, values in table.items():
        if not isinstance(values, list) or not values:
            raise ConfigurationError(f"{where}: '{key}' needs a non-empty list of values")
        axis = Axis.parse(key)
        for value in values:
            if not _scalar_or_list(value):
                raise ConfigurationError(f"{where}: '{key}': {value!r} is not a string, number or list")
            axis.assign(value)
        axes.append((axis, tuple(values)))
    return tuple(axes)


def _distribution(key: str, value: Any) -> Distribution:
    if not isinstance(value, dict) or len(value) != 1 or next(iter(value)) not in DISTRIBUTIONS:
        choices = " | ".join(f"{d} = [...]" for d in DISTRIBUTIONS)
        raise ConfigurationError(f"[random] '{key}' must be one of {{ {choices} }}")
    kind, arguments = next(iter(value.items()))
    if not isinstance(arguments, list) or not arguments or not all(_scalar_or_list(a) for a in arguments):
        raise ConfigurationError(f"[random] '{key}': {kind} needs a list of values")
    if kind != "choice":
        if len(arguments) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in arguments) \
                or arguments[0] > arguments[1]:
            raise ConfigurationError(f"[random] '{key}': {kind} needs [low, high] numbers with low <= high")
        if kind == "log_uniform" and arguments[0] <= 0:
            raise ConfigurationError(f"[random] '{key}': log_uniform needs low > 0")
        if kind == "integers" and not all(isinstance(a, int) for a in arguments):
            raise ConfigurationError(f"[random] '{key}': integers needs whole-number bounds")
    return Distribution(kind, tuple(arguments))


def parse_spec(text: str, origin: str = "spec") -> SweepSpec:
    """Read a spec from TOML text; raises ConfigurationError naming what is wrong."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigurationError(f"{origin}: not valid TOML: {e}") from None
    _check_keys(data, ("description", "keep_results", "base", "grid", "random"), origin)
    base = dict(_table(data.get("base", {}), "[base]"))
    base_values = _table(base.pop("set", {}), "[base.set]")
    _check_keys(base, tuple(RUN_OPTIONS), "[base]")
    base = {name: _option(name, value) for name, value in base.items()}
    for name, value in base_values.items():
        VariableRef.parse(name)
        if isinstance(value, list) or not _scalar_or_list(value):
            raise ConfigurationError(f"[base.set] {name}: {value!r} is not a string, number or boolean")

    grids = data.get("grid", {})
    grids = [grids] if isinstance(grids, dict) else grids
    grids = tuple(_grid(_table(g, "[[grid]]"), "[grid]") for g in grids) or ((),)

    random = dict(_table(data.get("random", {}), "[random]"))
    samples, seed = random.pop("n", None), random.pop("seed", 0)
    if samples is not None and not random:
        raise ConfigurationError("[random] has no axis to sample")
    if random and (not isinstance(samples, int) or isinstance(samples, bool) or samples < 1):
        raise ConfigurationError("[random] needs n, the number of samples (a positive integer)")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigurationError("[random] seed must be a non-negative integer")
    random_axes = tuple((Axis.parse(key), _distribution(key, value)) for key, value in random.items())

    for grid in grids:
        names = [n for axis, _ in grid for n in axis.names] + [n for axis, _ in random_axes for n in axis.names]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ConfigurationError(f"{origin}: {', '.join(repeated)} swept twice in one grid (with [random])")
    keep = data.get("keep_results", False)
    if not isinstance(keep, bool):
        raise ConfigurationError(f"{origin}: keep_results must be true or false")
    return SweepSpec(source=text, description=str(data.get("description", "")).strip(), keep_results=keep,
                     base=base, base_values=base_values, grids=grids, random_axes=random_axes,
                     samples=samples or 0, seed=seed)


def load_spec(path: Path) -> SweepSpec:
    """Read the sweep spec (TOML, format in the module docstring) in file `path`.

    Returns the `SweepSpec`; raises ConfigurationError (one line) when the file cannot be read or
    the spec is not valid."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigurationError(f"cannot read sweep spec {path}: {e.strerror}") from None
    return parse_spec(text, str(path))


# -- runs -------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its id, the swept values (name -> value) and the scenario to run."""

    run_id: str
    point: Dict[str, Any]
    scenario: Scenario


def value_text(value: Any) -> str:
    """An FMU start value as text; a whole float is written as an integer, so that 0 and 0.0,
    the same start value of a Real, give the same run id (and stay valid for an Integer)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and value.is_integer() and abs(value) < 2 ** 53:
        return str(int(value))
    return repr(value) if isinstance(value, float) else str(value)


def run_id(scenario: Scenario) -> str:
    """Hash of every setting and start value of `scenario`: the identity of a run for --resume."""
    text = json.dumps(dataclasses.asdict(scenario), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _scenario(spec: SweepSpec, point: Dict[str, Any]) -> Scenario:
    options = dict(spec.base)
    values = {name: value_text(v) for name, v in spec.base_values.items()}
    for name, value in point.items():
        if name in RUN_OPTIONS:
            options[name] = _option(name, value)
        else:
            values[str(VariableRef.parse(name))] = value_text(value)
    if "case" not in options or "controller" not in options:
        raise ConfigurationError("a sweep needs a case and a controller, in [base] or as axes")
    case, controller, alpha = options.pop("case"), options.pop("controller"), options.pop("alpha", None)
    return make_scenario(case, controller, alpha, overrides=tuple(sorted(values.items())), **options)


def expand(spec: SweepSpec) -> List[SweepRun]:
    """The runs of `spec` in spec order (grids in turn; in a grid the last axis varies fastest;
    each grid point with every random sample), each run once."""
    rng = np.random.default_rng(spec.seed)
    samples = []
    for _ in range(spec.samples):
        sample: Dict[str, Any] = {}
        for axis, distribution in spec.random_axes:
            sample.update(axis.assign(distribution.draw(rng)))
        samples.append(sample)
    samples = samples or [{}]
    runs: Dict[str, SweepRun] = {}
    for grid in spec.grids:
        for values in itertools.product(*(values for _, values in grid)):
            grid_point = {}
            for (axis, _), value in zip(grid, values):
                grid_point.update(axis.assign(value))
            for sample in samples:
                point = {**grid_point, **sample}
                scenario = _scenario(spec, point)
                runs.setdefault(run_id(scenario), SweepRun(run_id(scenario), point, scenario))
    return list(runs.values())


# -- one run, in a worker ------------------------------------------------------------------------------

@dataclass(frozen=True)
class RunTask:
    """What a worker gets: plain values only. fmus: (model, absolute path, sha256) per FMU."""

    run_id: str
    scenario: Scenario
    fmus: Tuple[Tuple[str, str, str], ...]
    results_dir: Optional[str] = None


def file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def fmu_manifest(fmus: Mapping[str, Path]) -> Tuple[Tuple[str, str, str], ...]:
    """(model, absolute path, sha256) of every FMU, as sent to the workers."""
    return tuple((model, str(Path(path).resolve()), file_digest(path)) for model, path in sorted(fmus.items()))


def manifest_digest(manifest: Sequence[Tuple[str, str, str]]) -> str:
    """Short digest of a set of FMU files (their models and contents, not their paths)."""
    return hashlib.sha256(";".join(f"{m}={d}" for m, _, d in manifest).encode()).hexdigest()[:12]


def _worker_fmus(manifest: Sequence[Tuple[str, str, str]]) -> Dict[str, Path]:
    """The FMU files as this worker sees them, checked against the client's digests."""
    fmus = {}
    for model, path, digest in manifest:
        where = f"on worker host {socket.gethostname()}"
        try:
            found = file_digest(Path(path))
        except OSError as e:
            raise ConfigurationError(f"FMU {path} cannot be read {where} ({e.strerror}); the FMU directory "
                                     f"must be on a filesystem shared by the client and every worker") from None
        if found != digest:
            raise ConfigurationError(f"FMU {path} {where} differs from the client's file (sha256 {found[:12]} "
                                     f"instead of {digest[:12]})")
        fmus[model] = Path(path)
    return fmus


#: Held while a co-simulation runs in this process: on a worker with several threads the runs
#: take turns, because pythonfmu slaves of one process share its interpreter and concurrent
#: runs have been seen to mix up their FMU log messages.
_ONE_RUN_PER_PROCESS = threading.Lock()


def execute_run(task: RunTask) -> Dict[str, Any]:
    """Run one co-simulation (in a worker process) and return its metrics, or for a run that
    could not run at all ``{"status": "error", "message": why}``: a failed run is a result."""
    try:
        fmus = _worker_fmus(task.fmus)
        with _ONE_RUN_PER_PROCESS:
            if task.results_dir is not None:
                return run_scenario(task.scenario, Path(task.results_dir), fmus=fmus)
            with tempfile.TemporaryDirectory(prefix="flexarm-run-") as scratch:
                return run_scenario(task.scenario, Path(scratch), fmus=fmus)
    except ConfigurationError as e:
        return {"status": ERROR, "message": str(e)}
    except Exception as e:  # anything else an FMU or the master raises: recorded in its row
        return {"status": ERROR, "message": f"{type(e).__name__}: {e}"}


# -- the table ----------------------------------------------------------------------------------------

def metric_columns() -> List[str]:
    """Table columns of the metrics of `metrics.LoopMetrics`: each per-link metric as ``name[i]``."""
    return [f"{name}[{i}]" if name in PER_LINK_METRICS else name
            for name in LoopMetrics([], {}).result()
            for i in (range(1, LINKS + 1) if name in PER_LINK_METRICS else (0,))]


def table_columns(spec: SweepSpec) -> List[str]:
    return ["run_id", "status", "message", *SETTINGS, *spec.variable_columns, *OUTCOME,
            *metric_columns(), "warnings", "fmus"]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def table_row(run: SweepRun, outcome: Mapping[str, Any], fmus_digest: str) -> Dict[str, str]:
    """The table row of a run from what `execute_run` returned."""
    row: Dict[str, Any] = {"run_id": run.run_id, "status": outcome["status"], "message": outcome.get("message"),
                           "fmus": fmus_digest}
    for name in SETTINGS:
        row[name] = outcome[name] if name in outcome else getattr(run.scenario, name)
    for name, value in run.point.items():
        if name not in RUN_OPTIONS:
            row[variable_column(name)] = value
    for name, value in outcome.items():
        if isinstance(value, list) and name != "warnings":
            row.update({f"{name}[{i}]": v for i, v in enumerate(value, start=1)})
        elif name not in SETTINGS and not isinstance(value, (dict, list)):
            row[name] = value
    row["warnings"] = " | ".join(outcome.get("warnings", []))
    return {name: _cell(value) for name, value in row.items()}


def read_table(path: Path) -> Tuple[List[str], List[Dict[str, str]]]:
    """Header and rows of a runs table."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


class RunTable:
    """``runs.csv``: rows appended and flushed one by one, so an interrupted sweep keeps them."""

    def __init__(self, path: Path, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = list(columns)
        new = not self.path.exists()
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._file, self.columns, extrasaction="ignore")
        if new:
            self._writer.writeheader()
            self._file.flush()

    def append(self, row: Mapping[str, str]) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _rewrite(path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, str]]) -> None:
    """Replace the table by `rows` through a temporary file renamed into place."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    with os.fdopen(fd, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def runs_to_do(spec: SweepSpec, runs: Sequence[SweepRun], out_dir: Path, resume: bool) -> List[SweepRun]:
    """The `runs` of `spec` not yet in ``out_dir/runs.csv`` (rows to retry are dropped from it)."""
    path = Path(out_dir) / RUNS_CSV
    if not path.exists():
        return list(runs)
    if not resume:
        raise ConfigurationError(f"{path} exists: pass --resume to continue that sweep, or choose another --out")
    header, rows = read_table(path)
    columns = table_columns(spec)
    if header != columns:
        raise ConfigurationError(f"{path} has other columns than this sweep (swept FMU variables "
                                 f"{', '.join(spec.variable_columns) or 'none'}); use another --out")
    # a row cut short (the sweep killed while writing it) has missing cells: it is run again
    kept = [row for row in rows if row["status"] not in RETRIED and None not in row and None not in row.values()]
    if len(kept) < len(rows):
        _rewrite(path, columns, kept)
    done = {row["run_id"] for row in kept}
    return [run for run in runs if run.run_id not in done]


# -- progress -----------------------------------------------------------------------------------------

class SweepProgress:
    """Runs done (of which failed) and remaining, elapsed time, estimate: one line redrawn on a
    terminal, or one line per finished run into a log (`terminal` false)."""

    def __init__(self, total: int, stream: Optional[TextIO] = None, terminal: bool = True):
        self.stream = sys.stderr if stream is None else stream
        self.total = total
        self.terminal = terminal
        self.done = self.failed = 0
        self._wall0 = time.monotonic()

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        self.draw()

    def draw(self) -> None:
        elapsed = time.monotonic() - self._wall0
        left = self.total - self.done
        eta = f", ~{elapsed * left / self.done:.0f} s left" if self.done and left else ""
        counts = f"{self.done}/{self.total} done, {self.failed} failed, {left} remaining, {elapsed:.0f} s{eta}"
        if self.terminal:
            width = 30
            filled = int(round(width * self.done / max(self.total, 1)))
            self.stream.write(f"\rsweep [{'#' * filled}{'-' * (width - filled)}] {counts} ")
        elif self.done:
            self.stream.write(f"sweep: {counts}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.terminal:
            self.stream.write("\n")
            self.stream.flush()


class NoSweepProgress:
    def update(self, failed: bool) -> None:
        pass

    def draw(self) -> None:
        pass

    def close(self) -> None:
        pass


def _failed(status: str) -> bool:
    """A run without a result: neither completed nor diverged (divergence is a result)."""
    return status not in (COMPLETED, DIVERGED)


# -- the cluster and the sweep ------------------------------------------------------------------------------

def machine_workers() -> int:
    """CPUs this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@contextmanager
def dask_client(scheduler: Optional[str] = None, workers: Optional[int] = None) -> Iterator[Any]:
    """A dask.distributed Client: of the scheduler at `scheduler`, or of a LocalCluster of
    `workers` processes (default `machine_workers`) with one thread each, closed on exit."""
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        if workers is not None:
            raise ConfigurationError("--workers sizes a local cluster; a --scheduler's cluster has its own workers")
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as e:
            raise ConfigurationError(f"cannot connect to the Dask scheduler at {scheduler}: {e}") from None
        threads = client.nthreads()
        if any(n > 1 for n in threads.values()):
            print(f"flexarm: warning: some workers of {scheduler} have several threads, but a process runs one "
                  "co-simulation at a time; start workers with --nthreads 1", file=sys.stderr)
        with client:
            yield client
        return
    workers = machine_workers() if workers is None else workers
    if workers < 1:
        raise ConfigurationError(f"--workers must be at least 1, not {workers}")
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


@dataclass
class SweepReport:
    table: Path
    total: int       # runs of the spec
    skipped: int     # already in the table
    executed: int    # run now (a row each)
    failed: int      # of those, rows whose status is neither completed nor diverged
    wall_time_s: float


def execute(runs: Sequence[SweepRun], spec: SweepSpec, out_dir: Path, client: Any,
            fmus: Mapping[str, Path], progress=None) -> Tuple[int, int]:
    """Run `runs` on the cluster of `client`, appending a row to ``out_dir/runs.csv`` as each
    finishes; returns (rows written, failed). On KeyboardInterrupt the runs still in flight are
    cancelled (and have no row)."""
    from dask.distributed import as_completed

    out_dir = Path(out_dir)
    manifest = fmu_manifest(fmus)
    digest = manifest_digest(manifest)
    progress = NoSweepProgress() if progress is None else progress
    table = RunTable(out_dir / RUNS_CSV, table_columns(spec))
    token = uuid.uuid4().hex[:8]
    futures = {}
    for run in runs:
        results_dir = str((out_dir / RUNS_DIR / run.run_id).resolve()) if spec.keep_results else None
        future = client.submit(execute_run, RunTask(run.run_id, run.scenario, manifest, results_dir),
                               key=f"flexarm-run-{run.run_id}-{token}")
        futures[future.key] = (future, run)
    written = failed = 0
    progress.draw()
    try:
        for future in as_completed([f for f, _ in futures.values()]):
            run = futures[future.key][1]
            try:
                outcome = future.result()
            except Exception as e:  # the worker died (KilledWorker) or the task was lost
                outcome = {"status": LOST, "message": f"{type(e).__name__}: {e}"}
            future.release()
            table.append(table_row(run, outcome, digest))
            written += 1
            failed += _failed(outcome["status"])
            progress.update(_failed(outcome["status"]))
    finally:
        client.cancel([f for f, _ in futures.values() if not f.done()])
        table.close()
        progress.close()
    return written, failed


def run_sweep(spec: SweepSpec, out_dir: Path, *, fmus: Mapping[str, Path], client: Any = None,
              scheduler: Optional[str] = None, workers: Optional[int] = None, resume: bool = False,
              quiet: bool = True) -> SweepReport:
    """Run the sweep `spec` (`load_spec`) into `out_dir`: one row per run in ``runs.csv``.

    fmus: model name -> FMU file (`find_fmus`), read by every worker. client: a Dask client to use;
    otherwise a cluster is opened with `dask_client(scheduler, workers)` (a local one sized to the
    runs left when `scheduler` is None). resume: skip the runs already in ``out_dir/runs.csv``.
    quiet: no progress. Returns a `SweepReport` (counts of runs, wall time, the table's path).
    """
    out_dir = Path(out_dir)
    wall0 = time.perf_counter()
    runs = expand(spec)
    todo = runs_to_do(spec, runs, out_dir, resume)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / SPEC_COPY).write_text(spec.source)
    written = failed = 0
    if todo:
        progress = NoSweepProgress() if quiet else SweepProgress(len(todo), terminal=ProgressBar.wanted(quiet=False))
        if client is not None:
            written, failed = execute(todo, spec, out_dir, client, fmus, progress)
        else:
            if scheduler is None:
                workers = min(machine_workers() if workers is None else workers, len(todo))
            with dask_client(scheduler, workers) as own:
                written, failed = execute(todo, spec, out_dir, own, fmus, progress)
    return SweepReport(out_dir / RUNS_CSV, len(runs), len(runs) - len(todo), written, failed,
                       time.perf_counter() - wall0)


def _ready() -> bool:
    """Run on every worker before timing: unpickling it imports this module, thus the project."""
    return True


def sweep_throughput(n_workers: int, *, runs: Optional[int] = None, stop_time: float = 0.02,
                     fmus: Optional[Mapping[str, Path]] = None) -> float:
    """Runs per minute of a sweep on a local cluster of `n_workers` processes.

    The sweep is `runs` (default 4 per worker) copies of case 2 with the proposed controller
    over `stop_time` seconds, told apart by the controller's weight seed (its initial weights
    are zero, so every run does the same work). Timed from the first submission to the last
    row, after the cluster has started and imported the project in every worker.
    """
    runs = 4 * n_workers if runs is None else runs
    fmus = find_fmus(None) if fmus is None else fmus
    spec = parse_spec(f'[base]\ncase = 2\ncontroller = "proposed"\nstop_time = {stop_time!r}\n'
                      f'[grid]\n"controller.seed" = {list(range(runs))}\n', "throughput sweep")
    with tempfile.TemporaryDirectory(prefix="flexarm-sweep-") as scratch, \
            dask_client(workers=n_workers) as client:
        client.run(_ready)
        wall0 = time.perf_counter()
        execute(expand(spec), spec, Path(scratch), client, fmus)
        return 60.0 * runs / (time.perf_counter() - wall0)
