"""Cartpole swing-up (``cartpole``, task 3) and the fully-actuated cartpole's upright task
(``cartpole-fa``, task 5); dt = 0.02 s.

q = (x, phi): cart position, m; pole angle from upright, rad (phi = 0 upright, > 0 leans toward
+x). u = (force on the cart, N[, hinge torque, N m]). Observation (x, cos phi, sin phi, xdot,
phidot).

The rail's range is a rule of the task, not of the MJCF: an episode whose cart goes past
|x| > cart_limit (2.4 m by default, as in gymnasium's CartPole) ends there as terminal
(discount 0). The reward's centring factor has the same margin. The observation bounds x by
+-2 cart_limit (gymnasium's CartPole bounds its x by twice its x_threshold): the step that leaves
the rail ends beyond cart_limit, within 2 cart_limit unless the cart moved more than cart_limit in
one dt (|xdot| > 120 m/s at the defaults).

Actuator limits: |force| <= 10 N by default (gymnasium's force_mag); the hinge torque of
``cartpole-fa`` |u_1| <= 10 N m (four times the largest gravity torque m_p g l = 2.45 N m, above the
paper's upright scenario's 4.5 N m peak). Time limits: swing-up 10 s (500 steps); upright 8 s
(400 steps, the paper's scenario).
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np
from dm_control.rl import control

from symoden_bench.envs._base import INIT_NOISE, UprightTask, environment, wrap

CART_LIMIT = 2.4
"""m: the default |x| beyond which an episode ends (gymnasium's x_threshold)."""


class _Cart(UprightTask):
    def __init__(self, *, cart_limit: float = CART_LIMIT, **options):
        if isinstance(cart_limit, bool) or not isinstance(cart_limit, Real) or not (
                math.isfinite(cart_limit) and cart_limit > 0):
            raise ValueError(f"cart_limit must be a finite number > 0, got {cart_limit!r}")
        super().__init__(**options)
        self.cart_limit = self.offset_margin = float(cart_limit)
        self.position_bound = 2.0 * self.cart_limit

    def tilts(self, q):
        return wrap(np.array([q[1]]))

    def offsets(self, q):
        return np.array([q[0]])

    def out_of_range(self, q) -> bool:
        return bool(abs(q[0]) > self.cart_limit)


class SwingUp(_Cart):
    """Swing the pole up from hanging (phi = pi) and balance it, within the rail's range."""

    system = "cartpole"
    benchmark_task = "cartpole"
    q_start = (0.0, math.pi)
    u_max_default = (10.0,)
    time_limit_default = 10.0


class Upright(_Cart):
    """Fully actuated: from the paper's start (x, phi) = (1 m, 2 rad), bring the cart to x = 0
    with the pole upright, and hold."""

    system = "cartpole-fa"
    benchmark_task = "cartpole-fa"
    q_start = (1.0, 2.0)
    u_max_default = (10.0, 10.0)
    time_limit_default = 8.0


def swingup(*, u_max=None, time_limit=None, cart_limit=CART_LIMIT, init_noise=INIT_NOISE, q0=None,
            v0=None, random=None, flat_observation=False, plant_scale=1.0,
            push=0.0) -> control.Environment:
    """Cartpole swing-up. u_max: N (default 10); time_limit: s (default 10); cart_limit: m
    (default 2.4); init_noise: the start's perturbation half-width (m, rad, per s); q0, v0: (2,)
    start; random: seed or np.random.RandomState; plant_scale, push: `UprightTask`'s (a shifted
    plant, an impulse at the midpoint)."""
    return environment(SwingUp, time_limit=time_limit, flat_observation=flat_observation,
                       cart_limit=cart_limit, u_max=u_max, init_noise=init_noise, q0=q0, v0=v0,
                       random=random, plant_scale=plant_scale, push=push)


def upright(*, u_max=None, time_limit=None, cart_limit=CART_LIMIT, init_noise=INIT_NOISE, q0=None,
            v0=None, random=None, flat_observation=False, plant_scale=1.0,
            push=0.0) -> control.Environment:
    """Fully-actuated cartpole to upright at x = 0. u_max: (N, N m) (default (10, 10)); time_limit:
    s (default 8); the other options as `swingup`'s."""
    return environment(Upright, time_limit=time_limit, flat_observation=flat_observation,
                       cart_limit=cart_limit, u_max=u_max, init_noise=init_noise, q0=q0, v0=v0,
                       random=random, plant_scale=plant_scale, push=push)


TASKS = {"cartpole": {"swingup": swingup}, "cartpole-fa": {"upright": upright}}
CLASSES = {"cartpole": {"swingup": SwingUp}, "cartpole-fa": {"upright": Upright}}
"""The UprightTask class of each task, as TASKS names them."""
