"""The benchmark's systems as dm_control environments (`dm_control.rl.control.Environment` over
the project's own MJCF, with a `dm_control.suite.base.Task`), and as gymnasium ids.

    >>> from symoden_bench import envs
    >>> env = envs.load("cartpole", "swingup", random=0)      # dm_env API
    >>> ts = env.reset(); ts = env.step([1.0])
    >>> envs.ALL_TASKS[0]
    ('pendulum', 'swingup')
    >>> import gymnasium; genv = gymnasium.make("symoden_bench/cartpole-swingup-v0", u_max=5.0)
    >>> flat = gymnasium.wrappers.FlattenObservation(genv)   # x = task.observe(q, v), a Box

Domains are the systems' names; tasks are ``swingup`` (pendulum, cartpole, acrobot: from hanging)
and ``upright`` (cartpole-fa, acrobot-fa). Every environment steps at its learning task's dt
(n_sub_steps MJCF timesteps of dt / 4), has a time limit, finite actuator limits and rewards in
[0, 1]; the domain modules' docstrings give each one's limits and why. Importing this package
registers the gymnasium ids ``symoden_bench/<domain>-<task>-v0`` (through shimmy's
``DmControlCompatibilityV0``) where gymnasium and shimmy are installed.
"""

from __future__ import annotations

import importlib.util
import inspect

from dm_control.rl import control

from symoden_bench.envs import acrobot, cartpole, pendulum
from symoden_bench.envs._base import Physics, UprightTask

_DOMAINS = {"pendulum": pendulum.TASKS, **cartpole.TASKS, **acrobot.TASKS}

ALL_TASKS: tuple[tuple[str, str], ...] = tuple(
    (domain, task) for domain, by_task in _DOMAINS.items() for task in by_task)
"""Every (domain, task) pair `load` accepts."""

GYM_NAMESPACE = "symoden_bench"


def options(domain: str, task: str) -> tuple[str, ...]:
    """The keyword options `load` accepts for ``domain``'s ``task``."""
    return tuple(inspect.signature(_factory(domain, task)).parameters)


def _factory(domain: str, task: str):
    if domain not in _DOMAINS:
        raise ValueError(f"unknown domain {domain!r}; known domains: {', '.join(_DOMAINS)}")
    if task not in _DOMAINS[domain]:
        raise ValueError(f"unknown task {task!r} of domain {domain!r}; known tasks: "
                         f"{', '.join(_DOMAINS[domain])} (all: "
                         f"{', '.join(f'{d}-{t}' for d, t in ALL_TASKS)})")
    return _DOMAINS[domain][task]


def load(domain: str, task: str, **kwargs) -> control.Environment:
    """The environment of ``domain``'s ``task`` with its options (see `options`; each domain
    module documents its own: u_max, time_limit, init_noise, q0, v0, random, flat_observation,
    and cart_limit for the cartpoles). Unknown names or options raise ValueError."""
    factory = _factory(domain, task)
    known = options(domain, task)
    unknown = sorted(set(kwargs) - set(known))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(map(repr, unknown))} for {domain} "
                         f"{task}; known options: {', '.join(known)}")
    return factory(**kwargs)


def gym_id(domain: str, task: str) -> str:
    """The gymnasium id of ``domain``'s ``task``: ``symoden_bench/<domain>-<task>-v0``."""
    _factory(domain, task)
    return f"{GYM_NAMESPACE}/{domain}-{task}-v0"


def make_gym(domain: str, task: str, render_mode: str | None = None,
             render_kwargs: dict | None = None, **kwargs):
    """The gymnasium environment (shimmy's ``DmControlCompatibilityV0``) of `load`'s; its
    ``metadata["render_fps"]`` is 1 / dt, one frame per control step."""
    env = _gym_class()(load(domain, task, **kwargs), render_mode=render_mode,
                       render_kwargs=render_kwargs)
    # shimmy 2.0.1 writes control_timestep * 1000 (ms, not frames per s) into its class's metadata
    env.metadata = {**env.metadata, "render_fps": 1.0 / env.dt}
    return env


_GYM_CLASS = None


def _gym_class():
    """shimmy's DmControlCompatibilityV0, except that a step after the episode ended raises
    gymnasium's ResetNeeded: passed through, dm_control would reset itself, drop the action and
    return a fresh start with reward 0 and no end flag."""
    global _GYM_CLASS
    if _GYM_CLASS is None:
        from gymnasium.error import ResetNeeded
        from shimmy.dm_control_compatibility import DmControlCompatibilityV0

        class Env(DmControlCompatibilityV0):
            _ended = False

            def reset(self, *args, **kwargs):
                self._ended = False
                return super().reset(*args, **kwargs)

            def step(self, action):
                if self._ended:
                    raise ResetNeeded("the episode has ended (terminated or truncated): call "
                                      "reset() before step()")
                obs, reward, terminated, truncated, info = super().step(action)
                self._ended = bool(terminated or truncated)
                return obs, reward, terminated, truncated, info

        Env.__name__ = Env.__qualname__ = "SymodenBenchEnv"
        _GYM_CLASS = Env
    return _GYM_CLASS


def register_gymnasium() -> tuple[str, ...]:
    """Register every (domain, task) as a gymnasium id, once (ids already registered are left as
    they are); the registered ids, or () where gymnasium or shimmy is not installed."""
    if importlib.util.find_spec("gymnasium") is None or importlib.util.find_spec("shimmy") is None:
        return ()
    import gymnasium
    ids = []
    for domain, task in ALL_TASKS:
        env_id = gym_id(domain, task)
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:make_gym",
                               kwargs={"domain": domain, "task": task})
        ids.append(env_id)
    return tuple(ids)


GYM_IDS = register_gymnasium()
"""The gymnasium ids registered at import (empty without gymnasium and shimmy)."""

__all__ = ["ALL_TASKS", "GYM_IDS", "Physics", "UprightTask", "gym_id", "load", "make_gym",
           "options", "register_gymnasium", "acrobot", "cartpole", "pendulum"]
