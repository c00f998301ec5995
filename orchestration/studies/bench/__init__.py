"""``flexarm bench``: how fast the engines run the paper's loop, and where the time goes.

One run measures, each timing the median of `Settings.repeats` repeats (fresh FMU instances):

* runs: wall time per simulated second of the co-simulation and monolithic engines on a fixed set
  of scenarios (`SCENARIOS`: one that runs its whole stop time, the reference, and one that
  diverges early), at the project's default communication step. The set-up (loading and
  initializing the FMUs or models) is timed apart; ``s_per_sim_s`` is the stepping time, from the
  first result row to the last, divided by the simulated time reached, and ``cpu_s_per_sim_s`` the
  same in CPU time of the thread that runs the loop (near the wall time of an idle machine; on a
  machine shared with other processes the wall time also counts their turns);
* the monolithic engine over the start of the reference run (`Settings.mono_start_time`, 2 s:
  the chattering of the switching term and the start of its sliding, the costliest part of a
  run), ``mono_start_s_per_sim_s``, with a cProfile split of that run (the compiled integration,
  the decisions at events, the rows, the rest);
* scaling: the reference scenario at 1x, 2x and 4x its stop time, and at 2x, 1x and 0.5x its step;
* overhead: the Gauss-Seidel master's cost per communication step against the bare fmpy calls it
  must make (per instance: fmi2SetReal of the connected inputs, fmi2DoStep, fmi2GetReal of the
  outputs, through fmpy's bound functions on preallocated buffers, with the values routed), on the
  stand-in FMUs (`packaging.stand_ins`, almost free to step, so the master's own cost shows)
  and on the project's; also fmpy's high-level ``setReal`` / ``doStep`` / ``getReal`` loop;
* implicit: the implicit master's cost per communication step against the Gauss-Seidel master's on
  the reference scenario (``implicit_over_gauss_seidel``), with its work per step: holder (plant)
  steps, follower (controller) steps and evaluations, and the share of its stepping time the FMUs
  spend in their Python code for fmi2GetFMUstate / fmi2SetFMUstate (``state_share``, under cProfile)
  with the number of such Python calls per step (``python_state_calls_per_step``; the loaders serve
  the other state calls in C);
* right-hand sides, in microseconds per call: ``ArmModel.derivative``, ``ArmModel.mass_and_bias``
  (the generated closed-form M(q) and C(q, qdot) qdot), each controller law's torque and weight
  derivative (``torque_and_derivative``);
* profile: cProfile of a short co-simulation of the reference scenario (Gauss-Seidel), split into the plant's,
  the controller's and the trajectory's doStep, the fmpy/binary layer around them, get/set,
  writing results, the loop itself and the set-up;
* FMU state: microseconds of an fmi2GetFMUstate + fmi2SetFMUstate round trip (and the
  fmi2FreeFMUstate of the copy) of the plant FMU, ``state_roundtrip_us``;
* ``--reproduce``: wall time of ``flexarm reproduce`` in a fresh process;
* ``--sweep-spec SPEC``: wall time of ``flexarm sweep SPEC`` with 2 workers in a fresh process (e.g.
  the 60-run stability map, ``examples/sweeps/stability_map.toml``);
* ``--long``: the long runs of `long_runs` (minutes).

A figure that cannot be measured in this installation (no monolithic engine, no ``reproduce``
command) is null in the JSON and named under ``missing``. Nothing is asserted: the numbers are
for comparing machines and versions.

The code: `run` (the whole bench and its settings), `timing` (timed runs, medians, time per call),
`overhead` (the master against bare fmpy calls), `implicit` (the implicit master's cost), `profiling` (where a run's time goes), `monolithic_start` and `fmu_state` and `report`
(the printed tables).
"""
from flexarm.orchestration.studies.bench.report import format_report
from flexarm.orchestration.studies.bench.run import FULL, QUICK, REFERENCE, Settings, run_bench, sweep_throughputs
from flexarm.orchestration.studies.bench.timing import median_of, per_call_us

__all__ = ["FULL", "QUICK", "REFERENCE", "Settings", "format_report", "median_of", "per_call_us", "run_bench",
           "sweep_throughputs"]
