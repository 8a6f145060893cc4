"""Independent equations of motion for the tests, written from their sources and not from
symoden_bench: the pendulum's q'' = -15 sin q + 3 u (the authors' public gym environment), gymnasium's ``CartPoleEnv``
(Barto-Sutton) and ``AcrobotEnv._dsdt`` ("book") formulas with the paper's constants. Where the
fully-actuated variants add a torque, it enters through the same Lagrangian (derivation in each
function). State s = (q, v), shape (B, 2 nq); u (B, nu); returns ds/dt."""

import numpy as np


def pendulum(s, u):
    q, v = s[:, 0], s[:, 1]
    return np.stack([v, -15.0 * np.sin(q) + 3.0 * u[:, 0]], axis=1)


def cartpole(s, u):
    """gym CartPoleEnv with masscart = masspole = 0.5, length (half) = 0.5, gravity = 9.8, theta = 0
    upright. A hinge torque tau (u[:, 1], fully actuated) adds tau / (m_p l) to gym's numerator:
    its equation reads m_p l cos(th) x'' + (4/3) m_p l^2 th'' - m_p g l sin(th) = tau."""
    gravity, masscart, masspole, length = 9.8, 0.5, 0.5, 0.5
    total_mass, polemass_length = masscart + masspole, masspole * length
    x, th, xd, thd = s.T
    force = u[:, 0]
    tau = u[:, 1] if u.shape[1] > 1 else 0.0
    costh, sinth = np.cos(th), np.sin(th)
    temp = (force + polemass_length * thd ** 2 * sinth) / total_mass
    thacc = (gravity * sinth - costh * temp + tau / polemass_length) / (
        length * (4.0 / 3.0 - masspole * costh ** 2 / total_mass))
    xacc = temp - polemass_length * thacc * costh / total_mass
    return np.stack([xd, thd, xacc, thacc], axis=1)


def acrobot(s, u):
    """gym AcrobotEnv._dsdt, book dynamics: m = 1, l1 = 1, lc = 0.5, I = 1, g = 9.8, a = elbow
    torque. A shoulder torque tau (u[:, 1]) enters the first equation d1 th1'' + d2 th2'' + phi1
    = tau, which adds -d2 tau / d1 to the numerator of th2'' and tau / d1 to th1''."""
    m1 = m2 = 1.0
    l1, lc1, lc2, I1, I2, g = 1.0, 0.5, 0.5, 1.0, 1.0, 9.8
    theta1, theta2, dtheta1, dtheta2 = s.T
    a = u[:, 0]
    tau = u[:, 1] if u.shape[1] > 1 else 0.0
    d1 = m1 * lc1 ** 2 + m2 * (l1 ** 2 + lc2 ** 2 + 2 * l1 * lc2 * np.cos(theta2)) + I1 + I2
    d2 = m2 * (lc2 ** 2 + l1 * lc2 * np.cos(theta2)) + I2
    phi2 = m2 * lc2 * g * np.cos(theta1 + theta2 - np.pi / 2.0)
    phi1 = (-m2 * l1 * lc2 * dtheta2 ** 2 * np.sin(theta2)
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * np.sin(theta2)
            + (m1 * lc1 + m2 * l1) * g * np.cos(theta1 - np.pi / 2) + phi2)
    ddtheta2 = (a - d2 * tau / d1 + d2 / d1 * phi1
                - m2 * l1 * lc2 * dtheta1 ** 2 * np.sin(theta2) - phi2) / (
        m2 * lc2 ** 2 + I2 - d2 ** 2 / d1)
    ddtheta1 = (tau - d2 * ddtheta2 - phi1) / d1
    return np.stack([dtheta1, dtheta2, ddtheta1, ddtheta2], axis=1)


EOM = {"pendulum": pendulum, "cartpole": cartpole, "cartpole-fa": cartpole,
       "acrobot": acrobot, "acrobot-fa": acrobot}


def rk4(f, s, u, h, steps):
    """Classic RK4 with u held: (B, steps + 1, dim)."""
    out = [s]
    for _ in range(steps):
        k1 = f(s, u)
        k2 = f(s + h / 2 * k1, u)
        k3 = f(s + h / 2 * k2, u)
        k4 = f(s + h * k3, u)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(s)
    return np.stack(out, axis=1)
