"""The benchmark's systems as dm_control environments (`dm_control.rl.control.Environment` over
the project's own MJCF, with a `dm_control.suite.base.Task`), and as gymnasium ids.

    >>> from symoden_bench import envs
    >>> env = envs.load("cartpole", "swingup", task_kwargs={"random": 0})   # as dm_control's suite
    >>> env = envs.load("cartpole", "swingup", random=0)                    # the same
    >>> ts = env.reset(); ts = env.step([1.0]); env.task.held
    False
    >>> envs.BENCHMARKING[0]
    ('pendulum', 'swingup')
    >>> import gymnasium; genv = gymnasium.make("symoden_bench/cartpole-swingup-v0", u_max=5.0)
    >>> x, info = genv.reset(seed=0)          # x: a Box (obs_dim,) float64, task.observe(q, v)

Domains are the systems' names; tasks are ``swingup`` (pendulum, cartpole, acrobot: from hanging)
and ``upright`` (cartpole-fa, acrobot-fa). Every environment steps at its learning task's dt
(n_sub_steps MJCF timesteps of dt / 4), has a time limit, finite actuator limits and rewards in
[0, 1]; the domain modules' docstrings give each one's limits and why. Importing this package
registers the gymnasium ids ``symoden_bench/<domain>-<task>-v0`` (through shimmy's
``DmControlCompatibilityV0``) where gymnasium and shimmy are installed: each with its episode's
length as ``max_episode_steps`` (gymnasium's TimeLimit ends it, at the step where the dm_control
episode ends too) and a ``reward_threshold``; a Box observation with finite bounds; and
``info["is_success"]``, the success rule's verdict (`envs.success`).
"""

from __future__ import annotations

import importlib.util
import inspect
from collections.abc import Mapping

import numpy as np
from dm_control.rl import control

from symoden_bench import tasks as _tasks
from symoden_bench.envs import acrobot, cartpole, pendulum, success
from symoden_bench.envs._base import Physics, UprightTask

_DOMAINS = {"pendulum": pendulum.TASKS, **cartpole.TASKS, **acrobot.TASKS}
_CLASSES = {"pendulum": pendulum.CLASSES, **cartpole.CLASSES, **acrobot.CLASSES}

ALL_TASKS: tuple[tuple[str, str], ...] = tuple(
    (domain, task) for domain, by_task in _DOMAINS.items() for task in by_task)
"""Every (domain, task) pair `load` accepts: `BENCHMARKING` and `EXTRA` together."""

BENCHMARKING: tuple[tuple[str, str], ...] = tuple(p for p in ALL_TASKS if p[1] == "swingup")
"""The tasks a benchmark reports (as dm_control's suite.BENCHMARKING): the underactuated
swing-ups of the pendulum, the cartpole and the acrobot, from hanging."""

EXTRA: tuple[tuple[str, str], ...] = tuple(p for p in ALL_TASKS if p not in BENCHMARKING)
"""The other tasks (as dm_control's suite.EXTRA): the fully-actuated cartpole's and acrobot's
``upright``, the paper's energy-shaping scenarios."""

ENVIRONMENT_OPTIONS = ("time_limit", "flat_observation")
"""The options of the Environment (`load`'s environment_kwargs): time_limit in s,
flat_observation (dm_control's: one ``observations`` array); every other option is the Task's
(task_kwargs)."""

OBS_TYPES = ("box", "dict")
"""The gymnasium observations: ``box``, x (obs_dim,) float64 with finite bounds (the ids'
default), or ``dict``, the dm_env observation (``position``, ``velocity``) as shimmy gives it."""

GYM_NAMESPACE = "symoden_bench"


def options(domain: str, task: str) -> tuple[str, ...]:
    """The keyword options `load` accepts for ``domain``'s ``task``: the Task's and the
    Environment's (`ENVIRONMENT_OPTIONS`) in one tuple."""
    return tuple(inspect.signature(_factory(domain, task)).parameters)


def task_options(domain: str, task: str) -> tuple[str, ...]:
    """The options of ``domain``'s ``task`` that go to its Task (`load`'s task_kwargs)."""
    return tuple(k for k in options(domain, task) if k not in ENVIRONMENT_OPTIONS)


