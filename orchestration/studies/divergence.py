"""Why did a co-simulation run diverge: the arm's closed loop itself, or the coupling?

Two pieces of evidence are weighed for a run that diverged in co-simulation:

* the same scenario run by the monolithic engine (the whole loop as one ODE under a stiff
  solver, no sample-and-hold): if it diverges too, at a similar time, the closed loop of the
  arm is unstable whatever the coupling;
* the loop eigenvalue estimate lambda_max of the closed loop against the communication step h:
  holding a signal over a step is like explicit Euler on that loop, which is unstable when
  h > 2 / |lambda_max| (an explicit master's hold; the implicit master's is not explicit Euler).

Verdicts, each with the reason in words:

* ``arm``: the monolithic run diverges too, at a similar time;
* ``co-simulation``: h > 2 / |lambda_max| and the monolithic run stays bounded up to the stop
  time, or diverges too but only well after the co-simulation (the coupling's divergence comes
  first; the arm's own one is then part of the evidence, for the claims about stability);
* ``undetermined``: anything else.
"""
from __future__ import annotations

from typing import Any, Dict, Mapping, Optional

from flexarm.orchestration.cosim.implicit_master import IMPLICIT
from flexarm.orchestration.engines.early_divergence import stability_step_limit
from flexarm.orchestration.errors import COMPLETED, DIVERGED

ARM, COSIMULATION, UNDETERMINED = "arm", "co-simulation", "undetermined"
#: Two divergence times are similar when they differ by at most this fraction of the later one...
SIMILAR_TIME_RTOL = 0.25
#: ...or by at most this many communication steps (divergences right after the start).
SIMILAR_TIME_STEPS = 10


def similar_times(t1: float, t2: float, step: float) -> bool:
    return abs(t1 - t2) <= max(SIMILAR_TIME_RTOL * max(t1, t2), SIMILAR_TIME_STEPS * step)


def classify(cosim: Mapping[str, Any], monolithic: Optional[Mapping[str, Any]],
             eigenvalue: Optional[float]) -> Dict[str, object]:
    """Verdict on a diverged co-simulation run.

    cosim: its metrics (status, t_end, step, stop_time; JSON values as metrics.json holds them, the
    numbers read with float). monolithic: metrics of the monolithic
    run of the same scenario, or None when there is none. eigenvalue: lambda_max estimate (its
    modulus is used), or None when there is none.
    Returns {"classification", "reason", "step", "stability_step_limit"}.
    """
    step, t_cosim = float(cosim["step"]), float(cosim["t_end"])
    limit = stability_step_limit(eigenvalue)
    implicit = cosim.get("master") == IMPLICIT
    unstable_hold = limit is not None and step > limit and not implicit
    if implicit:
        hold = "the implicit master holds the inputs consistent with each step's end, not those of its start"
    elif limit is None or eigenvalue is None:       # no eigenvalue, no limit (stability_step_limit)
        hold = "no loop eigenvalue estimate"
    else:
        hold = (f"step h = {step:g} s {'>' if unstable_hold else '<='} 2/|lambda_max| = {limit:.3g} s "
                f"(|lambda_max| = {abs(eigenvalue):.3g} 1/s): holding the inputs over a step is "
                f"{'unstable' if unstable_hold else 'stable'} for that loop")
    verdict = UNDETERMINED
    if monolithic is None:
        mono = "no monolithic run"
    elif monolithic["status"] == DIVERGED:
        t_mono = float(monolithic["t_end"])
        similar = similar_times(t_mono, t_cosim, step)
        mono = (f"the monolithic run diverges too, at t = {t_mono:g} s "
                f"({'similar to' if similar else 'unlike'} the co-simulation's t = {t_cosim:g} s)")
        if similar:
            verdict = ARM
        elif t_mono > t_cosim and unstable_hold:
            verdict = COSIMULATION
            mono += ", so the co-simulation diverges long before the arm does"
    elif monolithic["status"] == COMPLETED:
        mono = f"the monolithic run stays bounded up to its stop time {float(monolithic['t_end']):g} s"
        verdict = COSIMULATION if unstable_hold else UNDETERMINED
    else:
        mono = f"the monolithic run ended {monolithic['status']} at t = {float(monolithic['t_end']):g} s"
    return {"classification": verdict, "reason": f"{mono}; {hold}", "step": step,
            "stability_step_limit": limit}
