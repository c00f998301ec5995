"""The paper's claims (section 5) checked against the measured metrics, and ``report.md``.

Each claim is checked run by run from the numbers in the entries of `reproduce` (the metrics
of `metrics` plus ``t_rest``, ``deflection``, ``divergence``, ``zeros``); a run gives ``pass``,
``fail`` or ``n/a`` with the numbers in words. A claim is *not reproduced* when some run fails
it, else *not assessable* when some run cannot say (it diverged, or it is too short to show the
behaviour after the desired trajectory comes to rest), else *reproduced*. Each claim is read twice:
on the co-simulation runs, and on the reference runs (`reference_run`), where a co-simulation that
did not complete is replaced by the monolithic run of the same scenario, the loop without the
coupling; a divergence of a monolithic run counts against the stability claim.

Asymptotic claims (1-4) are read on the last quarter of the run (the tail window of `metrics`),
which must start after the desired trajectory has come to rest, so the tail shows the settled
behaviour rather than the transient. Thresholds, in the units of the tip angle:

* ZERO_TIP_ERROR: an error "goes to zero" when its tail maximum is at most this;
* SMALL_TIP_ERROR: a residual error is "small" when its tail maximum is at most this;
* VIBRATION_DECAY: vibration is "suppressed" when the tail maximum of each tip deflection |d_i|
  is at most this fraction of its peak over the run.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from flexarm.orchestration.engines.metrics import TAIL_FRACTION
from flexarm.orchestration.errors import COMPLETED, DIVERGED
from flexarm.orchestration.studies.divergence import ARM, COSIMULATION
from flexarm.orchestration.studies.figures import FIGURES, Entry

#: rad; 1 mrad is 0.5 mm at the tip of a 0.5 m link.
ZERO_TIP_ERROR = 1e-3
#: rad (about 3 degrees).
SMALL_TIP_ERROR = 0.05
VIBRATION_DECAY = 0.1
PASS, FAIL, NA = "pass", "fail", "n/a"
MONOLITHIC = "monolithic"
REPRODUCED, NOT_REPRODUCED, NOT_ASSESSABLE = "reproduced", "not reproduced", "not assessable"

Check = Callable[[Entry], Tuple[str, str]]


@dataclass(frozen=True)
class Claim:
    number: int
    paper: str                          # what the paper says
    measure: str                        # what is measured, in words
    applies: Callable[[Entry], bool]    # which runs the claim is about
    check: Check


def _worst(values: Optional[Sequence[float]]) -> Optional[float]:
    return None if not values or None in values else max(values)


def _ended(entry: Entry) -> str:
    """How a run that did not complete ended, e.g. 'diverged at t = 0.043 s'."""
    if entry.get("t_end") is None:
        return str(entry["status"])
    return f"{entry['status']} at t = {entry['t_end']:g} s"


def _is_monolithic(entry: Entry) -> bool:
    return entry.get("engine") == MONOLITHIC


def _the_run(entry: Entry) -> str:
    return "the monolithic run" if _is_monolithic(entry) else "the run"


def _not_settled(entry: Entry) -> Optional[str]:
    """Why the tail of `entry` cannot show settled behaviour, or None when it can."""
    if entry["status"] != COMPLETED:
        return f"{_the_run(entry)} {_ended(entry)}"
    tail_from = TAIL_FRACTION * float(entry["t_end"])   # the runs start at t = 0
    if entry.get("t_rest") is None:
        return f"the desired trajectory still moves at the end of the run (t = {entry['t_end']:g} s)"
    if tail_from < entry["t_rest"]:
        return (f"the run's last quarter starts at t = {tail_from:g} s, before the desired trajectory "
                f"comes to rest at t = {entry['t_rest']:g} s")
    return None


def _tail_tip_error(entry: Entry) -> Tuple[Optional[str], Optional[float]]:
    reason = _not_settled(entry)
    return reason, (None if reason else _worst(entry.get("tail_max_tip_error")))


def _check_zero_error(entry: Entry) -> Tuple[str, str]:
    reason, tail = _tail_tip_error(entry)
    if reason or tail is None:
        return NA, reason or "no tip error recorded"
    verdict = PASS if tail <= ZERO_TIP_ERROR else FAIL
    return verdict, f"tail max |y_d - y_tip| = {tail:.3g} rad ({'<=' if verdict == PASS else '>'} {ZERO_TIP_ERROR:g})"


def _check_small_residual(entry: Entry) -> Tuple[str, str]:
    reason, tail = _tail_tip_error(entry)
    if reason or tail is None:
        return NA, reason or "no tip error recorded"
    if tail <= ZERO_TIP_ERROR:
        return FAIL, f"tail max |y_d - y_tip| = {tail:.3g} rad: the error is eliminated (<= {ZERO_TIP_ERROR:g})"
    if tail > SMALL_TIP_ERROR:
        return FAIL, f"tail max |y_d - y_tip| = {tail:.3g} rad: the residual is not small (> {SMALL_TIP_ERROR:g})"
    return PASS, f"tail max |y_d - y_tip| = {tail:.3g} rad, in ({ZERO_TIP_ERROR:g}, {SMALL_TIP_ERROR:g}]"


def _check_nonzero_error(entry: Entry) -> Tuple[str, str]:
    reason, tail = _tail_tip_error(entry)
    if reason or tail is None:
        return NA, reason or "no tip error recorded"
    output = _worst(entry.get("tail_max_output_error"))
    fed_back = f"; of the redefined output y: {output:.3g} rad" if output is not None else ""
    verdict = PASS if tail > ZERO_TIP_ERROR else FAIL
    return verdict, (f"tail max |y_d - y_tip| = {tail:.3g} rad ({'>' if verdict == PASS else '<='} "
                     f"{ZERO_TIP_ERROR:g}){fed_back}")


def _check_vibration(entry: Entry) -> Tuple[str, str]:
    reason = _not_settled(entry)
    deflection = entry.get("deflection")
    if reason or not deflection:
        return NA, reason or "no tip deflection recorded"
    ratios = [tail / peak if peak > 0 else 0.0 for tail, peak in zip(deflection["tail_max"], deflection["peak"])]
    verdict = PASS if max(ratios) <= VIBRATION_DECAY else FAIL
    parts = ", ".join(f"link {i}: {tail:.3g} m of peak {peak:.3g} m ({ratio:.2g})" for i, (tail, peak, ratio)
                      in enumerate(zip(deflection["tail_max"], deflection["peak"], ratios), start=1))
    return verdict, f"tail max |d_i| against its peak: {parts}"


def _check_stable(entry: Entry) -> Tuple[str, str]:
    status = entry["status"]
    if status == COMPLETED:
        return PASS, f"{_the_run(entry)} is bounded up to the stop time t = {entry['t_end']:g} s"
    if status == DIVERGED and _is_monolithic(entry):
        return FAIL, f"the loop itself diverges: the monolithic run diverges at t = {entry['t_end']:g} s"
    if status == DIVERGED:
        evidence = entry.get("divergence")
        cls = evidence["classification"] if evidence else None
        text = f"diverged at t = {entry['t_end']:g} s; divergence classified '{cls or 'not examined'}'"
        return (FAIL if cls == ARM else NA), text
    return NA, f"{_the_run(entry)} {_ended(entry)}"


def _is_proposed(alpha_test: Callable[[float], bool]) -> Callable[[Entry], bool]:
    return lambda e: e["controller"] == "proposed" and alpha_test(float(e["alpha"]))


CLAIMS = (
    Claim(1, "With the proposed controller (8) the tip tracking error goes to zero asymptotically (alpha = 1).",
          f"max over both links of |y_d - y_tip| in the last quarter of the run <= {ZERO_TIP_ERROR:g} rad",
          _is_proposed(lambda a: a == 1.0), _check_zero_error),
    Claim(2, "With the controller (11) the tracking error cannot be eliminated, even though it is small.",
          f"the same tail maximum lies in ({ZERO_TIP_ERROR:g}, {SMALL_TIP_ERROR:g}] rad",
          lambda e: e["controller"] == "lewis", _check_small_residual),
    Claim(3, "When alpha is not equal to 1, nonzero tip tracking errors exist since the feedback signals are "
             "not the tip positions.",
          f"the same tail maximum > {ZERO_TIP_ERROR:g} rad for the proposed controller at alpha < 1",
          _is_proposed(lambda a: a < 1.0), _check_nonzero_error),
    Claim(4, "End-point vibration of the manipulator can be suppressed effectively.",
          f"tail maximum of each tip deflection |d_i| <= {VIBRATION_DECAY:g} x its peak over the run",
          lambda e: True, _check_vibration),
    Claim(5, "Both NN controllers can stabilize the closed-loop system of the flexible-link manipulator.",
          "every run stays bounded to its stop time; a divergence counts against the claim when its "
          "evidence puts it in the arm (classification 'arm'), else it leaves the claim open",
          lambda e: True, _check_stable),
)


def combine(outcomes: Sequence[str]) -> str:
    """Verdict of a claim from its runs' outcomes (no runs: not assessable)."""
    if FAIL in outcomes:
        return NOT_REPRODUCED
    if NA in outcomes or not outcomes:
        return NOT_ASSESSABLE
    return REPRODUCED


