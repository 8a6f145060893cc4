"""Energy-based swing-up with an LQR catch near upright, built from a `ControlModel` alone.

Pumping laws (from the model's energy E and its field, never the true physics unless the model
is the truth):

- pendulum: u = u_max tanh(k_E (E_up - E) (dEdot/du) / u_max), energy pumping saturated
  smoothly at the limit; dEdot/du = dE/dv . d(dv/dt)/du (autograd), which is qdot g for the true
  pendulum, so u ~ k_E (E_up - E) qdot g.
- cartpole: Astrom & Furuta (2000), "Swinging up a pendulum by energy control", Automatica 36(2):
  the pole's own energy E_p = E(q, (0, phidot)) (the cart held still) is driven to its upright
  value by the cart's acceleration a = sat_amax(k_E (E_up - E_p) sign(dE_p_dot/da)), to which a
  centring term -k_x x - k_v xdot is added (the rail's range); the force realises a through the
  model's field (collocated partial feedback linearization).
- acrobot: Spong (1995), "The swing up control problem for the acrobot", IEEE Control Systems
  Magazine 15(1): collocated partial feedback linearization of the elbow, u = Mbar a2 + hbar
  (Mbar, hbar from the model's field: dv2/dt = a0_2 + b_2 u), with the posture loop
  a2 = -k_p q2 - k_d q2dot, plus the energy pump -k_E (E - E_up) dEdot/du, the model's
  dE/dv . d(dv/dt)/du (q2dot for the true acrobot, whose dE/dt = q2dot u), so the pump raises E
  while E < E_up. ``law="lyapunov"`` instead takes
  Spong's energy-and-posture Lyapunov function W = k_E Et^2 / 2 + k_p q2^2 / 2 + k_d q2dot^2 / 2,
  a2 = -(q2dot + k_p q2 + k_E Et hbar) / (k_d + k_E Et Mbar), dW/dt = -q2dot^2 (measured: slower,
  no swing-up in 20 s at the gains tried).

A learned energy is the true one times 1 / beta (velocity data) plus an offset. The offset
cancels in E - E_up, but the scale does not: the pumps carry E twice (E - E_up and dEdot/du), so
in the model's own units they act 1 / beta^2 as hard (measured: a SymODEN acrobot with beta =
12.8 stayed within 0.06 rad of hanging for 20 s). The pump therefore puts E back in joules with
the model's own `ControlModel.energy_unit` s (its input's power against the actuator's, no
truth): E / s, 1 for the truth.

The catch: LQR (python-control's `lqr`) on the model's linearization about upright
(`ControlModel.linearize`), with the Lyapunov function e^T S e of its Riccati solution S. Switching
rule: LQR once e^T S e <= rho, rho = CATCH * rho_lin, where rho_lin is the largest level on which
the LQR's u stays within the actuator limit (min_i (u_max_i - |u_eq_i|)^2 / (K_i S^-1 K_i^T));
back to pumping if e^T S e > LEAVE * rho (hysteresis, so the two laws do not chatter).
"""

from __future__ import annotations

import control as ct
import numpy as np
import torch

from symoden_bench.closedloop.model import ControlModel, power_per_u, wrap

LQR_WEIGHTS = {
    # (Q diagonal over (dq, v), R diagonal over u); see `LQR`
    "pendulum": ((10.0, 1.0), (1.0,)),
    "cartpole": ((10.0, 50.0, 1.0, 1.0), (0.1,)),
    "acrobot": ((10.0, 10.0, 1.0, 1.0), (1.0,)),
}
"""Per domain (Q, R) of the LQR catch; errors in rad or m (and per s), u in N or N m."""

PUMP_GAINS = {
    "pendulum": {"k_E": 10.0},
    "cartpole": {"k_E": 20.0, "a_max": 6.0, "k_x": 1.0, "k_v": 1.5},
    "acrobot": {"k_E": 5.0, "k_p": 10.0, "k_d": 2.0},
}
"""Per domain gains of the pumping laws (units: per J s, m/s^2, 1/s^2, 1/s as each law's)."""

CATCH = 3.0
"""rho = CATCH * rho_lin: the catch region's level, in units of the unsaturated LQR's largest.
Measured on the true cartpole (seeds 100-119): at 1, 16/20 swing-ups held within the 10 s (the
catch came late); at 3, 20/20, the LQR saturating briefly at the region's edge; the pendulum
and the acrobot, 20/20 at both."""
LEAVE = 4.0
"""Back to pumping once e^T S e > LEAVE * rho."""


