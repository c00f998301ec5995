"""flexarm reproduce: the batch on a very short horizon, the claim verdicts, the divergence
classification, figures of a diverged run, and the zeros of the linearised output."""
from __future__ import annotations

import argparse
import importlib.util
import json
import queue
import sys
from pathlib import Path

import numpy as np
import pytest

from flexarm.fmus.plant.arm_model import ArmModel
from flexarm.orchestration.cli import reproduce as reproduce_command
from flexarm.orchestration.cosim.master import Outcome
from flexarm.orchestration.cosim.recorder import CsvRecorder
from flexarm.orchestration.engines.scenarios import make_scenario, paper_scenarios
from flexarm.orchestration.engines.zeros import (
    linearise,
    plant_setup,
    rosenbrock_pencil,
    scenario_zeros,
    transmission_zeros,
)
from flexarm.orchestration.errors import COMPLETED, DIVERGED, ConfigurationError
from flexarm.orchestration.studies import divergence, figures, report, reproduce

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_reproduce_writes_runs_figures_summary_and_report(fmu_dir, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    reproduce_command.add_subcommand(parser.add_subparsers(dest="command"))
    fmu_folder = Path(next(iter(fmu_dir.values()))).parent
    out = tmp_path / "out"
    args = parser.parse_args(["reproduce", "--out", str(out), "--stop-time", "0.005", "--workers", "2",
                              "--fmus", str(fmu_folder), "--quiet"])
    assert args.handler(args) == 0

    for number in range(2, 10):
        assert (out / f"fig{number}.png").read_bytes()[:8] == PNG_MAGIC
    summary = json.loads((out / reproduce.SUMMARY_JSON).read_text())
    names = [s.name for s in paper_scenarios()]
    assert [e["name"] for e in summary["scenarios"]] == names
    for entry in summary["scenarios"]:
        csv = out / entry["results_csv"]
        assert csv.is_file() and csv.read_text().count("\n") >= 2
        assert entry["status"] in ("completed", "diverged")
        assert (entry["status"] == "diverged") == ("divergence" in entry)
        assert entry["master"] == "implicit" and set(entry["explicit"]) == {"jacobi", "gauss-seidel"}
        for master, run in entry["explicit"].items():
            assert run["master"] == master and (out / run["results_csv"]).is_file()
    assert {c["number"] for c in summary["claims"]} == {1, 2, 3, 4, 5}
    # 5 ms cannot show settled behaviour: no asymptotic claim may be called reproduced
    assert all(c["verdict"] != report.REPRODUCED for c in summary["claims"] if c["number"] <= 4)

    text = (out / reproduce.REPORT_MD).read_text()
    for name in names:
        assert f"| [{name}]({name}/results.csv) |" in text
    for claim in summary["claims"]:
        assert f"### Claim {claim['number']}: {claim['verdict']}" in text
    assert "## The same runs with the explicit masters" in text
    assert f"| [{names[2]}]({names[2]}/gauss-seidel/results.csv) | gauss-seidel | diverged |" in text
    assert "claim 1:" in capsys.readouterr().out

    # --reuse rebuilds the same summary from the stored runs, and refuses runs of another horizon
    (out / reproduce.REPORT_MD).unlink()
    args = parser.parse_args(["reproduce", "--out", str(out), "--stop-time", "0.005", "--reuse", "--quiet"])
    assert args.handler(args) == 0
    again = json.loads((out / reproduce.SUMMARY_JSON).read_text())
    assert again["claims"] == summary["claims"]
    assert (out / reproduce.REPORT_MD).read_text() == text
    args = parser.parse_args(["reproduce", "--out", str(out), "--stop-time", "0.01", "--reuse", "--quiet"])
    with pytest.raises(ConfigurationError, match="--stop-time"):
        args.handler(args)


def _entry(name, controller="proposed", alpha=1.0, status="completed", t_end=20.0, tail=(1e-4, 2e-4),
           deflection=((0.02, 0.01), (1e-4, 1e-4)), t_rest=4.713, **extra):
    return {"name": name, "case": 2, "controller": controller, "alpha": alpha, "status": status, "t_end": t_end,
            "stop_time": 20.0, "step": 1e-4, "tail_max_tip_error": list(tail), "tail_max_output_error": list(tail),
            "t_rest": t_rest, "deflection": {"peak": list(deflection[0]), "tail_max": list(deflection[1])},
            **extra}


def _verdicts(entries):
    return {c["number"]: c for c in report.assess_claims(entries)}


def test_claim_verdicts_follow_the_numbers():
    settled = [_entry("p1"), _entry("l1", controller="lewis", tail=(0.004, 0.01)),
               _entry("p08", alpha=0.8, tail=(0.02, 0.03)), _entry("p05", alpha=0.5, tail=(0.05, 0.06))]
    assert {n: c["verdict"] for n, c in _verdicts(settled).items()} == {n: report.REPRODUCED for n in range(1, 6)}

    # a proposed controller leaving 0.02 rad, a Lewis one leaving none, vibration not decaying
    bad = [_entry("p1", tail=(0.02, 1e-4)), _entry("l1", controller="lewis", tail=(1e-5, 1e-5)),
           _entry("p08", alpha=0.8, tail=(1e-5, 1e-5), deflection=((0.02, 0.01), (0.01, 1e-4)))]
    verdicts = _verdicts(bad)
    for number in (1, 2, 3, 4):
        assert verdicts[number]["verdict"] == report.NOT_REPRODUCED, number
    assert "0.02 rad" in verdicts[1]["runs"][0]["measured"]

    # a run that diverged leaves its claims open, unless its divergence is the arm's
    cosim = _entry("p1", status="diverged", t_end=3.25,
                   divergence={"classification": divergence.COSIMULATION, "reason": "..."})
    verdicts = _verdicts([cosim])
    assert verdicts[1]["verdict"] == report.NOT_ASSESSABLE
    assert "diverged at t = 3.25 s" in verdicts[1]["runs"][0]["measured"]
    assert verdicts[5]["verdict"] == report.NOT_ASSESSABLE
    arm = dict(cosim, divergence={"classification": divergence.ARM, "reason": "..."})
    assert _verdicts([arm])[5]["verdict"] == report.NOT_REPRODUCED

    # the claims are also read on the monolithic run of a co-simulation that diverged
    bounded = {"available": True, "engine": "monolithic", "status": "completed", "t_end": 20.0, "stop_time": 20.0,
               "step": 1e-4, "tail_max_tip_error": [1e-10, 1e-10], "t_rest": 4.713,
               "deflection": {"peak": [0.3, 0.1], "tail_max": [1e-9, 1e-9]}}
    lewis = _entry("l1", controller="lewis", status="diverged", t_end=1e-4,
                   divergence={"classification": divergence.COSIMULATION, "reason": "...", "monolithic": bounded})
    claim2 = _verdicts([lewis])[2]
    assert claim2["verdict"] == report.NOT_ASSESSABLE
    assert claim2["reference_verdict"] == report.NOT_REPRODUCED      # the monolithic run eliminates the error
    assert claim2["reference_runs"][0]["engine"] == "monolithic"
    unbounded = dict(lewis, divergence=dict(lewis["divergence"], monolithic=dict(bounded, status="diverged", t_end=0.04)))
    assert _verdicts([unbounded])[5]["reference_verdict"] == report.NOT_REPRODUCED
    assert "diverges at t = 0.04 s" in _verdicts([unbounded])[5]["reference_runs"][0]["measured"]

    # too short for its last quarter to follow the desired trajectory's coming to rest
    short = _entry("p1", t_end=5.0, tail=(1e-5, 1e-5))
    assert _verdicts([short])[1]["verdict"] == report.NOT_ASSESSABLE
    assert _verdicts([_entry("p1", t_rest=None)])[1]["verdict"] == report.NOT_ASSESSABLE


def test_divergence_classification():
    cosim = {"status": "diverged", "t_end": 8.0, "step": 1e-3, "stop_time": 20.0}
    assert divergence.classify(cosim, {"status": "diverged", "t_end": 8.5}, None)["classification"] == divergence.ARM
    unlike = divergence.classify(cosim, {"status": "diverged", "t_end": 2.0}, 5000.0)
    assert unlike["classification"] == divergence.UNDETERMINED and "unlike" in unlike["reason"]
    # the co-simulation diverges in its first step, the arm only 400 steps later: the hold came first
    first_step = dict(cosim, t_end=1e-3)
    later = {"status": "diverged", "t_end": 0.4}
    assert divergence.classify(first_step, later, 5000.0)["classification"] == divergence.COSIMULATION
    assert divergence.classify(first_step, later, 500.0)["classification"] == divergence.UNDETERMINED
    assert divergence.classify(first_step, {"status": "diverged", "t_end": 5e-3}, None)["classification"] \
        == divergence.ARM     # 4 steps apart
    bounded = {"status": "completed", "t_end": 20.0}
    fast = divergence.classify(cosim, bounded, 5000.0)   # 2 / 5000 = 4e-4 s < 1e-3 s
    assert fast["classification"] == divergence.COSIMULATION
    assert fast["stability_step_limit"] == pytest.approx(4e-4)
    slow = divergence.classify(cosim, bounded, 500.0)    # 4e-3 s > 1e-3 s: the hold is stable
    assert slow["classification"] == divergence.UNDETERMINED
    assert divergence.classify(cosim, None, 5000.0)["classification"] == divergence.UNDETERMINED


@pytest.fixture
def stand_in_monolithic(monkeypatch):
    """An ``engines.monolithic`` whose run diverges at t = 0.3 s and whose loop eigenvalue is -5000 1/s."""
    name = reproduce.MONOLITHIC_MODULE
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))

    def simulate(scenario, fmus, sink, progress, stop):
        sink.begin(["controller.e[1]"], {})
        for t in (0.0, 0.1, 0.2, 0.3):
            sink.row(t, [t])
        return Outcome(DIVERGED, 0.3, "diverged at t = 0.3 s")

    module.simulate = simulate
    module.loop_eigenvalue_estimate = lambda scenario: -5000.0
    monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.setattr(reproduce, "_started", queue.Queue())
    return module


