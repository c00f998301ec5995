"""``flexarm reproduce``: every run of the paper's section 5, evidence on the runs that diverged,
Figs. 2-9 and a report that sets the paper's claims beside the measured numbers.

Layout of the output directory DIR:

* ``DIR/<scenario>/results.csv``, ``metrics.json``: each run of `scenarios.paper_scenarios`
  (co-simulation, the default master), for a run that diverged ``DIR/<scenario>/monolithic/`` (the
  same scenario under the monolithic engine, when that engine is installed), and
  ``DIR/<scenario>/<master>/`` the same scenario with each explicit master (`EXPLICIT_MASTERS`),
  so the report shows what the coupling does;
* ``DIR/fig2.png`` .. ``fig9.png`` (`figures`), ``DIR/report.md`` (`report`);
* ``DIR/metrics.json``: {"settings", "scenarios": [per run: its metrics, ``results_csv`` relative
  to DIR, ``t_rest``, ``deflection``, ``zeros`` and, if it diverged, ``divergence`` (with the
  monolithic run's metrics, ``t_rest`` and ``deflection``) and ``explicit`` (per explicit master,
  its run's `EXPLICIT_SUMMARY`)], "claims"}.

The runs go to a pool of worker processes started with "spawn", so each loads its own FMUs
(pythonfmu keeps one Python state per process); the FMU files are found or built once, before.
"""
from __future__ import annotations

import concurrent.futures as futures
import importlib
import importlib.util
import json
import multiprocessing
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, TypedDict

import numpy as np

from flexarm.orchestration.cosim.master import MASTERS as EXPLICIT_MASTERS
from flexarm.orchestration.engines.results_file import read_results
from flexarm.orchestration.engines.runner import METRICS_JSON, RESULTS_CSV, run_scenario, write_json
from flexarm.orchestration.engines.scenarios import DEFAULT_STEP, DEFAULT_STOP_TIME, Scenario, paper_scenarios
from flexarm.orchestration.engines.zeros import zeros_summary
from flexarm.orchestration.errors import DIVERGED, NOT_RUN, ConfigurationError
from flexarm.orchestration.studies import figures, report
from flexarm.orchestration.studies.divergence import classify
from flexarm.orchestration.studies.output_lock import output_lock

SUMMARY_JSON = "metrics.json"
REPORT_MD = "report.md"
MONOLITHIC_DIR = "monolithic"
MONOLITHIC_MODULE = "flexarm.orchestration.engines.monolithic"
#: What the summary keeps of the monolithic run's metrics (all of them are in its own metrics.json).
MONOLITHIC_SUMMARY = ("engine", "status", "t_end", "stop_time", "step", "message", "t_invalid", "rms_tip_error",
                      "tail_max_tip_error", "tail_max_output_error", "peak_torque", "peak_mode", "wall_time_s")
#: What the summary keeps of the runs with the explicit masters.
EXPLICIT_SUMMARY = ("master", "status", "t_end", "message", "rms_tip_error", "tail_max_tip_error", "peak_torque",
                    "wall_time_s")
#: Status of a scenario that was never run (the batch was interrupted before it started).
CLI_DESCRIPTION = ("Run every case of the paper's section 5 in parallel processes (DIR/<run>/results.csv and "
                   "metrics.json), examine each run that diverges (monolithic run, loop eigenvalue against the "
                   "step), draw DIR/fig2.png .. fig9.png and write DIR/metrics.json and DIR/report.md, which "
                   "sets each claim of the paper beside the measured numbers.")
#: While runs go on, a progress line at least this often (s).
HEARTBEAT_S = 60.0


# ---- work done in the worker processes ---------------------------------------------------------------
#: in a worker: the queue on which it announces each task it starts
_started: Optional[multiprocessing.Queue[str]] = None
RUN, EVIDENCE, EXPLICIT = "run", "evidence", "explicit"


def _task_label(kind: str, name: str) -> str:
    return name if kind == RUN else f"{name} ({kind})"


def _announce(kind: str, name: str) -> None:
    """Tell the parent that this worker starts the task `kind` of scenario `name`."""
    assert _started is not None, "a task runs outside a worker that _init_worker prepared"
    _started.put(_task_label(kind, name))


