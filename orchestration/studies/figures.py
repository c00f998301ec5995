"""Figs. 2-9 of the paper drawn from the runs of `reproduce` (PNG, matplotlib's Agg backend).

* Figs. 2, 3, 5, 6, 8, 9 (one run each): (a), (b) tip position of link 1, 2 against the desired
  one - the true tip angle y_tip = theta + d / l, and the redefined output y = theta + alpha d / l
  the controller is fed where it differs (alpha < 1); (c), (d) flexible modes delta_ij of link 1, 2.
* Figs. 4 and 7 (case 1, case 2): tip tracking errors y_d - y_tip of both links, (a) with the
  controller (11), (b) with the proposed controller.

The time axis always covers the scenario's stop time. A run that diverged is drawn up to its last
point with a vertical line at the divergence, and in an inset over its own time range when it
ended early; the time the small-deflection bound was passed (``t_invalid``) has a line too.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the backend)

from flexarm.orchestration.engines.results_file import Results, read_results
from flexarm.orchestration.engines.scenarios import LINKS, make_scenario
from flexarm.orchestration.errors import COMPLETED, DIVERGED

DPI = 130
#: rc parameters of every figure (keys typed Any: matplotlib's stubs take a Literal of the rc names)
STYLE: Dict[Any, Any] = {"font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10, "legend.fontsize": 8.5,
         "axes.grid": True, "grid.alpha": 0.3, "lines.linewidth": 1.3}
#: A scenario's entry of the `reproduce` summary: its metrics, evidence and files, JSON values by name.
Entry = Mapping[str, Any]
CONTROLLER_TITLES = {"lewis": "extended Lewis NN controller (11)", "proposed": "proposed NN controller (8)"}
LINK_COLOURS = ("tab:blue", "tab:orange")
MODE_COLOURS = ("tab:blue", "tab:green", "tab:purple", "tab:brown")
#: A run that ends before this fraction of its stop time is also drawn in an inset over its own time range
#: (ZOOM_MARGIN times it), placed at ZOOM_BOX (x, y, width, height in axes fractions, left of the legend).
ZOOM_FRACTION = 0.1
ZOOM_MARGIN = 1.1
ZOOM_BOX = (0.12, 0.16, 0.5, 0.48)


@dataclass(frozen=True)
class FigureSpec:
    """A figure of the paper: its file stem, kind ("run" or "errors") and the runs it shows."""

    stem: str
    kind: str
    runs: Tuple[Tuple[int, str, float], ...]   # (case, controller, alpha) per run

    @property
    def names(self) -> List[str]:
        return [make_scenario(*run).name for run in self.runs]


FIGURES = (
    FigureSpec("fig2", "run", ((1, "lewis", 1.0),)),
    FigureSpec("fig3", "run", ((1, "proposed", 1.0),)),
    FigureSpec("fig4", "errors", ((1, "lewis", 1.0), (1, "proposed", 1.0))),
    FigureSpec("fig5", "run", ((2, "lewis", 1.0),)),
    FigureSpec("fig6", "run", ((2, "proposed", 1.0),)),
    FigureSpec("fig7", "errors", ((2, "lewis", 1.0), (2, "proposed", 1.0))),
    FigureSpec("fig8", "run", ((2, "proposed", 0.8),)),
    FigureSpec("fig9", "run", ((2, "proposed", 0.5),)),
)


def _status_note(entry: Entry) -> str:
    """What happened to the run, for the figure's title."""
    status = entry["status"]
    if status == COMPLETED:
        note = f"completed to t = {entry['t_end']:g} s"
    elif entry.get("t_end") is not None:
        note = f"{status} at t = {entry['t_end']:g} s"
    else:
        note = str(status)
    if entry.get("t_invalid") is not None:
        note += f"; |d|/l passed the small-deflection bound at t = {entry['t_invalid']:g} s"
    return note


def _markers(entry: Entry) -> List[Tuple[float, str, dict]]:
    """Vertical lines of a run: small-deflection bound passed, divergence (or other early end)."""
    lines = []
    if entry.get("t_invalid") is not None:
        limit = entry.get("deflection_ratio_limit")
        bound = f"|d|/l > {limit:g}" if limit is not None else "small-deflection bound passed"
        lines.append((entry["t_invalid"], f"{bound} from t = {entry['t_invalid']:g} s",
                      dict(color="0.45", linestyle=":", linewidth=1.2)))
    if entry["status"] != COMPLETED and entry.get("t_end") is not None:
        word = "diverged" if entry["status"] == DIVERGED else entry["status"]
        lines.append((entry["t_end"], f"{word} at t = {entry['t_end']:g} s",
                      dict(color="tab:red", linestyle="--", linewidth=1.4)))
    return lines


def _decorate(ax, entry: Entry, legend: bool) -> None:
    """Time range up to the stop time, event lines, legend (with the event lines if `legend`); a
    run that ended within the first ZOOM_FRACTION of the stop time gets an inset of its time range."""
    stop, t_end = float(entry["stop_time"]), float(entry["t_end"])
    ax.set_xlim(0.0, stop)
    zoom = 0.0 < t_end < ZOOM_FRACTION * stop
    if zoom:
        inset = ax.inset_axes(ZOOM_BOX)
        for line in ax.get_lines():
            inset.plot(line.get_xdata(), line.get_ydata(), color=line.get_color(), linestyle=line.get_linestyle(),
                       linewidth=line.get_linewidth())
        inset.set_xlim(0.0, ZOOM_MARGIN * t_end)
        inset.set_title(f"zoom on t = 0 .. {ZOOM_MARGIN * t_end:.2g} s", fontsize=8)
        inset.tick_params(labelsize=7)
    for t, label, style in _markers(entry):
        ax.axvline(t, label=label if legend else None, **style)
        if zoom:
            inset.axvline(t, **style)
    ax.legend(loc="upper right" if zoom else "best", framealpha=0.85)


