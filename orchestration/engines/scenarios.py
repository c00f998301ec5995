"""The paper's simulation cases (Tang, Sun, Sun, Hu, IJCAS 2006, section 5) as co-simulation systems.

The loop of Fig. 1 has three instances:

* ``trajectory`` (TipTrajectory): y_d, its first and second derivatives, per link;
* ``controller`` (NNTipController, the proposed controller (8), or LewisNNController, the
  extended Lewis controller (11)); the paper's gains are the FMUs' defaults;
* ``plant`` (FlexibleArm): the two-link flexible arm.

Connections, for each link i: trajectory.y_d[i], y_d_dot[i], y_d_ddot[i] -> the controller's
inputs of the same name; plant.y[i] -> controller.y[i]; plant.y_dot[i] -> controller.y_dot[i];
controller.tau[i] -> plant.tau[i].

Cases (plant parameters; D = damping * sqrt(K)):

* case 1: payload m_p = 0, J_p = 0, damping 0.2, alpha = 1 (Figs. 2-4);
* case 2: m_p = 0.01 kg, J_p = 0.0005 kg m^2, damping 0.6, alpha in {1, 0.8, 0.5} (Figs. 5-9).

Recorded: every connected output, every plant output and the controller's e, W_norm, V_norm.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Tuple

from flexarm.orchestration.cosim.system import Connection, SystemSpec, VariableRef
from flexarm.orchestration.errors import ConfigurationError

LINKS = 2
TRAJECTORY, CONTROLLER, PLANT = "trajectory", "controller", "plant"
TRAJECTORY_MODEL, PLANT_MODEL = "TipTrajectory", "FlexibleArm"
CONTROLLER_MODELS = {"proposed": "NNTipController", "lewis": "LewisNNController"}
#: The engines a scenario can run on (`runner.ENGINES` maps each to its function).
ENGINE_NAMES = ("cosim", "monolithic")

DEFAULT_STOP_TIME = 20.0
#: Communication step of the co-simulation.
DEFAULT_STEP = 1e-4
#: Time between written rows when it is a whole number of steps (else every step is written).
DEFAULT_OUTPUT_INTERVAL = 1e-3
DEFAULT_MASTER = "implicit"
#: The master of a run with step control when none is given (step control varies the step of an
#: explicit master; the implicit master keeps its step).
STEP_CONTROL_MASTER = "gauss-seidel"


@dataclass(frozen=True)
class Case:
    number: int
    m_p: float          # payload mass, kg
    J_p: float          # payload inertia, kg m^2
    damping: float      # D = damping * sqrt(K)
    alphas: Tuple[float, ...]   # output redefinition factors the paper shows; the first is the default


CASES: Dict[int, Case] = {
    1: Case(1, m_p=0.0, J_p=0.0, damping=0.2, alphas=(1.0,)),
    2: Case(2, m_p=0.01, J_p=0.0005, damping=0.6, alphas=(1.0, 0.8, 0.5)),
}


@dataclass(frozen=True)
class Scenario:
    """One run of the loop; plain values only, so it can be sent to a worker process.

    overrides: (``instance.variable``, value text) pairs applied after the case's parameters.
    record: extra variables to record (``instance.variable``, base names allowed).
    output_interval: None for DEFAULT_OUTPUT_INTERVAL (or every step when that is not a
        whole number of steps).
    step_tolerance: None for fixed steps; else the relative tolerance of the communication step
        control (`step_control`) on the plant's outputs, `step` being the largest step.
    """

    case: int
    controller: str
    alpha: float
    stop_time: float = DEFAULT_STOP_TIME
    step: float = DEFAULT_STEP
    output_interval: Optional[float] = None
    master: str = DEFAULT_MASTER
    engine: str = "cosim"
    overrides: Tuple[Tuple[str, str], ...] = ()
    record: Tuple[str, ...] = ()
    step_tolerance: Optional[float] = None

    @property
    def controller_model(self) -> str:
        return CONTROLLER_MODELS[self.controller]

    @property
    def name(self) -> str:
        """A short file-name-safe label, e.g. ``case2_proposed_alpha0.8``."""
        return f"case{self.case}_{self.controller}_alpha{self.alpha:g}"

    def effective_output_interval(self) -> Optional[float]:
        return default_output_interval(self.step) if self.output_interval is None else self.output_interval

    def values(self) -> Dict[VariableRef, str]:
        """Start values: the case's plant parameters and alpha, then the overrides."""
        case = CASES[self.case]
        values = {VariableRef(PLANT, "m_p"): repr(case.m_p), VariableRef(PLANT, "J_p"): repr(case.J_p),
                  VariableRef(PLANT, "damping"): repr(case.damping), VariableRef(PLANT, "alpha"): repr(self.alpha)}
        for name, value in self.overrides:
            values[VariableRef.parse(name)] = value
        return values

    def system(self, fmus: Mapping[str, Path]) -> SystemSpec:
        """The loop of Fig. 1 built from FMU files given by model name."""
        models = {TRAJECTORY: TRAJECTORY_MODEL, CONTROLLER: self.controller_model, PLANT: PLANT_MODEL}
        missing = [m for m in models.values() if m not in fmus]
        if missing:
            raise ConfigurationError(f"no FMU for model(s) {', '.join(missing)} (have {', '.join(sorted(fmus))})")
        return SystemSpec(
            instances={instance: Path(fmus[model]) for instance, model in models.items()},
            connections=loop_connections(),
            values=self.values(),
            record=[VariableRef(CONTROLLER, n) for n in ("e", "W_norm", "V_norm")]
                   + [VariableRef.parse(r) for r in self.record],
            record_outputs_of=[PLANT],
            inquire=[VariableRef(PLANT, "deflection_ratio_limit")],
        )


