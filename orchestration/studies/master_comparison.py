"""``flexarm masters``: every co-simulation master against the monolithic engine on the five accuracy
targets of the implicit master (docs/cosimulation.md, "The masters against the continuous loop").

Each target is one paper scenario, one measure and one bound:

1. Lewis, case 2, alpha = 1, 20 s: max |y - y_monolithic| over 0.01-2 s <= 0.01 rad (the run must
   complete, as the monolithic one does);
2. Lewis, case 1, alpha = 1: the run diverges, as the monolithic one does, within 25 % of its time;
3. proposed, case 1, alpha = 0, 2 s: max |y - y_monolithic| over 0.01-2 s <= 0.005 rad;
4. proposed, case 2, alpha = 0.5, 1 s: RMS of joint 2's velocity over 0.5-1 s <= 5 rad/s (the
   monolithic run's is under 1 rad/s; held sgn chatter makes it tens of rad/s);
5. as 3 at a step of 1e-3 s: completes, max |y - y_monolithic| over 0.01-2 s <= 0.02 rad.

The first 10 ms are left out of the errors: joint 2 closes its start error of 1 rad in about 4 ms
and then relays, where any sampled loop differs from the continuous one. Errors are taken on the
rows both runs write (every 1 ms) up to where both reached; a run that ends before its window does
not meet a target that asks it to complete.

`compare_masters` runs the monolithic reference and each master (`MASTERS`) of each target, in
`workers` processes, and writes ``DIR/<target>/<engine or master>/results.csv`` and their metrics,
``DIR/masters.csv`` (one row per target and master) and ``DIR/masters.md`` (the table of
docs/cosimulation.md). ``scale`` < 1 shortens every stop time and window (a quick check, whose
numbers are not the targets').
"""
from __future__ import annotations

import csv
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Tuple

import numpy as np

from flexarm.orchestration.engines.results_file import Results, read_results
from flexarm.orchestration.engines.runner import RESULTS_CSV, find_fmus, run_scenario, write_text
from flexarm.orchestration.engines.scenarios import Scenario, make_scenario
from flexarm.orchestration.errors import COMPLETED, DIVERGED

#: The masters compared, explicit first (the reader sees the coupling's effect), and the reference.
MASTERS = ("jacobi", "gauss-seidel", "implicit")
MONOLITHIC = "monolithic"
#: Rows every 1 ms, on which the errors are taken.
OUTPUT_INTERVAL = 1e-3
#: The relay phase of joint 2 at the start, left out of the errors.
SKIP = 0.01

MAX_ERROR, END_TIME, RMS_VELOCITY = "max \\|y - y_mono\\| (rad)", "t_end / t_end_mono - 1", "RMS joint 2 velocity (rad/s)"


@dataclass(frozen=True)
class Target:
    number: int
    title: str
    scenario: Scenario
    measure: str                  # MAX_ERROR, END_TIME or RMS_VELOCITY
    window: Tuple[float, float]   # s, where the measure is taken
    bound: float                  # the measure's largest allowed (absolute) value

    @property
    def name(self) -> str:
        return f"target_{self.number}"


def _scenario(case: int, controller: str, alpha: float, stop_time: float, step: float = 1e-4) -> Scenario:
    return make_scenario(case, controller, alpha, stop_time=stop_time, step=step, output_interval=OUTPUT_INTERVAL)


TARGETS = (
    Target(1, "Lewis, case 2, alpha = 1", _scenario(2, "lewis", 1.0, 20.0), MAX_ERROR, (SKIP, 2.0), 0.01),
    Target(2, "Lewis, case 1, alpha = 1 (the arm diverges)", _scenario(1, "lewis", 1.0, 2.0), END_TIME,
           (0.0, 2.0), 0.25),
    Target(3, "proposed, case 1, alpha = 0", _scenario(1, "proposed", 0.0, 2.0), MAX_ERROR, (SKIP, 2.0), 0.005),
    Target(4, "proposed, case 2, alpha = 0.5", _scenario(2, "proposed", 0.5, 1.0), RMS_VELOCITY, (0.5, 1.0),
           5.0),
    Target(5, "proposed, case 1, alpha = 0", _scenario(1, "proposed", 0.0, 2.0, step=1e-3),
           MAX_ERROR, (SKIP, 2.0), 0.02),
)


def scaled(target: Target, scale: float) -> Target:
    """`target` with its stop time and window times `scale` (the skipped start kept)."""
    if scale == 1.0:
        return target
    low, high = target.window
    return replace(target, scenario=replace(target.scenario, stop_time=target.scenario.stop_time * scale),
                   window=(low if low == SKIP else low * scale, high * scale))


def max_error(run: Results, reference: Results, window: Tuple[float, float]) -> float:
    """Largest |y_i - y_i monolithic| over both links, on the rows of `window` that both runs wrote
    (a run that stops writes its last row at the time it stopped, off the common grid)."""
    t = np.intersect1d(np.round(run.time, 9), np.round(reference.time, 9))
    t = t[(t >= window[0]) & (t <= window[1] + 1e-12)]
    if not t.size:
        return math.nan
    mine, theirs = (np.isin(np.round(r.time, 9), t) for r in (run, reference))
    return float(max(np.max(np.abs(run[f"plant.y[{i}]"][mine] - reference[f"plant.y[{i}]"][theirs]))
                     for i in (1, 2)))


