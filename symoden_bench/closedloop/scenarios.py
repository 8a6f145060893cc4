"""The control scenarios, one registry in the style of dm_control's tagged suite: each scenario is
named where it is defined, with its tags, and every map between scenarios, environments and
learning tasks is derived from it.

A scenario is an environment of `symoden_bench.envs` (domain, task) with its options (u_max,
time_limit, q0, v0: the start before the environment's perturbation), the controllers that apply
(the first is its default), the families it scores and, for energy shaping, the law's gains in
the true system's units (`symoden_bench.closedloop.shaping`).

Tags: ``paper`` (the paper's own control demonstrations, energy shaping of a fully-actuated
system), ``fully-actuated``, ``swingup`` (an underactuated swing-up under an actuator limit),
``robustness`` (a swing-up under model error: ``plant-shift``, every mass and length of the true
plant scaled by 0.8 or 1.2 (``SWINGUP-plant80``, ``-plant120``: no dot, which separates an id's
fields), or ``push``, an impulse at the episode's midpoint; the models and
controllers stay the nominal scenario's).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Scenario:
    """One control scenario: ``domain`` and ``env_task`` of `symoden_bench.envs` with
    ``options`` (envs.load's), the ``controllers`` that apply (the first is the default), its
    ``tags``, the families scored (None: every family), the energy-shaping ``law`` and what it
    is (``about``); a robustness scenario names the ``nominal`` one whose plant or episode it
    changes."""

    name: str
    domain: str
    env_task: str
    options: dict
    controllers: tuple
    tags: tuple
    families: tuple | None = None
    law: dict = field(default_factory=dict)
    about: str = ""
    nominal: str | None = None

    @property
    def model_task(self) -> str:
        """The learning task whose models drive it (the environment observes its coordinates)."""
        return _model_task(self.domain, self.env_task)

    @property
    def controller(self) -> str:
        """The default controller."""
        return self.controllers[0]


@functools.lru_cache(maxsize=None)
def _model_task(domain: str, env_task: str) -> str:
    from symoden_bench import envs
    return envs.load(domain, env_task).task.benchmark_task


SCENARIOS: dict[str, Scenario] = {}
"""Every scenario by name, in the order defined."""


def _define(s: Scenario) -> Scenario:
    SCENARIOS[s.name] = s
    return s


SWINGUP = ("swingup-lqr", "mppi-lqr")

# Energy shaping's gains, K_d on p (1/s), measured on the true model under the success rule of
# `symoden_bench.envs.success` with the environment's start perturbation (docs/control.md):
# - pendulum: K_d = 9 on p, the paper's K_d = 3 on dq/dt (M = 1/3 kg m^2);
#   (4.6 s median time to target, 20/20 held; 3 on p: 3.85 s, 20/20);
# - cartpole-fa: K_d = 3 on p with K_p = 1 J/m^2 on the cart (2.1 s, 20/20; 2: 3.4 s, 20/20;
#   1: 0/20 in the 8 s);
# - acrobot-fa: K_d = 2 on p (6.6 s, 20/20, peaks 6.2 and 24.7 N m within 10 and 40; 1: 10.8 s
#   and the limit reached at 3% of the steps; 3: 6.75 s).
_define(Scenario(
    "pendulum-swingup", "pendulum", "swingup", {"q0": (0.0016,), "time_limit": 10.0},
    ("energy-shaping",), ("paper", "fully-actuated"), None, {"K_d": 9.0, "a": -1.0},
    "the paper's fully-actuated pendulum swing-up by energy shaping, |u| <= 10 N m, 10 s"))
_define(Scenario(
    "cartpole-fa-upright", "cartpole-fa", "upright",
    {"q0": (1.0, 2.0), "v0": (0.0, 0.0), "time_limit": 8.0}, ("energy-shaping",),
    ("paper", "fully-actuated"), None,
    {"K_d": 3.0, "a": -1.0, "K_p": np.diag([1.0, 0.0]), "q_target": np.zeros(2)},
    "the paper's fully-actuated cartpole from (x, phi) = (1 m, 2 rad), 8 s"))
_define(Scenario(
    "acrobot-fa-upright", "acrobot-fa", "upright",
    {"q0": (0.05, 0.0), "v0": (0.0, 0.0), "time_limit": 20.0}, ("energy-shaping",),
    ("paper", "fully-actuated"), None, {"K_d": 2.0, "a": -1.0},
    "the paper's fully-actuated acrobot from hanging, 20 s"))
_define(Scenario(
    "pendulum-swingup-u2", "pendulum", "swingup", {"u_max": 2.0}, SWINGUP, ("swingup",),
    about="from hanging, |u| <= 2 N m (the training range, below the 5 N m gravity torque: the "
          "controller must pump), 10 s"))
_define(Scenario(
    "cartpole-swingup", "cartpole", "swingup", {"u_max": 10.0}, SWINGUP, ("swingup",),
    about="from hanging, |force| <= 10 N, swing up and balance within |x| <= 2.4 m, 10 s"))
_define(Scenario(
    "acrobot-swingup", "acrobot", "swingup", {"u_max": 10.0}, SWINGUP, ("swingup",),
    about="from hanging, elbow torque |u| <= 10 N m, 20 s"))


# Control under model error, from each swing-up (docs/control.md, "Robustness"). The pushes are
# the largest of those tried (0.25, 0.5, 1 N s; the cartpole's 0.1, 0.25, 0.5) after which the
# true model's swing-up + LQR still held 10/10 on the nominal plant: pendulum 1 N s (at the pole's
# centre of mass: 1.5 rad/s), cartpole 0.25 N s, acrobot 0.25 N s.
PUSH = {"pendulum-swingup-u2": 1.0, "cartpole-swingup": 0.25, "acrobot-swingup": 0.25}


def _robustness(base: str) -> None:
    """The plant-shift and push scenarios of the swing-up ``base``."""
    s = SCENARIOS[base]
    for k in (0.8, 1.2):
        _define(Scenario(
            f"{base}-plant{round(100 * k)}", s.domain, s.env_task, {**s.options, "plant_scale": k},
            s.controllers, ("robustness", "plant-shift"), s.families, s.law,
            f"{s.about}; the true plant's every mass and length scaled by {k}", base))
    _define(Scenario(
        f"{base}-push", s.domain, s.env_task, {**s.options, "push": PUSH[base]}, s.controllers,
        ("robustness", "push"), s.families, s.law,
        f"{s.about}; a horizontal impulse of {PUSH[base]} N s on the last body at the episode's "
        f"midpoint", base))


for _base in [n for n, sc in SCENARIOS.items() if "swingup" in sc.tags]:
    _robustness(_base)


def tagged(*tags: str) -> tuple[str, ...]:
    """The names of the scenarios carrying every tag in ``tags`` (all with none)."""
    return tuple(n for n, s in SCENARIOS.items() if set(tags) <= set(s.tags))


def tags() -> tuple[str, ...]:
    """Every tag, sorted."""
    return tuple(sorted({t for s in SCENARIOS.values() for t in s.tags}))


def expand(names=None) -> list[str]:
    """Scenario names, a tag standing for its scenarios, once each in the order given (default:
    every scenario); an unknown name is kept, for the caller to refuse."""
    return list(dict.fromkeys(
        n for name in (names or SCENARIOS)
        for n in ([name] if name in SCENARIOS or not tagged(name) else tagged(name))))


def get(name: str) -> Scenario:
    """The scenario ``name``; KeyError (one line, naming the known ones) otherwise."""
    if name not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


def of_task(task: str) -> str | None:
    """The paper scenario that a model of learning task ``task`` drives (pendulum-embed ->
    pendulum-swingup, ...), or None."""
    return next((n for n in tagged("paper") if SCENARIOS[n].model_task == task), None)
