"""Where the implicit master iterates: the torn inputs of a system and the instances they reach.

The master visits the instances in the plan's order (`system`): an input fed by an instance visited
earlier can be set to that instance's output at the step's end before its own instance steps; an
input fed by the same or a later instance cannot, its source has not stepped yet. Such an input is
*torn*: the explicit masters hold its value from the step's start, the implicit master
(`implicit_master`) iterates on it. Everything here is read from the plan's connections and order;
nothing of the models is known.

* interface: the row positions of the outputs that feed torn inputs, one unknown each (inputs fed
  by the same output hold the same value);
* holders: the instances with torn inputs;
* looped: the instances whose outputs at the step's end depend on the interface values (the
  holders, the owners of the interface outputs, and every instance fed, directly or through
  others, by one of these); they are stepped again in each iteration, the others once per step;
* followers: the looped instances that are not holders, all of whose inputs come from instances
  visited before them;
* probes: the row positions of the holders' outputs that a follower reads or that are interface
  values themselves (where the master models the holders' outputs as affine in the interface);
* sensed: the looped instances visited up to the last holder, the ones a finite-difference
  sensitivity of the holders' outputs needs to step again; trailing: the followers after it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence, Set, Tuple

from .system import SystemPlan

#: Per instance, in the visiting order: the row positions its inputs read and the positions of its outputs.
Wiring = Sequence[Tuple[Sequence[int], range]]


@dataclass(frozen=True)
class TornInputs:
    """Positions in the visiting order (instances) and in the output row (signals); module docstring."""

    interface: Tuple[int, ...]
    holders: Tuple[int, ...]
    looped: Tuple[int, ...]
    followers: Tuple[int, ...]
    probes: Tuple[int, ...]
    sensed: Tuple[int, ...]
    trailing: Tuple[int, ...]


def torn_inputs(wiring: Wiring) -> TornInputs:
    """The torn inputs of a system whose instances, in their visiting order, read and write the
    row positions `wiring` gives (see `plan_wiring`)."""
    owner = {j: i for i, (_, outputs) in enumerate(wiring) for j in outputs}
    interface: Set[int] = set()
    holders: List[int] = []
    upstream: Set[int] = set()
    for i, (sources, outputs) in enumerate(wiring):
        late = {j for j in sources if j not in upstream}
        if late:
            interface |= late
            holders.append(i)
        upstream.update(outputs)
    looped = set(holders) | {owner[j] for j in interface}
    grown = True
    while grown:
        reached = {i for i, (sources, _) in enumerate(wiring) if any(owner[j] in looped for j in sources)}
        grown = not reached <= looped
        looped |= reached
    followers = tuple(i for i in sorted(looped) if i not in holders)
    read = {j for i in followers for j in wiring[i][0]} | interface
    probes = tuple(sorted(j for j in read if owner[j] in holders))
    last_holder = max(holders, default=-1)
    return TornInputs(tuple(sorted(interface)), tuple(holders), tuple(sorted(looped)), followers, probes,
                      tuple(i for i in sorted(looped) if i <= last_holder),
                      tuple(i for i in followers if i > last_holder))


def plan_wiring(plan: SystemPlan) -> List[Tuple[List[int], range]]:
    """The `Wiring` of a plan: per instance in its visiting order, its inputs' sources and its outputs."""
    return [([j for _, j in plan.units[i].inputs],
             range(plan.units[i].offset, plan.units[i].offset + len(plan.units[i].outputs))) for i in plan.order]
