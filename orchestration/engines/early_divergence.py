"""Why an explicit-master run blew up in its first steps, said in its message.

Holding a torn input over a communication step h (the Jacobi and Gauss-Seidel masters) is explicit
Euler on the loop through it: stable only while h <= 2 / |lambda_max|, lambda_max the loop's fastest
eigenvalue. A run of the paper's loop that diverges within `EARLY_STEPS` steps with an explicit
master gets, appended to its message, the estimate of lambda_max at the start
(`monolithic.loop_eigenvalue_estimate`, when the monolithic engine is installed), the largest step
that estimate allows, and the ways out: the implicit master, a smaller step, the monolithic engine.
When the estimate allows the step, the message says so instead: the hold is then not the reason.
"""
from __future__ import annotations

import importlib
import importlib.util
from typing import Optional

from flexarm.orchestration.cosim.implicit_master import IMPLICIT
from flexarm.orchestration.cosim.master import Outcome
from flexarm.orchestration.engines.scenarios import Scenario
from flexarm.orchestration.errors import DIVERGED

#: A run that diverges within this many communication steps blew up in its first steps.
EARLY_STEPS = 10
MONOLITHIC_MODULE = f"{__package__}.monolithic"


def stability_step_limit(eigenvalue: Optional[float]) -> Optional[float]:
    """2 / |lambda_max|: the largest communication step for which holding the inputs is stable."""
    return None if eigenvalue is None or eigenvalue == 0 else 2.0 / abs(eigenvalue)


def explain(scenario: Scenario, outcome: Outcome) -> None:
    """Append the explanation of the module docstring to the message of `outcome`, a run of
    `scenario`, if it is an explicit-master run that diverged in its first steps."""
    if scenario.master == IMPLICIT or outcome.status != DIVERGED or outcome.macro_steps > EARLY_STEPS:
        return
    if importlib.util.find_spec(MONOLITHIC_MODULE) is None:
        return
    try:
        eigenvalue = abs(float(importlib.import_module(MONOLITHIC_MODULE).loop_eigenvalue_estimate(scenario)))
    except Exception as error:  # an estimate that cannot be made leaves the run's own message as it is
        outcome.warnings.append(f"no loop eigenvalue estimate for the divergence message: {error}")
        return
    limit = stability_step_limit(eigenvalue)
    if limit is None or scenario.step <= limit:
        outcome.message += (f". The loop's fastest eigenvalue at the start, about {eigenvalue:.3g} 1/s, allows "
                            f"holding the inputs over the step {scenario.step:g} s (up to 2/|lambda| = "
                            f"{limit:.3g} s), so the hold of the {scenario.master} master is not the reason")
        return
    outcome.message += (f". Why: the {scenario.master} master holds the controller's torque over each step, "
                        f"explicit Euler on the loop, whose fastest eigenvalue at the start is about "
                        f"{eigenvalue:.3g} 1/s: stable only for steps up to 2/|lambda| = {limit:.3g} s, and the "
                        f"step is {scenario.step:g} s. Options: --master implicit (the torque consistent with "
                        f"the step's end), a --step below {limit:.2g} s, or --engine monolithic")
