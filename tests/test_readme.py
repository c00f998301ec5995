"""The README's notebook example runs as printed and draws the tip of link 2 against its trajectory."""
import os
import re
import shutil
from pathlib import Path

import matplotlib
import pytest

REPO = Path(__file__).resolve().parents[1]


def notebook_example() -> str:
    (code,) = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), flags=re.S)
    return code


def test_the_example_is_five_lines():
    assert len(notebook_example().strip().splitlines()) == 5


@pytest.mark.slow
def test_the_notebook_example_runs(fmu_dir, tmp_path, monkeypatch):
    fmus = Path(next(iter(fmu_dir.values()))).parent
    shutil.copytree(fmus, tmp_path / "build" / "fmus")       # the example builds into build/fmus: reuse these
    monkeypatch.chdir(tmp_path)
    matplotlib.use("Agg")
    namespace: dict = {}
    exec(compile(notebook_example(), "README.md", "exec"), namespace)
    (line_tip, line_desired) = namespace["plt"].gca().get_lines()
    time, tip = line_tip.get_data()
    assert time[-1] == pytest.approx(0.2) and len(time) > 100
    assert max(abs(line_desired.get_ydata() - tip)) < 1.5          # the tip follows cos t, within its start error
    assert os.path.isfile(tmp_path / "case2" / "metrics.json")
