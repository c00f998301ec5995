"""The co-simulation layer: system plans, FMU instances, the masters and step control.

Its modules import each other (and ``..errors``) relatively only: the closed-loop FMU
(`interop.closed_loop_slave`) carries a copy of this package under a name of its own.
"""