def _t(a):
    return torch.as_tensor(np.asarray(a, dtype=np.float64))


class LQR:
    """u = u_eq - K e, e = (wrap(q - q*), v) (2 nq,), from the model's A, B (autograd Jacobians)
    and python-control's `lqr`; clipped to +-u_max (N or N m). ``Q``, ``R``: diagonals (or
    matrices) of the weights; default LQR_WEIGHTS of the domain."""

    name = "lqr"
    needs = ("field",)

    def __init__(self, cm: ControlModel, u_max, Q=None, R=None):
        cm.require(self.needs, "LQR")
        self.cm = cm
        Qd, Rd = LQR_WEIGHTS[cm.domain]
        self.Q, self.R = _weight(Qd if Q is None else Q), _weight(Rd if R is None else R)
        self.lin = cm.linearize()
        K, S, E = ct.lqr(self.lin.A, self.lin.B, self.Q, self.R)
        self.K, self.S, self.poles = np.asarray(K), np.asarray(S), np.asarray(E)
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (cm.nu,)).copy()
        Sinv = np.linalg.inv(self.S)
        room = np.maximum(self.u_max - np.abs(self.lin.u_eq), 0.0)
        self.rho_lin = float(np.min(room ** 2 / np.einsum("ij,jk,ik->i", self.K, Sinv, self.K)))

    def error(self, q, v):
        """e (B, 2 nq): (q - q*, angles wrapped, then v)."""
        dq = np.asarray(q) - self.cm.q_up
        dq = np.where(self.cm.angular, wrap(dq), dq)
        return np.concatenate([dq, np.asarray(v)], axis=-1)

    def lyapunov(self, q, v):
        """e^T S e (B,)."""
        e = self.error(q, v)
        return np.einsum("bi,ij,bj->b", e, self.S, e)

    def control(self, q, v):
        """u (B, nu) at q, v (B, nq)."""
        u = self.lin.u_eq - self.error(q, v) @ self.K.T
        return np.clip(u, -self.u_max, self.u_max)

    def reset(self, n: int) -> None:
        pass

    def __call__(self, x):
        """u (B, nu) at observations x (B, obs_dim)."""
        return self.control(*self.cm.to_qv(np.asarray(x, dtype=np.float64)))


def _weight(w) -> np.ndarray:
    """A weight matrix from a diagonal (1-d) or a matrix (2-d)."""
    w = np.asarray(w, dtype=np.float64)
    return np.diag(w) if w.ndim == 1 else w


def _sign(a):
    """sign with sign(0) = 1 (a pump at rest pushes one way rather than not at all)."""
    return np.where(a >= 0, 1.0, -1.0)