def test_evidence_of_a_diverged_run(stand_in_monolithic, tmp_path):
    scenario = make_scenario(1, "proposed", stop_time=1.0, step=1e-3)
    cosim = {"status": DIVERGED, "t_end": 0.28, "step": 1e-3, "stop_time": 1.0}
    evidence = reproduce._evidence_task(scenario, cosim, tmp_path, {})
    assert evidence["monolithic"]["status"] == DIVERGED and evidence["monolithic"]["t_end"] == 0.3
    assert (tmp_path / evidence["monolithic"]["results_csv"].split("/", 1)[1]).is_file()
    assert evidence["loop_eigenvalue"] == 5000.0
    assert evidence["classification"] == divergence.ARM   # 0.3 s is close to 0.28 s

    stand_in_monolithic.simulate = lambda scenario, fmus, sink, progress, stop: (
        sink.begin([], {}), sink.row(0.0, []), sink.row(1.0, []), Outcome(COMPLETED, 1.0))[-1]
    evidence = reproduce._evidence_task(scenario, cosim, tmp_path, {})
    assert evidence["classification"] == divergence.COSIMULATION   # bounded, and 1e-3 s > 2 / 5000 s


def _synthetic_csv(path: Path, t_end: float, moving_until: float) -> None:
    columns = ["trajectory.y_d[1]", "trajectory.y_d[2]", "trajectory.y_d_dot[1]", "trajectory.y_d_dot[2]",
               "plant.y[1]", "plant.y[2]", "plant.y_tip[1]", "plant.y_tip[2]", "plant.d[1]", "plant.d[2]"]
    columns += [f"plant.delta[{i};{j}]" for i in (1, 2) for j in (1, 2, 3, 4)]
    with CsvRecorder(path, columns) as rec:
        for t in np.arange(0.0, t_end + 1e-9, 0.1):
            moving = 1.0 if t < moving_until else 0.0
            decay = float(np.exp(-t))
            row = [np.sin(t), np.cos(t), moving, moving, 0.9, 0.9, 1.0, 1.0, decay, -decay,
                   decay, 0.5 * decay, 0.0, 0.0, decay, 0.0, 0.0, 0.0]
            rec.write(float(t), [float(v) for v in row])