def _factory(domain: str, task: str):
    if domain not in _DOMAINS:
        raise ValueError(f"unknown domain {domain!r}; known domains: {', '.join(_DOMAINS)}")
    if task not in _DOMAINS[domain]:
        raise ValueError(f"unknown task {task!r} of domain {domain!r}; known tasks: "
                         f"{', '.join(_DOMAINS[domain])} (all: "
                         f"{', '.join(f'{d}-{t}' for d, t in ALL_TASKS)})")
    return _DOMAINS[domain][task]


def load(domain: str, task: str, task_kwargs: Mapping | None = None,
         environment_kwargs: Mapping | None = None, visualize_reward: bool = False,
         **kwargs) -> control.Environment:
    """The environment of ``domain``'s ``task``, as dm_control's ``suite.load``: task_kwargs go
    to the Task (see `task_options`: u_max, init_noise, q0, v0, random, and cart_limit for the
    cartpoles; each domain module documents them), environment_kwargs to the Environment
    (`ENVIRONMENT_OPTIONS`: time_limit, flat_observation); visualize_reward colours the moving
    parts by the reward. A plain keyword (``random=0, time_limit=4.0``) goes where its name
    belongs. Unknown names or options, or an option given twice, raise ValueError."""
    factory = _factory(domain, task)
    known = options(domain, task)
    merged: dict = {}
    for where, given, allowed in (
            ("task", task_kwargs, task_options(domain, task)),
            ("environment", environment_kwargs, tuple(k for k in known
                                                      if k in ENVIRONMENT_OPTIONS))):
        if given is None:
            continue
        if not isinstance(given, Mapping):
            raise ValueError(f"{where}_kwargs must be a dict or None, got {given!r}")
        unknown = sorted(map(repr, set(given) - set(allowed)))
        if unknown:
            other = "environment" if where == "task" else "task"
            misplaced = sorted(map(repr, set(given) & (set(known) - set(allowed))))
            hint = f" ({', '.join(misplaced)}: {other} option)" if misplaced else ""
            raise ValueError(f"unknown {where} option(s) {', '.join(unknown)} for {domain} "
                             f"{task}{hint}; known {where} options: {', '.join(allowed)}")
        merged.update(given)
    unknown = sorted(set(kwargs) - set(known))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(map(repr, unknown))} for {domain} "
                         f"{task}; known options: {', '.join(known)}")
    twice = sorted(set(kwargs) & set(merged))
    if twice:
        raise ValueError(f"option(s) {', '.join(map(repr, twice))} given twice: as a keyword "
                         f"and in task_kwargs or environment_kwargs")
    if not isinstance(visualize_reward, bool):
        raise ValueError(f"visualize_reward must be True or False, got {visualize_reward!r}")
    env = factory(**merged, **kwargs)
    env.task.visualize_reward = visualize_reward
    return env


def episode_steps(domain: str, task: str) -> int:
    """Control steps of an episode of ``domain``'s ``task`` at its default time limit: the
    gymnasium id's ``max_episode_steps``."""
    _factory(domain, task)
    cls = _CLASSES[domain][task]
    return round(cls.time_limit_default / _tasks.get(cls.benchmark_task).dt)


def reward_threshold(domain: str, task: str) -> float:
    """The gymnasium id's ``reward_threshold``: half the episode's steps, what an episode earns
    that is upright at rest (reward 1) over its second half.

    The true-model controllers (`symoden_bench.controllers`: swing-up + LQR for the swing-ups,
    the paper's energy shaping for the fully-actuated uprights) clear it on every one of 20
    seeded episodes at the default options, and zero or uniformly random actions on none
    (measured: worst true-model return / threshold / best other return, of 200, 500, 400, 400,
    400 steps: pendulum 188.3 / 100 / 55.1, cartpole 351.3 / 250 / 39.0, cartpole-fa
    363.1 / 200 / 105.0, acrobot 225.1 / 200 / 29.3, acrobot-fa 297.2 / 200 / 49.1)."""
    return episode_steps(domain, task) / 2


def gym_id(domain: str, task: str) -> str:
    """The gymnasium id of ``domain``'s ``task``: ``symoden_bench/<domain>-<task>-v0``."""
    _factory(domain, task)
    return f"{GYM_NAMESPACE}/{domain}-{task}-v0"