def rms_velocity(run: Results, window: Tuple[float, float], link: int = 2) -> float:
    """RMS of joint `link`'s velocity over the rows of `window`."""
    keep = (run.time >= window[0]) & (run.time <= window[1] + 1e-12)
    return float(np.sqrt(np.mean(run[f"plant.theta_dot[{link}]"][keep] ** 2))) if keep.any() else math.nan


def assess(target: Target, run: Mapping[str, object], reference: Mapping[str, object], out_dir: Path) -> Dict[str, object]:
    """One row of the table: the run's measure on `target` and whether it meets the bound.

    run, reference: the metrics of the run and of the monolithic run (``status``, ``t_end``).
    """
    end, stop = float(run["t_end"]), target.scenario.stop_time       # type: ignore[arg-type]
    reference_end = float(reference["t_end"])                         # type: ignore[arg-type]
    value: float
    if target.measure == END_TIME:
        value = end / reference_end - 1.0
        met = run["status"] == reference["status"] == DIVERGED and abs(value) <= target.bound
    else:
        results = read_results(out_dir / run_dir(target, str(run["label"])) / RESULTS_CSV)
        reached = end >= target.window[1] - 1e-9
        if target.measure == RMS_VELOCITY:
            value = rms_velocity(results, target.window)
        else:
            reference_results = read_results(out_dir / run_dir(target, MONOLITHIC) / RESULTS_CSV)
            value = max_error(results, reference_results, target.window)
        complete = run["status"] == COMPLETED or (run["status"] == reference["status"] and end >= stop - 1e-9)
        met = bool(reached and complete and math.isfinite(value) and abs(value) <= target.bound)
    scenario = f"{target.title}, {stop:g} s, step {target.scenario.step:g} s"
    return {"target": target.number, "scenario": scenario, "master": run["label"], "status": run["status"],
            "t_end": end, "stop_time": stop, "measure": target.measure, "value": value, "bound": target.bound,
            "met": bool(met), "monolithic_status": reference["status"], "monolithic_t_end": reference_end,
            "macro_steps": run.get("macro_steps")}


def run_dir(target: Target, label: str) -> Path:
    return Path(target.name, label)


def _run(target: Target, label: str, out_dir: Path, fmus: Mapping[str, Path]) -> Dict[str, object]:
    scenario = (replace(target.scenario, engine=MONOLITHIC) if label == MONOLITHIC
                else replace(target.scenario, master=label))
    metrics = run_scenario(scenario, out_dir / run_dir(target, label), fmus=fmus)
    return {**metrics, "label": label}


def compare_masters(out_dir: Path, fmus: Optional[Mapping[str, Path]] = None, *, workers: int = 2,
                    scale: float = 1.0, targets: Optional[List[int]] = None,
                    say=lambda line: print(line, file=sys.stderr, flush=True)) -> List[Dict[str, object]]:
    """Run every target's monolithic reference and masters; write and return the table's rows."""
    fmus = find_fmus(None) if fmus is None else fmus
    chosen = [scaled(t, scale) for t in TARGETS if targets is None or t.number in targets]
    labels = (MONOLITHIC,) + MASTERS
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {(t.number, label): pool.submit(_run, t, label, out_dir, fmus) for t in chosen for label in labels}
        done: Dict[Tuple[int, str], Dict[str, object]] = {}
        for key, future in futures.items():
            done[key] = future.result()
            say(f"masters: target {key[0]}, {key[1]}: {done[key]['status']} at t = {done[key]['t_end']:g} s")
    rows = [assess(t, done[(t.number, m)], done[(t.number, MONOLITHIC)], out_dir) for t in chosen for m in MASTERS]
    write_table(out_dir, rows)
    return rows


def write_table(out_dir: Path, rows: List[Dict[str, object]]) -> None:
    """``masters.csv`` and ``masters.md`` in `out_dir`."""
    with open(out_dir / "masters.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = ["| target | scenario | measure (bound) | monolithic | " + " | ".join(MASTERS) + " |",
             "|---|---|---|---|" + "---|" * len(MASTERS)]
    for number in sorted({int(r["target"]) for r in rows}):   # type: ignore[call-overload]
        mine = {r["master"]: r for r in rows if r["target"] == number}
        first = next(iter(mine.values()))
        reference = f"{first['monolithic_status']} at {float(first['monolithic_t_end']):.4g} s"  # type: ignore[arg-type]
        cells = [_cell(mine[m]) for m in MASTERS]
        lines.append(f"| {number} | {first['scenario']} | {first['measure']} (<= {first['bound']:g}) | {reference} | "
                     + " | ".join(cells) + " |")
    write_text(out_dir / "masters.md", "\n".join(lines) + "\n")


def _cell(row: Mapping[str, object]) -> str:
    value = float(row["value"])                                        # type: ignore[arg-type]
    shown = "-" if not math.isfinite(value) else f"{value:.2g}"
    end = "" if row["status"] == COMPLETED else f", {row['status']} at {float(row['t_end']):.4g} s"  # type: ignore[arg-type]
    return f"{shown}{end} {'(met)' if row['met'] else '(not met)'}"
