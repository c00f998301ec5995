"""Co-simulation slave of the desired tip trajectory (section 5 of the paper and other profiles)."""

import math
from functools import partial
from typing import Any, Dict, Optional, Tuple

from ..base import STEPPING, TERMINATED, FlexarmSlave
from .native_step import OUTPUTS, TrajectoryOutputs
from .trajectory import PAPER_T_SWITCH, PROFILE_NAMES, Trajectory


class TipTrajectory(FlexarmSlave):
    """Desired tip angles of the two links with their first and second derivatives.

    The outputs are the trajectory at the slave's current time: at the start time after
    initialization, then at the end of every step. Profiles (parameter ``profile``):
    0 the paper's sin t / cos t held from t_switch on, 1 steps of ``amplitude`` at t_switch,
    2 sinusoids ``amplitude sin(2 pi frequency t + phase)`` held from t_switch on,
    3 quintic rest-to-rest moves from 0 to ``amplitude`` over [0, t_switch]
    (see :mod:`.trajectory`). With the trajectory's library the outputs are computed in C when they
    are read, at the slave's time (:mod:`.native_step`), which the FMU's loader also does, so that it
    serves the whole step; without it, in Python at every step.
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
        y_d, y_d_dot, y_d_ddot = OUTPUTS
        self.declare(y_d, "output", shape=(2,), unit="rad", getter=partial(self._output_at, y_d),
                     description="Desired tip angle of link {i}")
        self.declare(y_d_dot, "output", shape=(2,), unit="rad/s", getter=partial(self._output_at, y_d_dot),
                     description="Desired tip angular rate of link {i}")
        self.declare(y_d_ddot, "output", shape=(2,), unit="rad/s2", getter=partial(self._output_at, y_d_ddot),
                     description="Desired tip angular acceleration of link {i}")
        self.trajectory: Optional[Trajectory] = None
        #: The outputs in C for the trajectory in use, when the trajectory's library exists.
        self.native: Optional[TrajectoryOutputs] = None
        self._built_for: Optional[bytes] = None   # parameter_key() of the trajectory in use

    def _output_at(self, name: str, index: Tuple[int, ...]) -> float:
        """Element of output `name`: computed in C at the slave's time (as the FMU's loader computes it),
        else as Python's last step (or initialization) left it."""
        if self.native is not None:
            self.native.refresh()
        return getattr(self, name)[index]

    def _update_outputs(self, t: float) -> None:
        """Without the C outputs: the outputs at time t, in Python."""
        if self.native is None and self.trajectory is not None:
            self.y_d, self.y_d_dot, self.y_d_ddot = self.trajectory.evaluate(t)

    def _use_trajectory(self, trajectory: Optional[Trajectory]) -> None:
        """Make `trajectory` (None: none yet) the one in use, its outputs computed in C (by the slave and
        by the FMU's loader) when the library exists."""
        self.trajectory = trajectory
        self._built_for = None if trajectory is None else self.parameter_key()
        self.native = None if trajectory is None else TrajectoryOutputs.create(self, trajectory)
        if self.native is None:
            self.use_native(None)
        else:
            self.use_native(*self.native.native_functions(), computed=OUTPUTS)

    def on_initialize(self) -> None:
        self._use_trajectory(Trajectory(self.profile, self.t_switch, self.amplitude, self.frequency, self.phase))
        self._update_outputs(self.time)

    def advance(self, t: float, h: float) -> bool:
        self._update_outputs(t + h)    # the C outputs follow the time, t + h after the step
        return True

    # ---- FMU state: nothing beyond the time and the variables; the trajectory follows the parameters --
    def restore_internal_state(self, state: Dict[str, Any]) -> None:
        """The trajectory in use is kept when the restored parameters are those it was built for (a master
        rolling back), else built for them (None before initialization); the outputs follow the restored time."""
        if self.state not in (STEPPING, TERMINATED):
            self._use_trajectory(None)
        elif self.trajectory is None or self._built_for != self.parameter_key():
            self.on_initialize()
        self._update_outputs(self.time)