def default_output_interval(step: float) -> Optional[float]:
    """DEFAULT_OUTPUT_INTERVAL when it is a whole number of steps, else None (every step is written)."""
    if not (math.isfinite(step) and step > 0):
        return None      # the master rejects the step itself
    every = round(DEFAULT_OUTPUT_INTERVAL / step)
    return DEFAULT_OUTPUT_INTERVAL if every >= 1 and abs(every * step - DEFAULT_OUTPUT_INTERVAL) \
        <= 1e-9 * DEFAULT_OUTPUT_INTERVAL else None


def loop_connections() -> List[Connection]:
    def link(src: str, out: str, dst: str, inp: str, i: int) -> Connection:
        return Connection(VariableRef(src, f"{out}[{i}]"), VariableRef(dst, f"{inp}[{i}]"))

    connections = []
    for i in range(1, LINKS + 1):
        connections += [link(TRAJECTORY, s, CONTROLLER, s, i) for s in ("y_d", "y_d_dot", "y_d_ddot")]
        connections += [link(PLANT, s, CONTROLLER, s, i) for s in ("y", "y_dot")]
        connections.append(link(CONTROLLER, "tau", PLANT, "tau", i))
    return connections


def make_scenario(case: int, controller: str, alpha: Optional[float] = None, **options) -> Scenario:
    """The scenario of paper case `case` (1 or 2) with `controller` (``"proposed"``, eq. 8, or
    ``"lewis"``, eq. 11) at output redefinition factor `alpha` (default: the case's first, 1).

    options: any other field of `Scenario` (``stop_time``, ``step``, ``master``, ``engine``,
    ``output_interval``, ``overrides``, ``record``, ``step_tolerance``); with ``step_tolerance`` and
    no ``master``, the master is `STEP_CONTROL_MASTER`.
    Returns the `Scenario`; raises ConfigurationError for an unknown case, controller or engine.
    """
    if case not in CASES:
        raise ConfigurationError(f"unknown case {case} (the paper has cases {', '.join(map(str, CASES))})")
    if controller not in CONTROLLER_MODELS:
        raise ConfigurationError(f"unknown controller '{controller}' (choose from {', '.join(CONTROLLER_MODELS)})")
    engine = options.get("engine", "cosim")
    if engine not in ENGINE_NAMES:
        raise ConfigurationError(f"unknown engine '{engine}' (choose from {', '.join(ENGINE_NAMES)})")
    if options.get("step_tolerance") is not None:
        if engine != "cosim":
            raise ConfigurationError("step control applies to the co-simulation engine only")
        options.setdefault("master", STEP_CONTROL_MASTER)
    return Scenario(case, controller, CASES[case].alphas[0] if alpha is None else float(alpha), **options)


def paper_scenarios(**options) -> List[Scenario]:
    """The runs behind Figs. 2-9: case 1 with both controllers; case 2 with Lewis's at alpha = 1
    and the proposed one at every alpha.

    options: fields of `Scenario` applied to every run (e.g. ``stop_time``, ``step``).
    Returns the six `Scenario` values in the order of the figures.
    """
    runs = [make_scenario(1, "lewis", **options), make_scenario(1, "proposed", **options),
            make_scenario(2, "lewis", **options)]
    runs += [make_scenario(2, "proposed", alpha, **options) for alpha in CASES[2].alphas]
    return runs
