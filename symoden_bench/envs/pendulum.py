"""Pendulum swing-up (system ``pendulum``, learning task ``pendulum-embed``, dt = 0.05 s).

q: angle from hanging down, rad (upright at q = pi). u: pivot torque, N m. Observation
(cos q, sin q, qdot). Start: hanging, q = 0, perturbed.

Actuator limit: |u| <= 10 N m by default, twice the largest gravity torque m g l_c = 5 N m (enough
to lift the rod without pumping; the paper's energy-shaping swing-up peaks at 5.2 N m);
``u_max=2`` is the training data's range, under which a controller must pump. Time limit 10 s
(200 steps, the paper's swing-up scenario).
"""

from __future__ import annotations

import numpy as np
from dm_control.rl import control

from symoden_bench.envs._base import INIT_NOISE, UprightTask, environment, wrap


class SwingUp(UprightTask):
    """Swing the rod from hanging to upright (q = pi) and hold it there."""

    system = "pendulum"
    benchmark_task = "pendulum-embed"
    q_start = (0.0,)
    u_max_default = (10.0,)
    time_limit_default = 10.0

    def tilts(self, q):
        return wrap(np.array([q[0] - np.pi]))


def swingup(*, u_max=None, time_limit=None, init_noise=INIT_NOISE, q0=None, v0=None,
            random=None, flat_observation=False, plant_scale=1.0,
            push=0.0) -> control.Environment:
    """Pendulum swing-up. u_max: N m (default 10; 2 for the training range); time_limit: s
    (default 10); init_noise: half-width of the start's perturbation (rad, rad/s); q0, v0: (1,)
    start before it; random: seed or np.random.RandomState; plant_scale, push: `UprightTask`'s
    (a shifted plant, an impulse at the midpoint)."""
    return environment(SwingUp, time_limit=time_limit, flat_observation=flat_observation,
                       u_max=u_max, init_noise=init_noise, q0=q0, v0=v0, random=random,
                       plant_scale=plant_scale, push=push)


TASKS = {"swingup": swingup}
CLASSES = {"swingup": SwingUp}
"""The UprightTask class of each task, as TASKS names them."""