def _unavailable(ax, entry: Optional[Entry]) -> None:
    status = "the run is not part of this batch" if entry is None else _status_note(entry)
    ax.text(0.5, 0.5, f"no results: {status}", transform=ax.transAxes, ha="center", va="center",
            color="0.4")
    if entry is not None:
        ax.set_xlim(0.0, float(entry["stop_time"]))


def _load(entry: Optional[Entry], out_dir: Path) -> Optional[Results]:
    if entry is None or "results_csv" not in entry:
        return None
    results = read_results(out_dir / entry["results_csv"])
    return results if results.time.size else None


def _mode_columns(results: Results, link: int) -> List[Tuple[int, str]]:
    """(j, column) of the modes of `link` that the run uses (beyond N_i the column stays zero)."""
    columns = [(j, c) for j in range(1, 5) if (c := f"plant.delta[{link};{j}]") in results]
    used = [(j, c) for j, c in columns if results[c].any()]
    return used or columns[:1]


def draw_run(entry: Optional[Entry], out_dir: Path, title: str) -> plt.Figure:
    """The four panels of Figs. 2, 3, 5, 6, 8, 9 for one run."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.6), sharex=True)
    results = _load(entry, out_dir)
    fig.suptitle(title + (f"\nrun {_status_note(entry)}" if entry else ""))
    panels = [("abcd"[k], kind, link) for k, (kind, link) in
              enumerate([("tip", 1), ("tip", 2), ("modes", 1), ("modes", 2)])]
    for (letter, kind, link), ax in zip(panels, axes.flat):
        what = f"({letter}) {'Tip position' if kind == 'tip' else 'Flexible modes'} of link {link}"
        ax.set_title(what)
        if results is None or entry is None:        # no entry, no results (`_load`)
            _unavailable(ax, entry)
            continue
        t = results.time
        if kind == "tip":
            ax.plot(t, results[f"trajectory.y_d[{link}]"], color="black", linestyle="--", label=f"desired $y_{{{link}d}}$")
            ax.plot(t, results[f"plant.y_tip[{link}]"], color="tab:blue",
                    label=f"tip $\\theta_{link} + d_{link}/l_{link}$")
            if float(entry["alpha"]) != 1.0:
                ax.plot(t, results[f"plant.y[{link}]"], color="tab:orange", linestyle="-.",
                        label=f"redefined $y_{link} = \\theta_{link} + {entry['alpha']:g}\\,d_{link}/l_{link}$")
            ax.set_ylabel("angle (rad)")
        else:
            for j, column in _mode_columns(results, link):
                ax.plot(t, results[column], color=MODE_COLOURS[j - 1], label=f"$\\delta_{{{link}{j}}}$")
            ax.set_ylabel("modal coordinate (m)")
        _decorate(ax, entry, legend=letter == "a")
    for ax in axes[-1]:
        ax.set_xlabel("time t (s)")
    fig.align_ylabels()
    fig.tight_layout()
    return fig


def draw_errors(entries: Sequence[Optional[Entry]], controllers: Sequence[str], out_dir: Path,
                title: str) -> plt.Figure:
    """Figs. 4 and 7: tip tracking errors y_d - y_tip of both links, one panel per controller."""
    fig, axes = plt.subplots(len(entries), 1, figsize=(11, 6.0), sharex=True, squeeze=False)
    fig.suptitle(title)
    for letter, entry, controller, ax in zip("ab", entries, controllers, axes[:, 0]):
        what = f"({letter}) Tracking error with the {CONTROLLER_TITLES[controller]}"
        ax.set_title(what + (f" - {_status_note(entry)}" if entry else ""))
        results = _load(entry, out_dir)
        if results is None or entry is None:        # no entry, no results (`_load`)
            _unavailable(ax, entry)
            continue
        for link in range(1, LINKS + 1):
            error = results[f"trajectory.y_d[{link}]"] - results[f"plant.y_tip[{link}]"]
            ax.plot(results.time, error, color=LINK_COLOURS[link - 1], label=f"link {link}: $y_{{{link}d}} - y_{{tip,{link}}}$")
        ax.set_ylabel("tip error (rad)")
        _decorate(ax, entry, legend=True)
    axes[-1, 0].set_xlabel("time t (s)")
    fig.align_ylabels()
    fig.tight_layout()
    return fig


def _figure_title(spec: FigureSpec) -> str:
    number = spec.stem.removeprefix("fig")
    case, controller, alpha = spec.runs[0]
    if spec.kind == "errors":
        return f"Fig. {number}. Tip position tracking errors, case {case}"
    return f"Fig. {number}. Simulation results for case {case} with the {CONTROLLER_TITLES[controller]}, α = {alpha:g}"


def draw_all(entries: Sequence[Entry], out_dir: Path) -> List[Path]:
    """Write fig2.png .. fig9.png into `out_dir` from the entries of `reproduce` (by ``name``)."""
    by_name: Dict[str, Entry] = {e["name"]: e for e in entries}
    paths = []
    with plt.rc_context(STYLE):
        for spec in FIGURES:
            runs = [by_name.get(name) for name in spec.names]
            title = _figure_title(spec)
            if spec.kind == "errors":
                fig = draw_errors(runs, [controller for _, controller, _ in spec.runs], out_dir, title)
            else:
                fig = draw_run(runs[0], out_dir, title)
            path = Path(out_dir) / f"{spec.stem}.png"
            fig.savefig(path, dpi=DPI)
            plt.close(fig)
            paths.append(path)
    return paths
