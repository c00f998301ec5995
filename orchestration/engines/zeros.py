"""Transmission zeros of the arm linearised at its start state, output y = theta + alpha d / l.

Output redefinition (paper section 3) exists because the true tip output of a flexible link is
non-minimum phase: its zero dynamics are unstable, so an inverting controller such as (8) cannot
make the tip error go to zero while keeping the arm's internal state bounded. Choosing alpha < 1
is meant to move the zeros into the left half plane. This module measures that on our plant:

    x_dot = A x + B tau,   y = C x       (Jacobians of ``ArmModel.derivative`` and of the output
                                          y = theta + alpha d / l, central differences at x_0, tau = 0)

The zeros are the finite generalised eigenvalues z of the Rosenbrock pencil

    [A  B] - z [I  0]
    [C  0]     [0  0],

i.e. the z where the system matrix loses rank (for a square system, det G(z) = 0 with
G(s) = C (sI - A)^-1 B). Right-half-plane zeros (Re z > 0) mean the output is non-minimum phase.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Tuple

import numpy as np
import scipy.linalg

from flexarm.fmus.plant.arm_model import ArmModel, ArmParameters
from flexarm.orchestration.engines.closed_loop import configured_slaves
from flexarm.orchestration.engines.scenarios import PLANT, Scenario

#: Step of the central differences (the state is O(1) rad, m; the dynamics are smooth).
JACOBIAN_STEP = 1e-6
#: A generalised eigenvalue (a, b) is finite when |b| > FINITE_RTOL |a|, i.e. |z| < 1 / FINITE_RTOL.
FINITE_RTOL = 1e-9
_START_STATE = ("theta0", "theta_dot0", "delta0", "delta_dot0")


@dataclass(frozen=True)
class Linearisation:
    """x_dot = A x + B tau, y = C x about the start state."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray


def plant_setup(scenario: Scenario) -> Tuple[ArmParameters, Dict[str, np.ndarray], float]:
    """(arm parameters, start-state arrays, alpha) of the plant instance of `scenario`.

    The plant slave is configured with the scenario's values (its case and overrides) through its
    validated setters, as the engines do (`closed_loop.configured_slaves`), and read back.
    """
    plant = configured_slaves(scenario)[PLANT]
    state = {name: np.array(getattr(plant, name), dtype=float) for name in _START_STATE}
    return plant.model.params, state, float(plant.alpha)


def _jacobian(function, at: np.ndarray) -> np.ndarray:
    columns = [(function(at + JACOBIAN_STEP * e) - function(at - JACOBIAN_STEP * e)) / (2 * JACOBIAN_STEP)
               for e in np.eye(at.size)]
    return np.column_stack(columns)


def linearise(model: ArmModel, x0: np.ndarray, alpha: float) -> Linearisation:
    """Jacobians of the arm's dynamics (tau as input) and of y = theta + alpha d / l at x0, tau = 0."""
    tau0 = np.zeros(2)
    return Linearisation(A=_jacobian(lambda x: model.derivative(x, tau0), x0),
                         B=_jacobian(lambda tau: model.derivative(x0, tau), tau0),
                         C=_jacobian(lambda x: model.outputs(x, alpha).y, x0))


def rosenbrock_pencil(lin: Linearisation) -> Tuple[np.ndarray, np.ndarray]:
    """(S, T) with S - z T the system matrix of `lin`."""
    n, m = lin.B.shape
    p = lin.C.shape[0]
    S = np.block([[lin.A, lin.B], [lin.C, np.zeros((p, m))]])
    T = scipy.linalg.block_diag(np.eye(n), np.zeros((p, m)))
    return S, T


def transmission_zeros(lin: Linearisation) -> np.ndarray:
    """Finite zeros of the square system `lin`, sorted by real part."""
    S, T = rosenbrock_pencil(lin)
    a, b = scipy.linalg.eigvals(S, T, homogeneous_eigvals=True)
    finite = np.abs(b) > FINITE_RTOL * np.abs(a)
    zeros = a[finite] / b[finite]
    return zeros[np.argsort(zeros.real)]


def scenario_zeros(scenario: Scenario) -> np.ndarray:
    """Zeros of the plant of `scenario` with its output redefinition factor alpha."""
    params, state, alpha = plant_setup(scenario)
    model = ArmModel(params)
    x0 = model.initial_state(state["theta0"], state["theta_dot0"], state["delta0"], state["delta_dot0"])
    return transmission_zeros(linearise(model, x0, alpha))


def zeros_summary(scenario: Scenario) -> Dict[str, object]:
    """JSON-ready zeros of `scenario`: all of them and the right-half-plane ones as [re, im] pairs."""
    zeros = scenario_zeros(scenario)

    def pairs(values) -> List[List[float]]:
        return [[float(z.real), float(z.imag)] for z in values]

    return {"alpha": plant_setup(scenario)[2], "zeros": pairs(zeros), "rhp_zeros": pairs(zeros[zeros.real > 0])}
