"""The implicit master on the paper's loop against the monolithic engine, at short stop times: Lewis's
controller in case 2 (bounded) and case 1 (the arm diverges), the proposed one in case 1 at alpha = 0
with steps of 1e-4 and 1e-3 s and in case 2 at alpha = 0.5, and the explicit master's message when it
blows up at once.

Thresholds are the measured values with a margin (each assertion names them); the errors are
max |y_i - y_i monolithic| over t >= 0.01 s (the first 10 ms are the relay phase of joint 2) on the
rows both runs write, every 1 ms.
"""
from __future__ import annotations

import math
from dataclasses import replace

import pytest

from flexarm.orchestration.engines.results_file import read_results
from flexarm.orchestration.engines.runner import RESULTS_CSV, run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.errors import COMPLETED, DIVERGED
from flexarm.orchestration.studies.master_comparison import max_error, rms_velocity

pytestmark = pytest.mark.slow
FROM = 0.01


class Runs:
    """Runs of one scenario with several masters and the monolithic engine, made once."""

    def __init__(self, fmus, out_dir, case, controller, alpha, stop_time, step=1e-4):
        self.fmus, self.out_dir = fmus, out_dir
        self.scenario = make_scenario(case, controller, alpha, stop_time=stop_time, step=step)
        self.made = {}

    def __call__(self, master: str = "implicit", **changes):
        key = (master, tuple(sorted(changes.items())))
        if key not in self.made:
            engine = "monolithic" if master == "monolithic" else "cosim"
            scenario = replace(self.scenario, engine=engine, **({} if engine != "cosim" else {"master": master}),
                               **changes)
            out = self.out_dir / f"{master}_{len(self.made)}"
            metrics = run_scenario(scenario, out, fmus=self.fmus)
            self.made[key] = (metrics, read_results(out / RESULTS_CSV))
        return self.made[key]

    def error(self, master: str = "implicit", **changes) -> float:
        """max |y - y_monolithic| over both links and t >= FROM (`master_comparison.max_error`)."""
        _, results = self(master, **changes)
        _, reference = self("monolithic", **changes)
        return max_error(results, reference, (FROM, math.inf))


@pytest.fixture(scope="module")
def runs(fmu_dir, tmp_path_factory):
    def make(*args, **kwargs):
        return Runs(fmu_dir, tmp_path_factory.mktemp("runs"), *args, **kwargs)
    return make


def test_lewis_case_2_converges_to_the_monolithic_run(runs):
    """Target 1 at 0.05 s: bounded, within 1e-3 rad at 1e-4 s, first order in the step. Measured
    max error of link 2: 1.1e-3, 7.1e-4, 3.9e-4 rad at 4e-4, 2e-4, 1e-4 s."""
    lewis = runs(2, "lewis", 1.0, 0.05)
    errors = []
    for step in (4e-4, 2e-4, 1e-4):
        metrics, _ = lewis(step=step)
        assert metrics["status"] == COMPLETED and metrics["iteration"]["unconverged_steps"] == 0
        errors.append(lewis.error(step=step))
    assert errors[-1] < 1e-3
    for coarse, fine in zip(errors, errors[1:]):
        assert coarse > 1.4 * fine


def test_an_explicit_master_that_blows_up_at_once_says_why(runs):
    """Target 8: Lewis's loop under Gauss-Seidel diverges in its first step; the message gives the loop
    eigenvalue, the largest stable step and the options."""
    metrics, _ = runs(2, "lewis", 1.0, 0.01)("gauss-seidel")
    assert metrics["status"] == DIVERGED and metrics["t_end"] <= 10 * 1e-4
    message = metrics["message"]
    assert "fastest eigenvalue at the start is about 4.79e+05 1/s" in message
    assert "2/|lambda| = 4.17e-06 s" in message
    assert "--master implicit" in message and "--step below 4.2e-06 s" in message and "--engine monolithic" in message


def test_proposed_case_1_tracks_the_monolithic_run(runs):
    """Target 3 at 0.1 s. Measured: 2.3e-4 / 6e-8 rad (implicit), 6.2e-3 / 2.9e-2 rad (Gauss-Seidel)."""
    proposed = runs(1, "proposed", 0.0, 0.1)
    metrics, _ = proposed()
    assert metrics["status"] == COMPLETED
    implicit, explicit = proposed.error(), proposed.error("gauss-seidel")
    assert implicit < 1e-3
    assert explicit > 10 * implicit


def test_proposed_case_1_at_a_ten_times_longer_step(runs):
    """Target 5 at 0.3 s with steps of 1e-3 s. Measured: 2.3e-4 / 4.5e-6 rad."""
    coarse = runs(1, "proposed", 0.0, 0.3, step=1e-3)
    metrics, _ = coarse()
    assert metrics["status"] == COMPLETED
    assert coarse.error() < 2e-3


def test_proposed_case_2_does_not_chatter(runs):
    """Target 4 over 0.05-0.1 s: joint 2's velocity. Measured RMS: implicit 0.82 rad/s, monolithic 0.83,
    Gauss-Seidel 52."""
    alpha05 = runs(2, "proposed", 0.5, 0.1)
    implicit, monolithic, explicit = (rms_velocity(alpha05(m)[1], (0.05, 0.1))
                                      for m in ("implicit", "monolithic", "gauss-seidel"))
    assert abs(implicit - monolithic) < 0.2 * monolithic
    assert explicit > 20 * implicit
    assert alpha05.error() < 5e-3          # measured 1.4e-3 / 1.6e-4 rad
    # the plant warns once when link 1 leaves the small-deflection range; stepped again after a
    # rollback it warns again, and the run lists the warning once
    warnings = alpha05()[0]["warnings"]
    assert len([w for w in warnings if "deflection_ratio_limit" in w]) == 1


def test_lewis_case_1_diverges_when_the_monolithic_run_does(runs):
    """Target 2: the arm diverges (|d_1| / l_1 reaches 1). Measured: implicit at 0.0414 s, monolithic at
    0.0409 s."""
    lewis = runs(1, "lewis", 1.0, 0.06)
    (implicit, _), (monolithic, _) = lewis(), lewis("monolithic")
    assert implicit["status"] == monolithic["status"] == DIVERGED
    assert abs(implicit["t_end"] - monolithic["t_end"]) <= 0.25 * monolithic["t_end"]
    assert "fmi2Discard" in implicit["message"] and implicit["t_end"] > 0.03
    # the plant's deflection warning, logged again when a step is taken again after a rollback, is
    # quoted once in the message
    assert implicit["message"].count("passed deflection_ratio_limit") == 1
