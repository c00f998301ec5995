"""Exit codes of every ``flexarm`` command, in one place.

0 the work completed (a diverged run is a result, not an error); 1 something failed while it ran (an
FMU error, a failed check, a failed sweep run: what was computed is written); 2 it could not start
(missing or corrupt FMU, unknown variable, bad value, inconsistent options), reported in one line;
130 interrupted by Ctrl-C (what was computed is written).
"""
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CONFIGURATION = 2
EXIT_INTERRUPTED = 130
