"""Parameter sweeps of the paper's loop on a Dask cluster: ``flexarm sweep``.

A sweep runs one base scenario (`scenarios.make_scenario`) many times with some run options or
FMU parameters changed, one full closed-loop run each (a co-simulation, or the monolithic engine
where the spec sets ``engine``), and collects one row per run in ``DIR/runs.csv``; when the runs
are done it draws the metrics against the swept parameters (`sweep.plot`: PNG figures and
``DIR/summary.md``), which ``flexarm sweep --plot DIR`` redraws.

Spec format (TOML)
------------------
::

    description = "What the sweep asks"   # optional, quoted in DIR/summary.md
    keep_results = false                   # optional: keep each run's results.csv and
                                           # metrics.json in DIR/runs/<run_id>/

    [base]                     # the scenario every run starts from, as `flexarm run` options
    case = 2                   # 1 or 2 (the paper's cases)
    controller = "proposed"    # "proposed" (eq. 8) or "lewis" (eq. 11)
    alpha = 1.0                # default: the case's alpha
    stop_time = 20.0           # s
    step = 1e-4                # communication step, s
    output_interval = 1e-3     # optional; the metrics are taken over the written rows
    master = "gauss-seidel"    # or "jacobi"
    engine = "cosim"

    [base.set]                 # start values of FMU variables in every run (like --set)
    "plant.N[1]" = 2

    [grid]                     # the Cartesian product of its axes (the last one varies fastest)
    alpha = [0.0, 0.5, 1.0]                            # a run option of [base] ...
    "plant.m_p" = [0.0, 0.01]                          # ... or an FMU variable instance.variable
    "controller.E & controller.Q" = [30.0, 90.0]       # linked: both names take each value
    "plant.m_p & plant.J_p" = [[0.0, 0.0], [0.01, 5e-4]]   # zipped: one value per name

    [random]                   # n samples drawn with numpy's default_rng(seed)
    n = 20
    seed = 1
    "plant.m_p" = { uniform = [0.0, 0.05] }
    "plant.damping" = { log_uniform = [0.1, 1.0] }
    "plant.N[1]" = { integers = [1, 4] }               # both ends included
    controller = { choice = ["proposed", "lewis"] }

An axis is a run option (case, controller, alpha, stop_time, step, output_interval, master,
engine) or an FMU variable of an instance of the loop (``plant``, ``controller``,
``trajectory``; array elements by FMI name, ``controller.Kp[1]``, ``plant.delta0[1,2]``); several
names joined with ``&`` form one axis. ``[[grid]]`` may be given several times: the runs are the
union of the grids (e.g. one grid per controller when they have different gains). With both a
grid and ``[random]``, every grid point is combined with each of the same n samples, so
compared runs see the same random draws. A name may appear once per grid-and-random
combination. Values of run options are checked when the spec is read (a spec error stops the
sweep before it starts); an FMU value the FMU rejects (unknown variable, out of range) makes
that run an error row.

Runs and results
----------------
Each run has an id derived from its complete scenario (a hash of the settings and every start
value; equal settings give the same id whatever spec they come from). ``DIR/runs.csv`` has one
row per run, appended as runs finish (in completion order), columns: ``run_id``, ``status``,
``message``, the run settings (case, controller, alpha, engine, master, stop_time, step,
output_interval), one column per swept FMU variable (empty when the run's grid does not set
it), every metric of ``flexarm run`` (`runner.run_scenario`; a metric per link ``name[i]``),
``warnings`` and ``fmus`` (a digest of the FMU files used). Status: that of the run
(completed, diverged, failed, interrupted), ``error`` when the run could not start (the message
says why: a rejected value, a missing FMU, an FMU file that changed) and ``lost`` when the
workers running it died: Dask runs a task whose worker died again on another worker, up to
``distributed.scheduler.allowed-failures`` times (3 by default), then gives it up (the message is
Dask's KilledWorker); a local cluster left without any worker (a nanny may fail to restart a worker
killed while starting) gives up the runs not yet done after `cluster.NO_WORKERS_TIMEOUT` (Dask's
NoWorkerError) instead of waiting forever. Each row is written whole by one write, so a sweep killed or interrupted
keeps whole rows; a row that cannot be written (no space left on the device) ends the sweep with
an error naming ``runs.csv``, the rows before it kept. The spec is copied to ``DIR/sweep.toml``.
While it runs, a sweep holds ``DIR/.flexarm.lock`` (`output_lock`): another sweep or a
``flexarm reproduce`` on DIR is refused, naming it.

``--resume`` continues a sweep in DIR: runs already in the table are skipped, rows with status
interrupted, lost or error are run again, and a last row cut off by a kill in the middle of its
write is dropped (a one-line warning) and its run run again. A spec with more values (a finer
grid, more samples) can be resumed into the same DIR as long as it sweeps the same FMU
variables: only the new runs run. A spec that does not have every run of the table (a changed
[base], other axes, values no longer swept, other random draws) is refused with what differs
from ``DIR/sweep.toml``: a table never mixes two studies.

Workers and FMU files
---------------------
Runs are Dask (``dask.distributed``) tasks. Without ``--scheduler`` a LocalCluster of worker
processes with one thread each is started on this machine (default: one worker per CPU, at
most one per run): the FMUs are pythonfmu slaves living in the Python interpreter of the
process that loads them, so a process gains nothing from running two co-simulations at once.
With ``--scheduler ADDRESS`` the sweep runs on an existing cluster, whose workers should also
have one thread each (a worker process with more threads still runs one co-simulation at a
time)::

    dask scheduler                                        # on one machine
    dask worker tcp://HOST:8786 --nworkers 4 --nthreads 1 # on each machine, same Python environment
    flexarm sweep spec.toml --out DIR --scheduler tcp://HOST:8786 --fmus /shared/fmus

Every FMU is instantiated in the worker that runs the co-simulation, from the FMU files at the
absolute paths the client gives (``--fmus DIR``, or the project's FMUs built in build/fmus):
on a cluster the FMU directory must be on a filesystem shared by the client and all workers,
at the same path. The client sends the SHA-256 of each file with the run; a worker that cannot
read a file, or reads different bytes, records the run as an error instead of running other
models. ``DIR`` is written by the client only, except with ``keep_results`` where the workers
write ``DIR/runs/<run_id>/`` (then DIR must be shared too).

The code, by responsibility: `spec` (the spec read and checked, its runs), `worker` (one run in a
worker process), `table` (``runs.csv`` written and read), `resume` (what ``--resume`` runs, refuses
and repairs), `cluster` (the runs on a Dask cluster), `progress` (the progress line) and `plot`
(figures and ``summary.md``; imported on its own, since it needs matplotlib).
"""
from flexarm.orchestration.studies.sweep.cluster import SweepReport, dask_client, run_sweep, sweep_throughput
from flexarm.orchestration.studies.sweep.spec import SweepRun, SweepSpec, expand, load_spec, parse_spec
from flexarm.orchestration.studies.sweep.table import ERROR, LOST, RUNS_CSV, RUNS_DIR, SPEC_COPY, read_table

__all__ = ["ERROR", "LOST", "RUNS_CSV", "RUNS_DIR", "SPEC_COPY", "SweepReport", "SweepRun", "SweepSpec",
           "dask_client", "expand", "load_spec", "parse_spec", "read_table", "run_sweep", "sweep_throughput"]