def make_gym(domain: str, task: str, render_mode: str | None = None,
             render_kwargs: dict | None = None, obs_type: str = "box", **kwargs):
    """The gymnasium environment (shimmy's ``DmControlCompatibilityV0``) of `load`'s (``kwargs``
    as `load` takes them, task_kwargs and environment_kwargs too). Observations as ``obs_type``
    says (`OBS_TYPES`); ``info`` has ``is_success`` and ``reached`` (`UprightTask.held`,
    `UprightTask.reached`) after reset and every step; ``metadata["render_fps"]`` is 1 / dt, one
    frame per control step."""
    env = _gym_class()(load(domain, task, **kwargs), render_mode=render_mode,
                       render_kwargs=render_kwargs, obs_type=obs_type)
    # shimmy 2.0.1 writes control_timestep * 1000 (ms, not frames per s) into its class's metadata
    env.metadata = {**env.metadata, "render_fps": 1.0 / env.dt}
    return env


_GYM_CLASS = None


def _gym_class():
    """shimmy's DmControlCompatibilityV0 with a Box observation (or its Dict), the success rule in
    ``info``, and a step after the episode ended raising gymnasium's ResetNeeded: passed through,
    dm_control would reset itself, drop the action and return a fresh start with reward 0 and no
    end flag."""
    global _GYM_CLASS
    if _GYM_CLASS is None:
        from gymnasium import spaces
        from gymnasium.error import ResetNeeded
        from gymnasium.utils import EzPickle
        from shimmy.dm_control_compatibility import DmControlCompatibilityV0

        class Env(DmControlCompatibilityV0):
            _ended = False

            def __init__(self, env, render_mode=None, render_kwargs=None, obs_type="box"):
                if obs_type not in OBS_TYPES:
                    raise ValueError(f"obs_type must be one of {', '.join(OBS_TYPES)}, got "
                                     f"{obs_type!r}")
                super().__init__(env, render_mode=render_mode, render_kwargs=render_kwargs)
                EzPickle.__init__(self, env, render_mode, render_kwargs, obs_type)
                self.obs_type = obs_type
                if obs_type == "box":
                    low, high = env.task.observation_bounds()
                    self.observation_space = spaces.Box(low, high, dtype=np.float64)

            def _out(self, obs, info):
                if self.obs_type == "box":
                    obs = np.concatenate([np.asarray(v, dtype=np.float64).ravel()
                                          for v in obs.values()])
                task = self._env.task
                info.update(is_success=task.held, reached=task.reached)
                return obs, info

            def reset(self, *args, **kwargs):
                self._ended = False
                return self._out(*super().reset(*args, **kwargs))

            def step(self, action):
                if self._ended:
                    raise ResetNeeded("the episode has ended (terminated or truncated): call "
                                      "reset() before step()")
                obs, reward, terminated, truncated, info = super().step(action)
                self._ended = bool(terminated or truncated)
                obs, info = self._out(obs, info)
                return obs, reward, terminated, truncated, info

        Env.__name__ = Env.__qualname__ = "SymodenBenchEnv"
        _GYM_CLASS = Env
    return _GYM_CLASS


def register_gymnasium() -> tuple[str, ...]:
    """Register every (domain, task) as a gymnasium id, once (ids already registered are left as
    they are), with `episode_steps` as max_episode_steps and `reward_threshold`; the registered
    ids, or () where gymnasium or shimmy is not installed. A time_limit given to
    ``gymnasium.make`` other than the default needs its max_episode_steps too (time_limit / dt),
    or gymnasium's TimeLimit ends a longer episode at the default length."""
    if importlib.util.find_spec("gymnasium") is None or importlib.util.find_spec("shimmy") is None:
        return ()
    import gymnasium
    ids = []
    for domain, task in ALL_TASKS:
        env_id = gym_id(domain, task)
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:make_gym",
                               kwargs={"domain": domain, "task": task},
                               max_episode_steps=episode_steps(domain, task),
                               reward_threshold=reward_threshold(domain, task))
        ids.append(env_id)
    return tuple(ids)


GYM_IDS = register_gymnasium()
"""The gymnasium ids registered at import (empty without gymnasium and shimmy)."""

__all__ = ["ALL_TASKS", "BENCHMARKING", "ENVIRONMENT_OPTIONS", "EXTRA", "GYM_IDS", "OBS_TYPES",
           "Physics", "UprightTask", "episode_steps", "gym_id", "load", "make_gym", "options",
           "register_gymnasium", "reward_threshold", "task_options", "acrobot", "cartpole",
           "pendulum", "success"]