def test_deflection_evidence_and_figure_of_a_diverged_run(tmp_path, request):
    csv = tmp_path / "run" / "results.csv"
    _synthetic_csv(csv, t_end=3.0, moving_until=1.05)
    evidence = reproduce.deflection_evidence(csv)
    assert evidence["t_rest"] == pytest.approx(1.1)
    assert evidence["deflection"]["peak"] == pytest.approx([1.0, 1.0])
    assert evidence["deflection"]["tail_max"] == pytest.approx([np.exp(-2.3)] * 2)

    entry = _entry("case2_proposed_alpha0.8", alpha=0.8, status="diverged", t_end=3.0, t_invalid=1.5,
                   deflection_ratio_limit=0.1, results_csv="run/results.csv")
    fig = figures.draw_run(entry, tmp_path, "Fig. 8")
    request.addfinalizer(lambda: figures.plt.close(fig))   # pyplot's current figure must not outlive the test
    ax = fig.axes[0]
    assert ax.get_xlim() == (0.0, 20.0)       # the axis covers the stop time, not just the run
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "diverged at t = 3 s" in legend and "|d|/l > 0.1 from t = 1.5 s" in legend
    assert any("redefined" in label for label in legend)   # alpha < 1: y drawn beside y_tip
    modes = [line.get_label() for line in fig.axes[2].get_lines() if line.get_label().startswith("$")]
    assert modes == ["$\\delta_{11}$", "$\\delta_{12}$"]   # only the modes the run uses


