"""Figures and a summary of a sweep: ``flexarm sweep --plot DIR``.

Reads ``DIR/sweep.toml`` (the axes) and ``DIR/runs.csv`` (`sweep.table`) and writes:

* ``metrics_vs_<axis>.png`` for every numeric axis that varies: the tail tip error and the RMS
  tip error of each link against that axis, one curve per value of the categorical axes (e.g.
  one per controller) and of the other numeric axes (e.g. one per alpha, up to `MAX_SERIES`
  per group, else unjoined points) over the completed runs, and a strip below with the status
  of every run (completed, diverged, failed) on each curve;
* ``stability_map.png`` for the groups with two or more varying numeric axes: a grid over the
  first two, one panel per group, each cell coloured by the tail tip error of a completed run or
  marked ``div`` (diverged) or ``fail`` (failed, error, lost); when more axes vary, a cell
  shows the worst of its runs. ``*`` marks runs whose deflection left the small-deflection
  model's range (``t_invalid``);
* ``summary.md``: runs by status, per group the run with the lowest tail tip error, a table of
  the runs (up to `MAX_TABLE_ROWS`), the messages of failed runs, and the figures.

Tail tip error of a run: max over the links of ``tail_max_tip_error[i]``, the largest
|y_d - y_tip| over the last quarter of the run (`metrics`).
"""
from __future__ import annotations

import math
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Dict, List, Optional, Sequence, Tuple, Union

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.ticker import NullLocator  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.typing import HashableList

from flexarm.orchestration.engines.runner import write_text  # noqa: E402
from flexarm.orchestration.engines.scenarios import LINKS  # noqa: E402
from flexarm.orchestration.errors import ConfigurationError, ResultsWriteError  # noqa: E402
from flexarm.orchestration.studies.sweep.spec import RUN_OPTIONS, SweepSpec, load_spec, variable_column  # noqa: E402
from flexarm.orchestration.studies.sweep.table import RUNS_CSV, SPEC_COPY, read_table  # noqa: E402

SUMMARY_MD = "summary.md"
MAP_PNG = "stability_map.png"
MAX_TABLE_ROWS = 60
#: Panels per row of the stability map.
MAP_COLUMNS = 2
#: Most curves one group gives in a plot against one axis (one per value of the other axes).
MAX_SERIES = 6
BOUNDED = ("completed",)
FAILED_STATUSES = ("failed", "error", "lost", "interrupted")


@dataclass(frozen=True)
class PlotAxis:
    label: str          # as written in the spec
    column: str         # table column giving the coordinate (the axis's first name)
    numeric: bool
    coordinate: str     # what a plot axis shows: the first name, and the names set with it


def _number(text: str) -> Optional[float]:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _all_known(values: Sequence[Optional[float]]) -> Optional[List[float]]:
    """`values` if none of them is None, else None."""
    known = [v for v in values if v is not None]
    return known if len(known) == len(values) else None


def tail_tip_error(row: Dict[str, str]) -> Optional[float]:
    values = _all_known([_number(row.get(f"tail_max_tip_error[{i}]", "")) for i in range(1, LINKS + 1)])
    return max(values) if values else None


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", label).strip("_")


def _axes(spec: SweepSpec, rows: Sequence[Dict[str, str]]) -> List[PlotAxis]:
    axes = []
    for axis in spec.axes:
        first = axis.names[0]
        column = first if first in RUN_OPTIONS else variable_column(first)
        values = [row.get(column, "") for row in rows if row.get(column, "") != ""]
        coordinate = first + (f" (with {', '.join(axis.names[1:])})" if len(axis.names) > 1 else "")
        axes.append(PlotAxis(axis.label, column, all(_number(v) is not None for v in values), coordinate))
    return axes


def _group_key(row: Dict[str, str], categorical: Sequence[PlotAxis]) -> str:
    return ", ".join(f"{a.label}={row.get(a.column, '')}" for a in categorical) or "all runs"


def _varying(rows: Sequence[Dict[str, str]], axes: Sequence[PlotAxis]) -> List[PlotAxis]:
    return [a for a in axes if len({row.get(a.column, "") for row in rows} - {""}) > 1]


def _coordinate(row: Dict[str, str], axis: PlotAxis) -> Optional[float]:
    """The run's value on a numeric axis, or None when the run's grid does not set it."""
    return _number(row.get(axis.column, ""))


def _short(label: str) -> str:
    """An axis label without its instance names, for legends: "controller.Kp[1]" -> "Kp[1]"."""
    return re.sub(r"\b[A-Za-z_]\w*\.(?=[A-Za-z_])", "", label)


