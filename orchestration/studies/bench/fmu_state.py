"""The cost of an FMU state round trip of the plant FMU (what the implicit master pays per rollback)."""
from __future__ import annotations

from typing import Sequence

from fmpy.fmi2 import fmi2True

from flexarm.orchestration.cosim import master
from flexarm.orchestration.engines.scenarios import PLANT, Scenario
from flexarm.orchestration.studies.bench.overhead import on_instances
from flexarm.orchestration.studies.bench.timing import per_call_us


def state_roundtrip_us(scenario: Scenario, fmus, seconds: float, repeats: int) -> float:
    """Microseconds of fmi2GetFMUstate + fmi2SetFMUstate (+ fmi2FreeFMUstate) of the plant FMU, after
    initialization and a hundred steps of `scenario`."""
    def measure(ports: Sequence[master.Port]) -> float:
        for k in range(100):
            for p in ports:
                p.do_step(p.component, k * scenario.step, scenario.step, fmi2True)
        plant = next(p.unit.fmu for p in ports if p.unit.name == PLANT)

        def roundtrip():
            state = plant.getFMUstate()
            plant.setFMUstate(state)
            plant.freeFMUstate(state)
        return per_call_us(roundtrip, seconds, repeats)
    return on_instances(scenario, fmus, measure)
