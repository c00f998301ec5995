"""A sweep spec: the TOML file read and checked (`parse_spec`, `load_spec`), and its runs (`expand`).

The format is in the docstring of the `flexarm.orchestration.studies.sweep` package. A spec error
is a `ConfigurationError` raised before any run starts; each run's id is a hash of its complete
scenario, so equal settings give the same id whatever spec they come from (``--resume`` relies on it).
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from flexarm.orchestration.cosim.recorder import column_name
from flexarm.orchestration.cosim.system import VariableRef
from flexarm.orchestration.engines.scenarios import Scenario, make_scenario
from flexarm.orchestration.errors import ConfigurationError

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

#: Options of `make_scenario` an axis may change, with their types.
RUN_OPTIONS = {"case": int, "controller": str, "alpha": float, "stop_time": float, "step": float,
               "output_interval": float, "master": str, "engine": str}
LINKED = "&"
DISTRIBUTIONS = ("uniform", "log_uniform", "integers", "choice")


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
            low, high = self.arguments            # whole numbers, low <= high (`_distribution`)
            return int(rng.integers(low, high, endpoint=True))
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


def _values_swept(spec: SweepSpec, axis: Axis) -> List[Any]:
    """Every grid value of `axis` in `spec`, each once."""
    found: List[Any] = []
    for grid in spec.grids:
        for other, values in grid:
            found += [v for v in values if other == axis and v not in found]
    return found


def differences(old: SweepSpec, new: SweepSpec) -> List[str]:
    """What `new` changes in `old` that decides its runs, in words: settings and start values of
    [base], the axes, grid values no longer swept, the random draws (more values or samples are
    no difference: they only add runs)."""
    found = []
    for section, before, after in (("[base]", old.base, new.base), ("[base.set]", old.base_values, new.base_values)):
        for name in sorted(set(before) | set(after)):
            if before.get(name) != after.get(name):
                found.append(f"{section} {name} {before.get(name, 'unset')} -> {after.get(name, 'unset')}")
    old_axes, new_axes = old.axes, new.axes
    removed = [a.label for a in old_axes if a not in new_axes]
    added = [a.label for a in new_axes if a not in old_axes]
    if removed:
        found.append(f"no longer swept: {', '.join(removed)}")
    if added:
        found.append(f"newly swept: {', '.join(added)}")
    for axis in (a for a in old_axes if a in new_axes):
        gone = [v for v in _values_swept(old, axis) if v not in _values_swept(new, axis)]
        if gone:
            found.append(f"{axis.label} = {', '.join(map(str, gone))} no longer in a grid")
    if old.random_axes and new.random_axes:
        if old.seed != new.seed:
            found.append(f"[random] seed {old.seed} -> {new.seed}")
        if new.samples < old.samples:
            found.append(f"[random] n {old.samples} -> {new.samples}")
        drawn = dict(new.random_axes)
        for axis, distribution in old.random_axes:
            if axis in drawn and drawn[axis] != distribution:
                found.append(f"[random] {axis.label} {distribution.kind} {list(distribution.arguments)} -> "
                             f"{drawn[axis].kind} {list(drawn[axis].arguments)}")
    return found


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
