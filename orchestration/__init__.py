"""flexarm-cosim's orchestration: everything around the FMUs, in layers that import downwards only.

``cli`` (the ``flexarm`` command) -> ``studies`` (reproduce, report, figures, sweeps, bench) and
``interop`` (SSP, closed-loop FMU, conformance checks) -> ``engines`` (scenarios, runner, monolithic
engine, metrics) -> ``cosim`` (system plan, FMU instances, master algorithms, step control) and
``packaging`` (building the FMUs) -> ``flexarm.fmus``. `errors` holds the exception types and run
statuses that every layer shares.

The public Python API is re-exported here (imported on first use, so that importing one layer never
loads the others)::

    from flexarm.orchestration import make_scenario, run_scenario
    metrics = run_scenario(make_scenario(2, "proposed", alpha=0.5, stop_time=2.0), "out")
"""
from __future__ import annotations

import importlib
from typing import Any

#: Public name -> module defining it.
_API = {
    "Scenario": "engines.scenarios",
    "make_scenario": "engines.scenarios",
    "paper_scenarios": "engines.scenarios",
    "run_scenario": "engines.runner",
    "find_fmus": "engines.runner",
    "build_fmus": "packaging.build",
    "reproduce": "studies.reproduce",
    "load_spec": "studies.sweep.spec",
    "run_sweep": "studies.sweep.cluster",
    "write_ssp": "interop.ssp",
    "run_ssp": "interop.ssp_run",
    "write_container_fmu": "interop.container",
    "ConfigurationError": "errors",
}

__all__ = sorted(_API)


def __getattr__(name: str) -> Any:
    if name not in _API:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_API[name]}"), name)


def __dir__():
    return sorted(list(globals()) + __all__)