@pytest.mark.parametrize("case", [1, 2])
def test_tip_output_is_non_minimum_phase_and_joint_output_is_not(case):
    tip = scenario_zeros(make_scenario(case, "proposed", 1.0))
    assert np.any(tip.real > 0)
    joint = scenario_zeros(make_scenario(case, "proposed", 0.0))
    assert np.all(joint.real < 0)       # collocated output: zeros of the damped clamped-joint arm
    n_states = 2 * (2 + 2 + 2)
    assert len(tip) == len(joint) == n_states - 4    # relative degree 2 on both outputs


def test_zeros_are_where_the_system_matrix_loses_rank():
    scenario = make_scenario(2, "proposed", 0.8)
    params, state, alpha = plant_setup(scenario)
    lin = linearise(ArmModel(params), np.zeros(12), alpha)
    S, T = rosenbrock_pencil(lin)
    scale = np.linalg.svd(S, compute_uv=False)[0]
    for z in transmission_zeros(lin):
        assert np.linalg.svd(S - z * T, compute_uv=False)[-1] < 1e-8 * scale * max(1.0, abs(z))
    assert np.linalg.svd(S - 1.234 * T, compute_uv=False)[-1] > 1e-6 * scale


def test_undamped_tip_zeros_are_mirrored():
    """Without damping the arm is conservative: its zeros come in pairs z, -z (real ones included)."""
    zeros = scenario_zeros(make_scenario(1, "proposed", 1.0, overrides=(("plant.damping", "0"),)))
    real = np.sort(zeros.real[np.abs(zeros.imag) < 1e-6])
    assert real.size == 2 and real[1] > 0 and real[0] == pytest.approx(-real[1], rel=1e-6)