def reference_run(entry: Entry) -> Entry:
    """The run that best measures the loop of `entry`: the co-simulation itself unless it did not
    complete and the monolithic run of the same scenario exists (then that run, engine "monolithic")."""
    monolithic = (entry.get("divergence") or {}).get("monolithic") or {}
    if entry["status"] == COMPLETED or not monolithic.get("available"):
        return entry
    return {**{k: entry[k] for k in ("name", "case", "controller", "alpha")}, **monolithic, "engine": MONOLITHIC}


def _assess(claim: Claim, entries: Sequence[Entry]) -> Tuple[List[Dict[str, str]], str]:
    runs = [{"name": e["name"], "engine": e.get("engine", "cosim"), "outcome": outcome, "measured": text}
            for e in entries if claim.applies(e) for outcome, text in [claim.check(e)]]
    return runs, combine([r["outcome"] for r in runs])


def assess_claims(entries: Sequence[Entry]) -> List[Dict[str, object]]:
    """Every claim with its runs' outcomes and its verdict, read on the co-simulation runs
    (``runs``, ``verdict``) and on the reference runs of `reference_run` (``reference_runs``,
    ``reference_verdict``: a co-simulation that diverged replaced by its monolithic run)."""
    references = [reference_run(e) for e in entries]
    assessed = []
    for claim in CLAIMS:
        runs, verdict = _assess(claim, entries)
        reference_runs, reference_verdict = _assess(claim, references)
        assessed.append({"number": claim.number, "paper": claim.paper, "measure": claim.measure,
                         "runs": runs, "verdict": verdict,
                         "reference_runs": reference_runs, "reference_verdict": reference_verdict})
    return assessed


