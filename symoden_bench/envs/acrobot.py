"""Acrobot swing-up (``acrobot``, task 4) and the fully-actuated acrobot's upright task
(``acrobot-fa``, task 6); dt = 0.05 s.

q = (q1, q2): shoulder angle from hanging down, rad; elbow angle relative to link 1, rad; upright
at (pi, 0). u = (elbow torque[, shoulder torque]), N m. Observation (cos q1, cos q2, sin q1,
sin q2, q1dot, q2dot). Start: hanging, q = (0, 0), perturbed. Both links' world angles count for
uprightness: q1 - pi and q1 + q2 - pi.

Actuator limits: elbow |u_0| <= 10 N m by default (about twice its largest gravity torque
m2 lc2 g = 4.9 N m); ``acrobot-fa``'s shoulder |u_1| <= 40 N m (twice (m1 lc1 + m2 l1 + m2 lc2) g =
19.6 N m; the paper's upright scenario peaks at 6.0 and 18.1 N m). Time limit 20 s (400 steps, the
paper's scenario) for both.
"""

from __future__ import annotations

import numpy as np
from dm_control.rl import control

from symoden_bench.envs._base import INIT_NOISE, UprightTask, environment, wrap


class SwingUp(UprightTask):
    """Swing both links up from hanging to upright (q1, q2) = (pi, 0) with the elbow alone."""

    system = "acrobot"
    benchmark_task = "acrobot"
    q_start = (0.0, 0.0)
    u_max_default = (10.0,)
    time_limit_default = 20.0

    def tilts(self, q):
        return wrap(np.array([q[0] - np.pi, q[0] + q[1] - np.pi]))


class Upright(SwingUp):
    """Fully actuated: from hanging to upright (pi, 0), with elbow and shoulder torques."""

    system = "acrobot-fa"
    benchmark_task = "acrobot-fa"
    u_max_default = (10.0, 40.0)


def swingup(*, u_max=None, time_limit=None, init_noise=INIT_NOISE, q0=None, v0=None,
            random=None, flat_observation=False, plant_scale=1.0,
            push=0.0) -> control.Environment:
    """Acrobot swing-up. u_max: N m (default 10); time_limit: s (default 20); init_noise: the
    start's perturbation half-width (rad, rad/s); q0, v0: (2,) start; random: seed or
    np.random.RandomState; plant_scale, push: `UprightTask`'s (a shifted plant, an impulse at the
    midpoint)."""
    return environment(SwingUp, time_limit=time_limit, flat_observation=flat_observation,
                       u_max=u_max, init_noise=init_noise, q0=q0, v0=v0, random=random,
                       plant_scale=plant_scale, push=push)


def upright(*, u_max=None, time_limit=None, init_noise=INIT_NOISE, q0=None, v0=None,
            random=None, flat_observation=False, plant_scale=1.0,
            push=0.0) -> control.Environment:
    """Fully-actuated acrobot to upright. u_max: (elbow, shoulder) N m (default (10, 40));
    time_limit: s (default 20); the other options as `swingup`'s."""
    return environment(Upright, time_limit=time_limit, flat_observation=flat_observation,
                       u_max=u_max, init_noise=init_noise, q0=q0, v0=v0, random=random,
                       plant_scale=plant_scale, push=push)


TASKS = {"acrobot": {"swingup": swingup}, "acrobot-fa": {"upright": upright}}
CLASSES = {"acrobot": {"swingup": SwingUp}, "acrobot-fa": {"upright": Upright}}
"""The UprightTask class of each task, as TASKS names them."""