class EnergyPump:
    """The domain's pumping law above (numpy in, numpy out); needs the model's energy and
    field. Gains: PUMP_GAINS of the domain, overridden by keywords."""

    name = "energy"
    needs = ("energy", "field")

    def __init__(self, cm: ControlModel, u_max, **gains):
        cm.require(self.needs, "energy swing-up")
        self.cm, self.gains = cm, {**PUMP_GAINS[cm.domain], **gains}
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (cm.nu,)).copy()
        self.s = cm.energy_unit()
        self.E_up = cm.energy_up() / self.s

    def control(self, q, v):
        qt, vt = _t(q), _t(v)
        a0, b = (t.numpy() for t in self.cm.control_gain(qt, vt))
        u = getattr(self, f"_{self.cm.domain}")(qt, vt, a0, b)
        return np.clip(u, -self.u_max, self.u_max)

    def _energy_and_dv(self, q, v):
        """E (B,) and dE/dv (B, nq) in joules (the model's, over its unit s)."""
        E, dE = self.cm.energy_and_dv(q, v)
        return E / self.s, dE / self.s

    def _pendulum(self, q, v, a0, b):
        E, dE = self._energy_and_dv(q, v)
        rate = power_per_u(dE, b)                          # dEdot/du
        # saturated smoothly: u_max tanh(k_E (E_up - E) rate / u_max)
        return self.u_max * np.tanh(self.gains["k_E"] * (self.E_up - E)[:, None] * rate
                                    / self.u_max)

    def _cartpole(self, q, v, a0, b):
        g = self.gains
        v_pole = v.clone()
        v_pole[:, 0] = 0.0                                 # the pole's energy: cart held still
        E_p, dE = self._energy_and_dv(q, v_pole)
        q_up = q.clone()
        q_up[:, 1] = 0.0
        E_up = self.cm.energy(q_up, torch.zeros_like(v)).detach().numpy() / self.s
        # d(phi'')/d(x'') through the field, so dE_p/dt per unit cart acceleration:
        rate = dE[:, 1] * b[:, 1, 0] / b[:, 0, 0]
        x, xdot = q[:, 0].numpy(), v[:, 0].numpy()
        a = np.clip(g["k_E"] * (E_up - E_p) * _sign(rate), -g["a_max"], g["a_max"])
        a = a - g["k_x"] * x - g["k_v"] * xdot
        return ((a - a0[:, 0]) / b[:, 0, 0])[:, None]

    def _acrobot(self, q, v, a0, b):
        g = self.gains
        E, dE = self._energy_and_dv(q, v)
        Et = E - self.E_up
        Mbar, hbar = 1.0 / b[:, 1, 0], -a0[:, 1] / b[:, 1, 0]   # u = Mbar q2'' + hbar
        q2, q2dot = wrap(q[:, 1].numpy()), v[:, 1].numpy()
        if g.get("law", "posture") == "lyapunov":
            den = g["k_d"] + g["k_E"] * Et * Mbar
            den = np.where(np.abs(den) < 1e-3, 1e-3, den)
            a2 = -(q2dot + g["k_p"] * q2 + g["k_E"] * Et * hbar) / den
            return (Mbar * a2 + hbar)[:, None]
        # PFL posture loop on the elbow plus the energy pump -k_E Et dEdot/du, dEdot/du the
        # model's (dE/dv . d(dv/dt)/du; q2dot for the true acrobot)
        rate = power_per_u(dE, b)[:, 0]
        a2 = -g["k_p"] * q2 - g["k_d"] * q2dot
        return (Mbar * a2 + hbar - g["k_E"] * Et * rate)[:, None]

    def reset(self, n: int) -> None:
        pass

    def act(self, x, rows):
        """u (N, nu) at observations x (N, obs_dim), computed on the rows ``rows`` (bool (N,))
        only (zero elsewhere)."""
        x = np.asarray(x, dtype=np.float64)
        u = np.zeros((len(x), self.cm.nu))
        if rows.any():
            u[rows] = self.control(*self.cm.to_qv(x[rows]))
        return u

    def __call__(self, x):
        return self.control(*self.cm.to_qv(np.asarray(x, dtype=np.float64)))


class Catch:
    """A swing-up law far from upright, the LQR catch near it (the module's switching rule):
    ``far`` is a controller with `reset(n)` and `act(x, rows)` (u (N, nu), of which the rows
    ``rows`` are used; only those need computing). Stateful per episode (the mode of each of the batch's
    states): call `reset(n)` first."""

    def __init__(self, cm: ControlModel, u_max, far, catch: float = CATCH, leave: float = LEAVE,
                 lqr: dict | None = None):
        self.cm, self.far = cm, far
        self.lqr = LQR(cm, u_max, **(lqr or {}))
        self.rho = catch * self.lqr.rho_lin
        self.rho_leave = leave * self.rho
        self.caught = np.zeros(0, dtype=bool)

    def reset(self, n: int) -> None:
        self.caught = np.zeros(n, dtype=bool)
        self.far.reset(n)

    def __call__(self, x):
        """u (N, nu) at observations x (N, obs_dim)."""
        x = np.asarray(x, dtype=np.float64)
        q, v = self.cm.to_qv(x)
        W = self.lqr.lyapunov(q, v)
        if self.caught.shape != W.shape:
            self.reset(len(W))
        self.caught = np.where(self.caught, W <= self.rho_leave, W <= self.rho)
        u = self.lqr.control(q, v)
        far = ~self.caught
        if far.any():
            u[far] = self.far.act(x, far)[far]
        return u


class SwingUpLQR(Catch):
    """Energy pumping (`EnergyPump`) far from upright, the LQR catch near it."""

    name = "swingup-lqr"
    needs = ("energy", "field")

    def __init__(self, cm: ControlModel, u_max, catch: float = CATCH, leave: float = LEAVE,
                 lqr: dict | None = None, pump: dict | None = None):
        cm.require(self.needs, "energy swing-up + LQR")
        super().__init__(cm, u_max, EnergyPump(cm, u_max, **(pump or {})), catch, leave, lqr)