def _series(axis: PlotAxis, groups: Dict[str, List[Dict[str, str]]], numeric: Sequence[PlotAxis],
            categorical: Sequence[PlotAxis]) -> List[Tuple[str, List[Dict[str, str]], bool]]:
    """The curves of a plot against `axis`: (label, rows, joined). A group whose other numeric axes
    take at most `MAX_SERIES` combinations gives one joined curve per combination (e.g. one per
    alpha in a plot against the payload); a group with more gives unjoined points. Labels are the
    group's categorical values and the other axes' values, e.g. "proposed, cosim, alpha=0.5"."""
    series = []
    for rows in groups.values():
        if all(_coordinate(r, axis) is None for r in rows):
            continue                 # a group whose grid does not sweep this axis has no curve
        name = [rows[0].get(a.column, "") for a in categorical]
        others = _varying(rows, [a for a in numeric if a != axis])
        combinations: Dict[Tuple[str, ...], List[Dict[str, str]]] = {}
        for row in rows:
            combinations.setdefault(tuple(row.get(a.column, "") for a in others), []).append(row)
        if len(combinations) > MAX_SERIES:
            series.append((", ".join(name) or "all runs", rows, False))
            continue
        for values, members in sorted(combinations.items(), key=lambda item: [_number(v) or 0 for v in item[0]]):
            label = ", ".join(name + [f"{_short(a.label)}={v}" for a, v in zip(others, values) if v != ""])
            series.append((label or "all runs", members, True))
    return series