def _init_worker(started: multiprocessing.Queue[str]) -> None:
    """Workers leave Ctrl-C to the run in progress (`master.StopRequest`) and to the parent, and
    announce the tasks they start on `started`, so the parent knows what is running."""
    global _started
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _started = started


def _cosim_task(scenario: Scenario, out_dir: Path, fmus: Mapping[str, Path]) -> Dict[str, object]:
    _announce(RUN, scenario.name)
    return run_scenario(scenario, out_dir, fmus=fmus, quiet=True)


def _explicit_task(scenario: Scenario, master: str, out_dir: Path, fmus: Mapping[str, Path]) -> Dict[str, object]:
    _announce(f"{EXPLICIT} {master}", scenario.name)
    return explicit_entry(scenario.name, master, run_scenario(replace(scenario, master=master), out_dir / master,
                                                              fmus=fmus, quiet=True))


def explicit_entry(name: str, master: str, metrics: Mapping[str, object]) -> Dict[str, object]:
    """The summary of the run of scenario `name` with the explicit master `master`."""
    return {**{k: metrics.get(k) for k in EXPLICIT_SUMMARY},
            "results_csv": Path(name, master, RESULTS_CSV).as_posix()}


def _explicit_masters(scenario: Scenario) -> List[str]:
    return [m for m in EXPLICIT_MASTERS if m != scenario.master]


def _evidence_task(scenario: Scenario, cosim: Dict[str, object], out_dir: Path,
                   fmus: Mapping[str, Path]) -> Dict[str, object]:
    _announce(EVIDENCE, scenario.name)
    return divergence_evidence(scenario, cosim, out_dir, fmus)


def divergence_evidence(scenario: Scenario, cosim: Dict[str, object], out_dir: Path,
                        fmus: Optional[Mapping[str, Path]]) -> Dict[str, object]:
    """Monolithic run and loop eigenvalue of a scenario whose co-simulation diverged, and the verdict.

    The monolithic run goes to ``out_dir/monolithic``; with `fmus` None it is not run but read
    from there (`reuse`).
    """
    evidence: Dict[str, object] = {}
    monolithic = eigenvalue = None
    if importlib.util.find_spec(MONOLITHIC_MODULE) is None:
        evidence["monolithic"] = {"available": False, "reason": "the monolithic engine is not installed"}
        evidence["loop_eigenvalue"] = None
    else:
        module = importlib.import_module(MONOLITHIC_MODULE)
        mono_dir = out_dir / MONOLITHIC_DIR
        try:
            if fmus is None:
                monolithic = json.loads((mono_dir / METRICS_JSON).read_text())
            else:
                monolithic = run_scenario(replace(scenario, engine="monolithic"), mono_dir, fmus=fmus, quiet=True)
            evidence["monolithic"] = {"available": True,
                                      **{k: monolithic.get(k) for k in MONOLITHIC_SUMMARY},
                                      "results_csv": Path(scenario.name, MONOLITHIC_DIR, RESULTS_CSV).as_posix()}
        except Exception as error:  # recorded as evidence: one failed check must not end the batch
            monolithic = None
            evidence["monolithic"] = {"available": False, "reason": f"the monolithic run failed: {error}"}
        try:
            eigenvalue = abs(float(module.loop_eigenvalue_estimate(scenario)))
        except Exception as error:  # as above
            evidence["loop_eigenvalue_error"] = str(error)
        evidence["loop_eigenvalue"] = eigenvalue
    evidence.update(classify(cosim, monolithic, eigenvalue))
    return evidence


