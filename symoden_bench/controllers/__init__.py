"""Swing-up controllers of the underactuated systems built from any model (the true one, or a
learned family's), and an episode runner over `symoden_bench.envs`.

    >>> from symoden_bench import controllers as C
    >>> cm = C.ControlModel.truth("pendulum")            # or C.ControlModel.learned(model, ...)
    >>> ctrl = C.SwingUpLQR(cm, u_max=2.0)               # or C.MPPICatch(cm, u_max=2.0)
    >>> res = C.run_episodes(ctrl, "pendulum", seeds=range(5), u_max=2.0)
    >>> res.success, res.time_to_target_s

python-control is imported as ``import control as ct`` (absolute), apart from the module
`symoden_bench.control` (fully-actuated energy shaping).
"""

from symoden_bench.controllers.episode import HOLD_S, SPEED_TOL, TILT_TOL, Episodes, run_episodes
from symoden_bench.controllers.model import (DOMAIN_TASK, ControlModel, Linearization, ModelLacks,
                                             TaskMismatch)
from symoden_bench.controllers.mpc import MPPI, MPPICatch
from symoden_bench.controllers.swingup import LQR, EnergyPump, SwingUpLQR

__all__ = ["ControlModel", "Linearization", "ModelLacks", "TaskMismatch", "DOMAIN_TASK", "LQR",
           "EnergyPump", "SwingUpLQR", "MPPI", "MPPICatch", "Episodes", "run_episodes",
           "TILT_TOL", "SPEED_TOL", "HOLD_S"]
