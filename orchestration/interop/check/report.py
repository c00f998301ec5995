"""The report of `flexarm check`: the table of results (one row per file) and the details of what
did not pass or stopped (`format_report`), and whether every check passed (`passed`)."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Tuple

from flexarm.orchestration.interop.check.checks import CHECKS, FAIL, SKIP, Result


def format_report(results: Dict[Path, Dict[str, Result]]) -> str:
    """The table (one row per FMU), then the details of every check that did not pass and of every
    run the FMU stopped (one line for the checks of an FMU that stopped alike)."""
    names = list(next(iter(results.values())).keys()) if results else list(CHECKS)
    labels = _labels(list(results))
    label = max([len("FMU")] + [len(text) for text in labels.values()])
    widths = [max(len(n), 4) for n in names]
    def line(first, cells):
        return "  ".join([first.ljust(label)] + [c.ljust(w) for c, w in zip(cells, widths)]).rstrip()
    lines = [line("FMU", names)] + [line(labels[path], [row[n].status for n in names]) for path, row in results.items()]
    details: Dict[Tuple[str, str, str], List[str]] = {}
    for path, row in results.items():
        for name, result in row.items():
            if (result.status in (FAIL, SKIP) or result.stop is not None) and result.detail:
                details.setdefault((labels[path], result.status, result.detail), []).append(name)
    notes = [f"{fmu} {', '.join(checks)}: {status}: {detail}" for (fmu, status, detail), checks in details.items()]
    return "\n".join(lines + ([""] + notes if notes else []))


def _labels(paths: List[Path]) -> Dict[Path, str]:
    """Each file's name, with its folder where two files share a name (an FMU in both FMI versions)."""
    names = [path.name for path in paths]
    return {path: f"{path.parent.name}/{path.name}" if names.count(path.name) > 1 else path.name for path in paths}


def passed(results: Dict[Path, Dict[str, Result]]) -> bool:
    return all(r.status != FAIL for row in results.values() for r in row.values())