# ---- the batch -----------------------------------------------------------------------------------------
class _Progress:
    """One line on stderr per finished run, and a heartbeat while runs go on."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.wall0 = time.monotonic()

    def say(self, text: str) -> None:
        if not self.quiet:
            print(f"[{time.monotonic() - self.wall0:6.0f} s] {text}", file=sys.stderr, flush=True)


def _not_run(s: Scenario) -> Dict[str, object]:
    return {"status": NOT_RUN, "stop_time": s.stop_time, "step": s.step, "case": s.case,
            "controller": s.controller, "alpha": s.alpha}


def run_all(scenarios: List[Scenario], out_dir: Path, fmus: Mapping[str, Path], workers: int,
            progress: _Progress) -> Dict[str, Dict[str, object]]:
    """Run every scenario, then the evidence of each diverged one; {name: entry}.

    An entry is the run's metrics plus ``divergence`` for a diverged run. On a first Ctrl-C the
    runs not yet started are dropped (status `NOT_RUN`), the running ones stop at the end of
    their step and keep what they computed.
    """
    entries = {s.name: _not_run(s) for s in scenarios}
    context = multiprocessing.get_context("spawn")
    started = context.Queue()
    with futures.ProcessPoolExecutor(max_workers=max(1, min(workers, len(scenarios))), mp_context=context,
                                     initializer=_init_worker, initargs=(started,)) as pool:
        try:
            _collect(pool, scenarios, out_dir, fmus, entries, started, progress)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return entries


def _collect(pool, scenarios, out_dir, fmus, entries, started, progress) -> None:
    """The body of `run_all`: submit (the runs with the default master first, then those with the
    explicit masters), wait, record, submit the evidence of diverged runs."""
    by_name = {s.name: s for s in scenarios}
    pending: Dict[futures.Future, tuple] = {}
    begun, ended = set(), set()  # task labels announced by the workers, and those whose result came
    interrupted = False
    for s in scenarios:
        pending[pool.submit(_cosim_task, s, out_dir / s.name, fmus)] = (RUN, s.name)
    for s in scenarios:
        for m in _explicit_masters(s):
            pending[pool.submit(_explicit_task, s, m, out_dir / s.name, fmus)] = (f"{EXPLICIT} {m}", s.name)
    total = len(pending)
    done = 0

    while pending:
        try:
            finished, _ = futures.wait(pending, timeout=HEARTBEAT_S, return_when=futures.FIRST_COMPLETED)
        except KeyboardInterrupt:
            if interrupted:
                raise
            interrupted = True
            for future in pending:
                future.cancel()
            progress.say("interrupted: waiting for the running runs to stop (Ctrl-C again to abort)")
            continue
        while not started.empty():
            begun.add(started.get())
        for future in finished:
            kind, name = pending.pop(future)
            if future.cancelled():
                continue
            result = future.result()
            done += 1
            ended.add(_task_label(kind, name))
            if kind == RUN:
                entries[name] = {**result, "explicit": entries[name].get("explicit", {})}
                line = f"{name}: {result['status']} at t = {result['t_end']:g} s"
                if result["status"] == DIVERGED and not interrupted:
                    pending[pool.submit(_evidence_task, by_name[name], result, out_dir / name, fmus)] = \
                        (EVIDENCE, name)
                    total += 1
            elif kind.startswith(EXPLICIT):
                entries[name].setdefault("explicit", {})[result["master"]] = result
                line = f"{name} ({result['master']}): {result['status']} at t = {result['t_end']:g} s"
            else:
                entries[name]["divergence"] = result
                line = f"{name}: divergence classified '{result['classification']}'"
            progress.say(f"{done}/{total} done, {len(begun - ended)} running - {line}")
        if not finished:
            progress.say(f"{done}/{total} done, running: {', '.join(sorted(begun - ended))}")


def deflection_evidence(csv_path: Path) -> Dict[str, object]:
    """From a results file: when the desired trajectory comes to rest and how the tip deflection decays.

    t_rest: first written time from which every trajectory.y_d_dot[i] stays zero to the end
    (None if it is still moving at the end). deflection: per link, the peak |plant.d[i]| over
    the run and its max over the last quarter (the tail window of `metrics`).
    """
    results = read_results(csv_path)
    links = (1, 2)
    t = results.time
    if not t.size:
        return {"t_rest": None, "deflection": None}
    moving = np.any([np.abs(results[f"trajectory.y_d_dot[{i}]"]) > 0 for i in links], axis=0)
    t_rest = None
    if not moving[-1]:
        still_from = int(np.flatnonzero(moving)[-1]) + 1 if moving.any() else 0
        t_rest = float(t[still_from])
    tail = results.tail()
    d = [np.abs(results[f"plant.d[{i}]"]) for i in links]
    return {"t_rest": t_rest, "deflection": {"peak": [float(v.max()) for v in d],
                                             "tail_max": [float(v[tail].max()) for v in d]}}


def stored_runs(scenarios: List[Scenario], out_dir: Path) -> Dict[str, Dict[str, object]]:
    """The entries of `run_all` rebuilt from the runs already in `out_dir` (none is run again; the
    divergence evidence is recomputed from the stored monolithic runs)."""
    entries = {}
    for s in scenarios:
        path = out_dir / s.name / METRICS_JSON
        if not path.is_file():
            entries[s.name] = _not_run(s)
            continue
        entry = json.loads(path.read_text())
        if (entry["stop_time"], entry["step"]) != (s.stop_time, s.step):
            raise ConfigurationError(f"{path} is a run to t = {entry['stop_time']:g} s with step {entry['step']:g} s, "
                                     f"not {s.stop_time:g} s and {s.step:g} s: pass its --stop-time and --step")
        if entry["status"] == DIVERGED:
            entry["divergence"] = divergence_evidence(s, entry, out_dir / s.name, None)
        entry["explicit"] = {m: explicit_entry(s.name, m, json.loads(path.read_text()))
                             for m in _explicit_masters(s)
                             for path in [out_dir / s.name / m / METRICS_JSON] if path.is_file()}
        entries[s.name] = entry
    return entries


class Summary(TypedDict):
    """What `reproduce` writes to metrics.json: the runs' settings, one entry per scenario (its
    metrics, evidence and files, JSON values by name) and the paper's claims with their verdicts."""
    settings: Dict[str, object]
    scenarios: List[Dict[str, Any]]
    claims: List[Dict[str, Any]]


