"""Co-simulation slave of the desired tip trajectory (section 5 of the paper and other profiles)."""

import math
from typing import Any, Dict, Optional

from ..base import STEPPING, TERMINATED, FlexarmSlave
from .trajectory import PAPER_T_SWITCH, PROFILE_NAMES, Trajectory


class TipTrajectory(FlexarmSlave):
    """Desired tip angles of the two links with their first and second derivatives.

    The outputs are the trajectory at the slave's current time: at the start time after
    initialization, then at the end of every step. Profiles (parameter ``profile``):
    0 the paper's sin t / cos t held from t_switch on, 1 steps of ``amplitude`` at t_switch,
    2 sinusoids ``amplitude sin(2 pi frequency t + phase)`` held from t_switch on,
    3 quintic rest-to-rest moves from 0 to ``amplitude`` over [0, t_switch]
    (see :mod:`.trajectory`).
    """

    description = ("Desired tip trajectory of a two-link flexible arm: y_1d = sin t, y_2d = cos t held "
                   "from 3 pi / 2 on (Tang, Sun, Sun, Hu, IJCAS 2006, section 5), or a step, sinusoid or "
                   "quintic profile")
    default_experiment = dict(start_time=0.0, stop_time=20.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        names = ", ".join(f"{number} {name}" for number, name in sorted(PROFILE_NAMES.items()))
        self.declare("profile", "parameter", kind=int, start=0, min=min(PROFILE_NAMES), max=max(PROFILE_NAMES),
                     description=f"Trajectory profile: {names}")
        self.declare("t_switch", "parameter", unit="s", start=PAPER_T_SWITCH, min=1e-9,
                     description="Time the trajectory stops (paper, sinusoid), steps (step) or arrives "
                                 "(quintic); paper: 3 pi / 2")
        self.declare("amplitude", "parameter", shape=(2,), unit="rad", start=1.0,
                     description="Amplitude of link {i}: step height, sinusoid amplitude or quintic "
                                 "target (not used by the paper profile)")
        self.declare("frequency", "parameter", shape=(2,), unit="Hz", start=0.5 / math.pi, min=0.0,
                     description="Frequency of the sinusoid of link {i}")
        self.declare("phase", "parameter", shape=(2,), unit="rad", start=(0.0, 0.5 * math.pi),
                     description="Phase of the sinusoid of link {i}")
        self.declare("y_d", "output", shape=(2,), unit="rad", description="Desired tip angle of link {i}")
        self.declare("y_d_dot", "output", shape=(2,), unit="rad/s",
                     description="Desired tip angular rate of link {i}")
        self.declare("y_d_ddot", "output", shape=(2,), unit="rad/s2",
                     description="Desired tip angular acceleration of link {i}")
        self.trajectory: Optional[Trajectory] = None

    def _update_outputs(self, t: float) -> None:
        assert self.trajectory is not None, "on_initialize makes the trajectory"
        self.y_d, self.y_d_dot, self.y_d_ddot = self.trajectory.evaluate(t)

    def _make_trajectory(self) -> Trajectory:
        return Trajectory(self.profile, self.t_switch, self.amplitude, self.frequency, self.phase)

    def on_initialize(self) -> None:
        self.trajectory = self._make_trajectory()
        self._update_outputs(self.time)

    def advance(self, t: float, h: float) -> bool:
        self._update_outputs(t + h)
        return True

    # ---- FMU state: nothing beyond the time and the variables; the trajectory follows the parameters --
    def restore_internal_state(self, state: Dict[str, Any]) -> None:
        self.trajectory = self._make_trajectory() if self.state in (STEPPING, TERMINATED) else None
