"""Energy shaping with damping injection (the paper's section 2.2 and appendix B) over any
`ControlModel` with an energy and an input matrix, for fully actuated systems (g square):

    u = g^-1 ((1 - a) dV/dq - s K_p (q - q*) - K_d p),   p = dE/dv,

which shapes the potential to V_d = a V + s (q - q*)^T K_p (q - q*) / 2 (a = -1: V_d = -V, its
minimum upright) and injects damping on the model's own momentum p = M(q) dq/dt. V(q) = E(q, 0),
g and p are the model's, s its energy per true joule (`ControlModel.energy_unit`).

Why p and s: a model learned from velocities knows M^-1, V and g only up to one scale beta
(M^-1 = beta M_true^-1, V = V_true / beta + c, g = g_true / beta; the paper's section 4.3), so
g^-1 carries beta, dV/dq and p = M dq/dt carry 1 / beta, and the law is the true one for every
beta; damping on dq/dt would act beta times as hard, and K_p, a quadratic of true units, needs
s = 1 / beta. The gains are therefore stated, and measured, on the true model.
"""

from __future__ import annotations

import numpy as np
import torch

from symoden_bench.closedloop.model import ControlModel, ModelLacks, wrap


class EnergyShaping:
    """The law above from ``cm``: ``K_d`` (on p, 1/s), ``a``, ``K_p`` (nq, nq) and
    ``q_target`` (nq,) of the quadratic part (J per rad^2 or m^2 of the true system). Refused
    (ModelLacks, one line) before any step for a model without energy and g, or an underactuated
    system. ``u_max`` is the episode loop's to apply; the law itself is not limited."""

    name = "energy-shaping"
    needs = ("shaping",)

    def __init__(self, cm: ControlModel, u_max=None, *, K_d: float, a: float = -1.0, K_p=None,
                 q_target=None):
        cm.require(self.needs, "energy shaping")
        if not cm.sys.fully_actuated:
            raise ModelLacks(f"energy shaping needs a fully actuated system; {cm.sys.name} has "
                             f"nu = {cm.nu} actuator(s) for nq = {cm.nq} coordinates")
        if not (np.isfinite(K_d) and K_d >= 0):
            raise ValueError(f"K_d must be a finite number >= 0, not {K_d!r}")
        self.cm, self.K_d, self.a = cm, float(K_d), float(a)
        self.K_p = None if K_p is None else np.asarray(K_p, dtype=np.float64)
        self.q_target = cm.q_up if q_target is None else np.asarray(q_target, dtype=np.float64)
        self.s = cm.unit

    def control(self, q, v):
        """u (B, nu) at q, v (B, nq)."""
        qt, vt = (torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in (q, v))
        _, p = self.cm.energy_and_dv(qt, vt)
        force = (1 - self.a) * self.cm.potential_grad(qt) - self.K_d * p
        if self.K_p is not None:
            e = np.asarray(q) - self.q_target
            e = np.where(self.cm.angular, wrap(e), e)
            force = force - self.s * e @ self.K_p.T
        g = self.cm.input_matrix(qt).detach().numpy()
        return np.linalg.solve(g, force[..., None])[..., 0]

    def reset(self, n: int) -> None:
        pass

    def __call__(self, x):
        """u (B, nu) at observations x (B, obs_dim)."""
        return self.control(*self.cm.to_qv(np.asarray(x, dtype=np.float64)))