def _metrics_vs(axis: PlotAxis, groups: Dict[str, List[Dict[str, str]]], numeric: Sequence[PlotAxis],
                categorical: Sequence[PlotAxis], path: Path) -> None:
    """Tail and RMS tip errors of the completed runs per link against `axis`, and below them a
    strip with the status of every run (one row per curve), since a run that diverged or failed
    has no error over the whole time to show."""
    curves = _series(axis, groups, numeric, categorical)
    metrics = [("tail_max_tip_error", "tail max |y_d - y_tip| (rad)"), ("rms_tip_error", "RMS tip error (rad)")]
    mosaic: List[HashableList[str]] = [[f"{metric}[{link}]" for link in range(1, LINKS + 1)] for metric, _ in metrics]
    mosaic.append(["status" for _ in range(LINKS)])
    fig, panels = plt.subplot_mosaic(mosaic, figsize=(5 * LINKS + 1, 8.5 + 0.22 * len(curves)), layout="constrained",
                                     height_ratios=[3, 3, 0.6 + 0.25 * len(curves)])
    styles = [(f"C{n % 10}", ("-", "--", ":")[n // 10 % 3]) for n in range(len(curves))]
    for metric, ylabel in metrics:
        for link in range(1, LINKS + 1):
            panel = panels[f"{metric}[{link}]"]
            plotted: List[float] = []
            for (name, rows, joined), (colour, line) in zip(curves, styles):
                pairs = sorted((_coordinate(r, axis), _number(r.get(f"{metric}[{link}]", "")))
                               for r in rows if r["status"] in BOUNDED)
                points = [(x, y) for x, y in pairs if x is not None and y is not None]
                if points:
                    panel.plot(*zip(*points), marker="o", ls=line if joined else "", color=colour, ms=4)
                    plotted += [y for _, y in points]
            positive = [y for y in plotted if y > 0]
            if positive and max(positive) > 10 * min(positive):
                panel.set_yscale("log")
            panel.set_title(f"link {link}")
            panel.set_ylabel(ylabel)
            panel.set_xlabel(axis.coordinate)
            panel.grid(True, which="both", alpha=0.3)
    strip = panels["status"]
    for n, ((name, rows, _), (colour, _)) in enumerate(zip(curves, styles)):
        for marker, statuses in (("o", BOUNDED), ("x", ("diverged",)), ("v", FAILED_STATUSES)):
            xs = [x for x in (_coordinate(r, axis) for r in rows if r["status"] in statuses) if x is not None]
            strip.plot(xs, [n] * len(xs), marker, color=colour, ms=7, mew=2, ls="")
    xs = [x for _, rows, _ in curves for x in (_coordinate(r, axis) for r in rows) if x is not None]
    geometric = bool(xs) and min(xs) > 0 and max(xs) >= 10 * min(xs)   # e.g. gains at 1/4, 1, 4 times a value
    for panel in panels.values():
        if geometric:
            panel.set_xscale("log")
            panel.set_xlim(min(xs) / 1.3, max(xs) * 1.3)
            panel.xaxis.set_minor_locator(NullLocator())
            panel.set_xticks(sorted(set(xs)), [f"{x:g}" for x in sorted(set(xs))])
        elif xs:
            margin = 0.05 * (max(xs) - min(xs)) if max(xs) > min(xs) else 0.5
            panel.set_xlim(min(xs) - margin, max(xs) + margin)
    strip.set_yticks(range(len(curves)), [name for name, _, _ in curves], fontsize="small")
    strip.set_ylim(len(curves) - 0.5, -0.5)
    strip.set_xlabel(axis.coordinate)
    strip.set_title("every run: o completed, x diverged, v failed", fontsize="medium")
    strip.grid(True, axis="x", alpha=0.3)
    fig.suptitle(f"Tip errors of the runs that completed, against {axis.coordinate}")
    _save(fig, path)


@dataclass
class Cell:
    status: str                      # "bounded", "div", "fail"
    error: Optional[float] = None    # tail tip error of a bounded cell
    t_end: Optional[float] = None    # earliest end of a diverged run
    invalid: bool = False


def _cell(rows: Sequence[Dict[str, str]]) -> Cell:
    """The worst of the runs of one map cell."""
    if any(r["status"] in FAILED_STATUSES for r in rows):
        return Cell("fail")
    diverged = [_number(r.get("t_end", "")) for r in rows if r["status"] not in BOUNDED]
    if diverged:
        return Cell("div", t_end=min((t for t in diverged if t is not None), default=None))
    errors = _all_known([tail_tip_error(r) for r in rows])
    return Cell("bounded", error=None if errors is None else max(errors),
                invalid=any(r.get("t_invalid", "") != "" for r in rows))


def _stability_map(maps: List[Tuple[str, PlotAxis, PlotAxis, List[Dict[str, str]]]], path: Path) -> None:
    errors = [e for *_, rows in maps for r in rows if r["status"] in BOUNDED
              and (e := tail_tip_error(r)) is not None and e > 0]
    lowest = min(errors, default=0.0)       # the colour scale's lower end (unused without errors)
    norm = LogNorm(lowest, max(errors) if max(errors) > lowest else 10 * lowest) if errors else None
    colormap = plt.get_cmap("viridis")
    columns = min(len(maps), MAP_COLUMNS)
    rows_of_panels = math.ceil(len(maps) / columns)
    fig, panels = plt.subplots(rows_of_panels, columns, figsize=(5.5 * columns + 1, 4.4 * rows_of_panels + 0.4),
                               squeeze=False, layout="constrained")
    for panel in panels.flat[len(maps):]:
        panel.set_visible(False)
    for panel, (name, x_axis, y_axis, rows) in zip(panels.flat, maps):
        xs = sorted({x for r in rows if (x := _number(r[x_axis.column])) is not None})
        ys = sorted({y for r in rows if (y := _number(r[y_axis.column])) is not None})
        for i, x in enumerate(xs):
            for j, y in enumerate(ys):
                here = [r for r in rows if _number(r[x_axis.column]) == x and _number(r[y_axis.column]) == y]
                if not here:
                    continue
                cell = _cell(here)
                text_colour = "white"
                colour: Union[str, Tuple[float, float, float, float]]
                if cell.status == "bounded" and cell.error is not None and norm is not None:
                    shade = float(norm(max(cell.error, lowest)))
                    colour, text = colormap(shade), f"{cell.error:.2g}"
                    text_colour = "black" if shade > 0.6 else "white"   # viridis is light at the top
                elif cell.status == "div":
                    colour, text = "0.6", "div" + (f"\nt={cell.t_end:.3g} s" if cell.t_end is not None else "")
                else:
                    colour, text = ("firebrick", "fail") if cell.status == "fail" else ("0.9", "?")
                panel.add_patch(plt.Rectangle((i - 0.5, j - 0.5), 1, 1, color=colour))
                panel.text(i, j, text + ("*" if cell.invalid else ""), ha="center", va="center", fontsize=8,
                           color=text_colour)
        panel.set_xlim(-0.5, len(xs) - 0.5)
        panel.set_ylim(-0.5, len(ys) - 0.5)
        panel.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        panel.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
        panel.set_xlabel(x_axis.coordinate)
        panel.set_ylabel(y_axis.coordinate)
        panel.set_title(name)
    if norm is not None:
        mappable = plt.cm.ScalarMappable(norm=norm, cmap=colormap)
        fig.colorbar(mappable, ax=panels.ravel().tolist(), label="tail tip error (rad), bounded runs")
    fig.suptitle("Bounded runs coloured by tail tip error; div = diverged (at t), fail = failed; "
                 "* = beyond the small-deflection range", fontsize=9)
    _save(fig, path)


def _summary(description: str, rows: Sequence[Dict[str, str]], axes: Sequence[PlotAxis],
             groups: Dict[str, List[Dict[str, str]]], figures: Sequence[Path]) -> str:
    lines = ["# Sweep summary", ""]
    if description:
        lines += [description, ""]
    counts = Counter(r["status"] for r in rows)
    lines += [f"{len(rows)} runs: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) + ".", ""]
    lines += ["Tail tip error: max over the links of the largest |y_d - y_tip| over the last quarter of a run.", ""]
    for name, members in groups.items():
        bounded = [(e, r) for r in members if r["status"] in BOUNDED and (e := tail_tip_error(r)) is not None]
        line = f"- **{name}**: {len(members)} runs, {len(bounded)} completed"
        if bounded:
            lowest, best = min(bounded, key=lambda pair: pair[0])
            where = ", ".join(f"{a.label} = {best[a.column]}" for a in axes if best.get(a.column, "") != "")
            line += f"; lowest tail tip error {lowest:.3g} rad at {where}"
        lines.append(line)
    lines.append("")
    if len(rows) <= MAX_TABLE_ROWS:
        shown = sorted(rows, key=lambda r: [(_number(r.get(a.column, "")) is None, _number(r.get(a.column, "")) or 0,
                                             r.get(a.column, "")) for a in axes])
        head = [a.label for a in axes] + ["status", "t_end (s)", "tail tip error (rad)"] + \
            [f"RMS tip error {i} (rad)" for i in range(1, LINKS + 1)] + ["run_id"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in shown:
            error = tail_tip_error(r) if r["status"] in BOUNDED else None
            cells = [r.get(a.column, "") for a in axes] + [r["status"], r.get("t_end", ""),
                                                            f"{error:.3g}" if error is not None else ""]
            cells += [f"{_number(r.get(f'rms_tip_error[{i}]', '')):.3g}" if r["status"] in BOUNDED
                      and _number(r.get(f"rms_tip_error[{i}]", "")) is not None else "" for i in range(1, LINKS + 1)]
            lines.append("| " + " | ".join(cells + [r["run_id"]]) + " |")
        lines.append("")
    messages = Counter(r["message"] for r in rows if r["status"] in FAILED_STATUSES)
    if messages:
        lines += ["Failed runs:", ""] + [f"- {n} x {m}" for m, n in messages.most_common()] + [""]
    lines += ["Figures:", ""] + [f"- [{p.name}]({p.name})" for p in figures] + [""]
    return "\n".join(lines)


def _save(fig, path: Path) -> None:
    """Write `fig` to `path` and close it; a write that fails (a full disk) leaves no partial file and
    raises ResultsWriteError naming it."""
    try:
        fig.savefig(path, dpi=120)
    except OSError as error:
        Path(path).unlink(missing_ok=True)
        raise ResultsWriteError(path, error) from None
    finally:
        plt.close(fig)


def plot_sweep(out_dir: Path) -> List[Path]:
    """Write the figures and ``summary.md`` of the sweep in `out_dir`; return their paths."""
    out_dir = Path(out_dir)
    if not (out_dir / RUNS_CSV).is_file():
        raise ConfigurationError(f"no sweep in {out_dir} (no {RUNS_CSV})")
    _, rows = read_table(out_dir / RUNS_CSV)
    spec = load_spec(out_dir / SPEC_COPY)
    axes = _axes(spec, rows)
    categorical = [a for a in axes if not a.numeric]
    numeric = [a for a in _varying(rows, axes) if a.numeric]
    groups: Dict[str, List[Dict[str, str]]] = {}
    for row in sorted(rows, key=lambda r: _group_key(r, categorical)):   # groups in a fixed order
        groups.setdefault(_group_key(row, categorical), []).append(row)

    figures = []
    for axis in numeric:
        path = out_dir / f"metrics_vs_{_slug(axis.label)}.png"
        _metrics_vs(axis, groups, numeric, categorical, path)
        figures.append(path)
    maps = []
    for name, members in groups.items():
        varying = _varying(members, numeric)
        if len(varying) >= 2:
            maps.append((name, varying[0], varying[1], members))
    if maps:
        _stability_map(maps, out_dir / MAP_PNG)
        figures.append(out_dir / MAP_PNG)
    summary = out_dir / SUMMARY_MD
    write_text(summary, _summary(spec.description, rows, axes, groups, figures))
    return figures + [summary]