# ---- report.md ----------------------------------------------------------------------------------------
def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, (list, tuple)):
        return " / ".join(_fmt(v) for v in value)
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def _figures_of(name: str) -> str:
    return ", ".join(f"[{spec.stem}]({spec.stem}.png)" for spec in FIGURES if name in spec.names)


def _metrics_table(entries: Sequence[Entry]) -> List[str]:
    lines = ["| run | status | t_end (s) | t_invalid (s) | rms tip error (rad) | tail max tip error (rad) "
             "| peak torque (N m) | peak mode (m) | figures |",
             "|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        label = f"{e['name']} (monolithic)" if _is_monolithic(e) else e["name"]
        name = f"[{label}]({e['results_csv']})" if e.get("results_csv") else label
        lines.append(f"| {name} | {e['status']} | {_fmt(e.get('t_end'))} | {_fmt(e.get('t_invalid'))} "
                     f"| {_fmt(e.get('rms_tip_error'))} | {_fmt(e.get('tail_max_tip_error'))} "
                     f"| {_fmt(e.get('peak_torque'))} | {_fmt(e.get('peak_mode'))} "
                     f"| {'' if _is_monolithic(e) else _figures_of(e['name'])} |")
    return lines


def _zeros_text(entry: Entry) -> str:
    rhp = entry["zeros"]["rhp_zeros"]
    if not rhp:
        return "none"
    return ", ".join(f"{re:.4g}" + (f" {'+' if im >= 0 else '-'} {abs(im):.4g}j" if im else "") for re, im in rhp)


def _zeros_table(entries: Sequence[Entry]) -> List[str]:
    lines = ["| run | case | alpha | right-half-plane zeros (1/s) | finite zeros |", "|---|---|---|---|---|"]
    for e in entries:
        lines.append(f"| {e['name']} | {e['case']} | {e['alpha']:g} | {_zeros_text(e)} | {len(e['zeros']['zeros'])} |")
    return lines


def _monolithic_text(mono: Mapping[str, object]) -> str:
    if not mono.get("available"):
        return f"not available ({mono['reason']})"
    text = f"{_ended(mono)}" if mono["status"] != COMPLETED else f"completed to t = {mono['t_end']:g} s"
    text += (f"; tail max tip error {_fmt(mono.get('tail_max_tip_error'))} rad"
             f"; t_invalid {_fmt(mono.get('t_invalid'))} s; results in {mono['results_csv']}")
    return text + (f"; message: {mono['message']}" if mono.get("message") else "")


def _unfinished_section(entries: Sequence[Entry]) -> List[str]:
    """Each run that did not complete: when and how it ended, the deflection bound, the evidence."""
    unfinished = [e for e in entries if e["status"] != COMPLETED]
    if not unfinished:
        return ["Every run completed."]
    lines = []
    for e in unfinished:
        if e.get("t_end") is None:
            lines.append(f"- **{e['name']}**: {e['status']}.")
            continue
        t_invalid = e.get("t_invalid")
        bound = (f"the small-deflection bound (|d|/l > {_fmt(e.get('deflection_ratio_limit'))}) was passed "
                 f"before, at t = {t_invalid:g} s, so the model was outside its validity from then on"
                 if t_invalid is not None else "the small-deflection bound was not passed before")
        lines.append(f"- **{e['name']}** {_ended(e)} (step {e['step']:g} s); {bound}.")
        if e.get("message"):
            lines.append(f"  - Co-simulation message: {e['message']}")
        if e["status"] != DIVERGED:
            continue
        evidence = e.get("divergence")
        if evidence:
            lines.append(f"  - Monolithic run of the same scenario: {_monolithic_text(evidence['monolithic'])}.")
            if evidence.get("loop_eigenvalue_error"):
                lines.append(f"  - Loop eigenvalue estimate failed: {evidence['loop_eigenvalue_error']}")
            lines.append(f"  - Evidence: {evidence['reason']}.")
            lines.append(f"  - Classification: **{evidence['classification']}**.")
        else:
            lines.append("  - Not examined (the batch was interrupted first).")
        rhp = _zeros_text(e)
        if rhp != "none":
            here = (" Here the evidence points to the coupling instead."
                    if evidence and evidence["classification"] == COSIMULATION else "")
            lines.append(f"  - At alpha = {e['alpha']:g} the output is non-minimum phase at the start state "
                         f"(right-half-plane zeros at s = {rhp} 1/s), a property of the arm and its output "
                         "whatever the coupling: a controller that forces this output onto y_d can drive its "
                         f"unstable zero dynamics without bound.{here}")
        else:
            lines.append(f"  - At alpha = {e['alpha']:g} the linearised output has no right-half-plane zero at the "
                         "start state.")
    return lines


def _explicit_section(entries: Sequence[Entry]) -> List[str]:
    """What the explicit masters (the inputs held over each step) do on each case, beside the runs above."""
    rows = [(e["name"], run) for e in entries for _, run in sorted((e.get("explicit") or {}).items())]
    if not rows:
        return []
    lines = ["", "## The same runs with the explicit masters", "",
             "The torque held over each step at its value from the step's start (Jacobi, Gauss-Seidel), where the "
             "runs above hold the one consistent with the step's end:", "",
             "| run | master | status | t_end (s) | rms tip error (rad) | tail max tip error (rad) | message |",
             "|---|---|---|---|---|---|---|"]
    for name, run in rows:
        message = str(run.get("message") or "").replace("|", "/")
        lines.append(f"| [{name}]({run['results_csv']}) | {run['master']} | {run['status']} | {_fmt(run.get('t_end'))} "
                     f"| {_fmt(run.get('rms_tip_error'))} | {_fmt(run.get('tail_max_tip_error'))} | {message} |")
    return lines


def _claims_section(claims: Sequence[Mapping[str, Any]]) -> List[str]:
    lines = []
    for c in claims:
        lines += [f"### Claim {c['number']}: {c['verdict']}", "", f"- Paper: {c['paper']}",
                  f"- Measured: {c['measure']}."]
        lines += [f"  - {r['name']}: {r['outcome']} - {r['measured']}" for r in c["runs"]]
        lines += [f"- Verdict: **{c['verdict']}**"]
        substituted = [r for r in c["reference_runs"] if r["engine"] == MONOLITHIC]
        if substituted:
            lines += ["- With the monolithic run in place of each co-simulation that did not complete:"]
            lines += [f"  - {r['name']} (monolithic): {r['outcome']} - {r['measured']}" for r in substituted]
            lines += [f"- Verdict on these reference runs: **{c['reference_verdict']}**"]
        lines += [""]
    return lines


def render(summary: Mapping[str, Any]) -> str:
    """report.md from the summary written to DIR/metrics.json by `reproduce` (JSON values by name)."""
    settings, entries = summary["settings"], summary["scenarios"]
    lines = ["# Reproduction of section 5 (Tang, Sun, Sun, Hu, IJCAS 2006)", "",
             f"Co-simulation runs to t = {settings['stop_time']:g} s with communication step "
             f"{settings['step']:g} s, {settings['master']} master. Errors and torques are given per link "
             "(link 1 / link 2); tip error = y_d - y_tip with the true tip angle y_tip = theta + d / l; tail = "
             "last quarter of the run; t_invalid = first time |d|/l passed the small-deflection bound of the "
             "model.", "",
             "## Metrics", ""] + _metrics_table(entries)
    monolithic = [r for r in map(reference_run, entries) if _is_monolithic(r)]
    if monolithic:
        lines += ["", "Monolithic runs (the loop as one ODE under a stiff solver, no sample-and-hold) of the "
                  "scenarios whose co-simulation did not complete:", ""] + _metrics_table(monolithic)
    lines += _explicit_section(entries)
    lines += ["", "## Claims of the paper against this run", "",
              "Verdicts are computed from the numbers above: a claim is not reproduced when a run contradicts "
              "it, not assessable when a run cannot show it (it diverged, or ended before the desired "
              "trajectory came to rest early enough for its last quarter to show the settled behaviour). "
              "Where a co-simulation did not complete, the claim is also read on the monolithic run of the "
              "same scenario.", ""]
    lines += _claims_section(summary["claims"])
    lines += ["## Runs that did not complete", ""] + _unfinished_section(entries)
    lines += ["", "## Zeros of the linearised output y = theta + alpha d / l", "",
              "Transmission zeros of the arm linearised at its start state (all coordinates zero, tau = 0) from "
              "tau to y; a right-half-plane zero makes the output non-minimum phase.", ""] + _zeros_table(entries)
    return "\n".join(lines) + "\n"
