"""``flexarm check``: conformance checks of FMUs, one table row per FMU.

Checks (table columns), each ``ok``, ``FAIL``, ``skip`` (cannot run here, e.g. no C compiler) or
``n/a`` (does not apply to this FMU):

* ``validate``  - ``fmpy validate``: schema, names, model structure, start values, units; no problem allowed;
* ``fmi``       - `model_description_problems`: the FMI 2.0 rules fmpy leaves out and the project's policy
  (see there);
* ``c-host``    - the FMU run by a C host without Python (``orchestration/interop/fmi_host.c``, `c_host`):
  instantiate, initialize, steps, fmi2Reset, the same steps again, which must repeat the first run;
* ``simulate``  - ``fmpy simulate`` of its DefaultExperiment (or up to ``--stop-time``, rounded to a
  whole number of DefaultExperiment steps): finite outputs up to the stop time;
* ``lifecycle`` - instantiate, initialize, step, reset, initialize, step (same outputs), terminate, free,
  twice in this process;
* ``var-step``  - canHandleVariableCommunicationStepSize honoured: steps of varying size, half and
  multiples of the default step, accepted, and the outputs at a common time agree with those of
  uniform steps (to 1e-3 relative);
* ``deps``      - the Outputs dependencies of ModelStructure hold: changing an input leaves every output
  that does not list it unchanged;
* ``state``     - with canGetAndSetFMUstate: restoring a state, and a serialized state in a fresh
  instance, repeat the run bit for bit.

An SSP package (``.ssp``, `interop.ssp`) gets two checks, the others read ``n/a``: ``validate``
(the SSD against the SSP 1.0 schema, and planned as a system of the orchestrator) and ``simulate``
(``fmpy.ssp.simulation.simulate_ssp`` of its DefaultExperiment or up to ``--stop-time``).
``flexarm check --all`` adds the closed-loop FMU and the SSP package of every case and controller
(default alpha), written into ``build/closed_loop``; their DefaultExperiment is the paper's 20 s,
so give ``--stop-time`` for a quick check.

A run the FMU itself stops with fmi2Discard and a reason in its log (`cosim.stopped_by_discard`:
the paper's scenarios diverge with the paper's gains) ends a check that steps, which then passes
with the detail "stopped by fmi2Discard at t = ...: <the FMU's message>", the rows before the stop
checked as usual (finite outputs); the closed-loop FMU discards a step its nested FMUs discard and
quotes their reason. Any other failed step (fmi2Error, fmi2Fatal, a discard
without a reason) fails the check; ``flexarm check`` lists the stops below the table.

The checks run the FMUs in this process (fmpy) and in child processes (the C host).

The code, by responsibility: `checks` (each check, and `check_fmus` running them), `harness` (an FMU
instance in this process and its short runs), `fmi_rules` (`model_description_problems`), `report`
(the table and its details) and `products` (the files checked by default).
"""
from flexarm.orchestration.interop.check.checks import CHECKS, FAIL, NA, OK, SKIP, Result, check_fmus
from flexarm.orchestration.interop.check.fmi_rules import model_description_problems
from flexarm.orchestration.interop.check.harness import FmpyInstance
from flexarm.orchestration.interop.check.products import CLOSED_LOOP_DIR, closed_loop_products, default_fmus
from flexarm.orchestration.interop.check.report import format_report, passed

__all__ = ["CHECKS", "CLOSED_LOOP_DIR", "FAIL", "NA", "OK", "SKIP", "FmpyInstance", "Result", "check_fmus",
           "closed_loop_products", "default_fmus", "format_report", "model_description_problems", "passed"]
