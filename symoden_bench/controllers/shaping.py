"""Energy shaping (the paper's section 2.2, `symoden_bench.control`) as a controller of the
fully-actuated environments: observations in, u out, from a `ControlModel` (true or learned)."""

from __future__ import annotations

import numpy as np

from symoden_bench.controllers.model import ControlModel


class EnergyShapingControl:
    """u = g^-1 (dV/dq - dV_d/dq - K_d w) of ``law`` (`symoden_bench.control.EnergyShaping`'s
    fields: K_d, a, K_p, q_target, damping_on) from the model's V and g (and M = (M^-1)^-1 when
    the damping acts on p). Not clipped: a u beyond the actuator limit fails the episode.
    Refused (ModelLacks, ValueError) before any step for a family without V and g or an
    underactuated system."""

    name = "energy-shaping"
    needs = ("shaping",)

    def __init__(self, cm: ControlModel, u_max=None, **law):
        from symoden_bench import control

        cm.require(self.needs, "energy shaping")
        self.cm = cm
        self.law = (control.analytic_controller(cm.sys, **law) if cm.family == "truth"
                    else control.learned_controller(cm.model, cm.task, **law))

    def reset(self, n: int) -> None:
        pass

    def __call__(self, x):
        """u (B, nu) at observations x (B, obs_dim)."""
        q, v = self.cm.to_qv(np.asarray(x, dtype=np.float64))
        return self.law(q, v)