def reproduce(out_dir: Path, fmus: Optional[Mapping[str, Path]], *, stop_time: float = DEFAULT_STOP_TIME,
              step: float = DEFAULT_STEP, workers: Optional[int] = None, quiet: bool = True) -> Summary:
    """Run the six scenarios of section 5 into `out_dir` and write Figs. 2-9, DIR/metrics.json and
    DIR/report.md.

    fmus: model name -> FMU file (`find_fmus`); None runs nothing and rebuilds everything from the
    runs already in `out_dir` (`stored_runs`). stop_time, step: of every run. workers: runs in
    parallel processes (default: the number of CPUs). quiet: no progress lines.
    Returns the summary written to metrics.json (runs, evidence, the paper's claims and verdicts).
    Raises ConfigurationError when another command is writing into `out_dir` (`output_lock`).
    """
    with output_lock(out_dir, "flexarm reproduce"):
        return _reproduce(Path(out_dir), fmus, stop_time, step, workers, quiet)


def _reproduce(out_dir: Path, fmus: Optional[Mapping[str, Path]], stop_time: float, step: float,
               workers: Optional[int], quiet: bool) -> Summary:
    workers = workers or os.cpu_count() or 1
    progress = _Progress(quiet)
    scenarios = paper_scenarios(stop_time=stop_time, step=step)
    if fmus is None:
        progress.say(f"reading the runs in {out_dir}")
        entries = stored_runs(scenarios, out_dir)
    else:
        progress.say(f"{len(scenarios)} runs to t = {stop_time:g} s, step {step:g} s, {workers} worker(s)")
        entries = run_all(scenarios, out_dir, fmus, workers, progress)
    summary_entries = []
    for s in scenarios:
        entry: Dict[str, Any] = {"name": s.name, **entries[s.name], "zeros": zeros_summary(s)}
        csv_path = out_dir / s.name / RESULTS_CSV
        if entry["status"] != NOT_RUN and csv_path.is_file():
            entry["results_csv"] = Path(s.name, RESULTS_CSV).as_posix()
            entry["metrics_json"] = Path(s.name, METRICS_JSON).as_posix()
            entry.update(deflection_evidence(csv_path))
        monolithic = entry.get("divergence", {}).get("monolithic", {})
        if monolithic.get("available") and (out_dir / monolithic["results_csv"]).is_file():
            monolithic.update(deflection_evidence(out_dir / monolithic["results_csv"]))
        summary_entries.append(entry)
    summary: Summary = {"settings": {"stop_time": stop_time, "step": step, "workers": workers,
                            "master": scenarios[0].master},
               "scenarios": summary_entries, "claims": report.assess_claims(summary_entries)}
    write_json(out_dir / SUMMARY_JSON, summary)
    for path in figures.draw_all(summary_entries, out_dir):
        progress.say(f"wrote {path}")
    (out_dir / REPORT_MD).write_text(report.render(summary))
    progress.say(f"wrote {out_dir / SUMMARY_JSON} and {out_dir / REPORT_MD}")
    return summary
