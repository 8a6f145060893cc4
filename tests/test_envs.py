"""symoden_bench.envs: the dm_control environments (dm_env's contract, the physics they step, the
rewards and rules of their tasks, their options as dm_control's suite.load takes them, the
success rule's verdicts, steps unchanged since they were recorded) and their gymnasium ids
(gymnasium's own check_env with no warning on the observation, TimeLimit, reward_threshold,
info["is_success"])."""

from __future__ import annotations

import inspect
import math
import subprocess
import sys
import unittest
import warnings
from pathlib import Path

import dm_env
import numpy as np
import pytest
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs, test_utils

from symoden_bench import envs, systems
from symoden_bench.envs import success

UPRIGHT = {"pendulum": (math.pi,), "cartpole": (0.0, 0.0), "cartpole-fa": (0.0, 0.0),
           "acrobot": (math.pi, 0.0), "acrobot-fa": (math.pi, 0.0)}
HANGING = {"pendulum": (0.0,), "cartpole": (0.0, math.pi), "cartpole-fa": (0.0, math.pi),
           "acrobot": (0.0, 0.0), "acrobot-fa": (0.0, 0.0)}
SWINGUPS = [(d, t) for d, t in envs.ALL_TASKS if t == "swingup"]
CARTS = [(d, t) for d, t in envs.ALL_TASKS if d.startswith("cartpole")]
ENERGY_RTOL = 1e-6
"""Unforced, an episode's energy stays within this share of its start's (RK4 at dt / 4: measured
at most 1.4e-7 of it)."""


def _ids(pairs):
    return [f"{d}-{t}" for d, t in pairs]


def _run(env, action=None):
    """Every TimeStep of one episode from reset, under zero (or the given) action."""
    nu = env.action_spec().shape[0]
    steps = [env.reset()]
    while not steps[-1].last():
        steps.append(env.step(np.zeros(nu) if action is None else action))
    return steps


def _x(obs):
    return np.concatenate([obs["position"], obs["velocity"]])


def test_all_tasks_cover_every_system():
    assert envs.ALL_TASKS == (("pendulum", "swingup"), ("cartpole", "swingup"),
                              ("cartpole-fa", "upright"), ("acrobot", "swingup"),
                              ("acrobot-fa", "upright"))
    assert {d for d, _ in envs.ALL_TASKS} == set(systems.names())
    # as dm_control's suite: the benchmark's tasks, the others, together every task
    assert envs.BENCHMARKING == (("pendulum", "swingup"), ("cartpole", "swingup"),
                                 ("acrobot", "swingup"))
    assert envs.EXTRA == (("cartpole-fa", "upright"), ("acrobot-fa", "upright"))
    assert sorted(envs.BENCHMARKING + envs.EXTRA) == sorted(envs.ALL_TASKS)


# --- dm_env's contract ---------------------------------------------------------------------------
def _contract_case(domain, task):
    class Case(test_utils.EnvironmentTestMixin, unittest.TestCase):
        def make_object_under_test(self):
            return envs.load(domain, task, random=0, time_limit=5 * _dt(domain, task))

        def make_action_sequence(self):          # 3 episodes of 5 steps: LAST, then FIRST again
            rng = np.random.default_rng(0)
            spec = self.environment.action_spec()
            for _ in range(16):
                yield rng.uniform(spec.minimum, spec.maximum)
    Case.__name__ = Case.__qualname__ = f"TestContract_{domain.replace('-', '_')}_{task}"
    return Case


def _dt(domain, task):
    return envs.load(domain, task).task.learning_task.dt


for _d, _t in envs.ALL_TASKS:
    _case = _contract_case(_d, _t)
    globals()[_case.__name__] = _case
del _d, _t, _case


@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_specs_and_environment(domain, task):
    env = envs.load(domain, task, random=0)
    sys_, learning = systems.load(domain), env.task.learning_task
    assert isinstance(env, control.Environment) and isinstance(env.task, base.Task)
    assert learning.system == domain
    obs_spec = env.observation_spec()
    assert list(obs_spec) == ["position", "velocity"]
    assert all(type(s) is specs.Array and s.dtype == np.float64 for s in obs_spec.values())
    assert obs_spec["position"].shape == (learning.obs_dim - sys_.nq,)
    assert obs_spec["velocity"].shape == (sys_.nq,)
    act = env.action_spec()
    assert type(act) is specs.BoundedArray and act.shape == (sys_.nu,) and act.dtype == np.float64
    assert np.all(np.isfinite(act.minimum)) and np.all(act.maximum > 0)
    np.testing.assert_array_equal(act.maximum, env.task.u_max)
    np.testing.assert_array_equal(act.minimum, -env.task.u_max)
    # the project's MJCF, unchanged: the same file and model as the system's
    assert env.task.xml_path == systems.mjcf_dir() / f"{domain}.xml"
    assert env.physics.timestep() == sys_.timestep
    np.testing.assert_array_equal(env.physics.model.body_mass, sys_.model.body_mass)
    np.testing.assert_array_equal(env.physics.model.body_inertia, sys_.model.body_inertia)
    assert not env.physics.model.actuator_ctrllimited.any()
    # control at the learning task's dt, four MJCF steps of dt / 4
    assert math.isclose(env.control_timestep(), learning.dt, rel_tol=1e-12)
    assert round(learning.dt / env.physics.timestep()) == 4


@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_step_types_discount_reward_and_time_limit(domain, task):
    env = envs.load(domain, task, random=1)
    n = env.task.n_steps
    assert n == round(env.task.time_limit / env.task.learning_task.dt) and n >= 100
    rng = np.random.default_rng(1)
    spec = env.action_spec()
    step = env.reset()
    assert step.step_type is dm_env.StepType.FIRST and step.reward is None and step.discount is None
    types, rewards = [], []
    while not step.last():
        u = rng.uniform(spec.minimum, spec.maximum)
        if domain.startswith("cartpole"):     # keep the cart on the rail: a PD law on x
            x, xdot = env.physics.data.qpos[0], env.physics.data.qvel[0]
            u[0] = 0.2 * u[0] - 20.0 * x - 10.0 * xdot
        step = env.step(u)
        types.append(step.step_type)
        rewards.append(step.reward)
        assert step.discount == 1.0        # the episode is not ended by a rule of the task here
        assert all(np.all(np.isfinite(o)) for o in step.observation.values())
    assert types == [dm_env.StepType.MID] * (n - 1) + [dm_env.StepType.LAST]
    assert all(isinstance(r, float) and 0.0 <= r <= 1.0 for r in rewards)
    assert env.step(np.zeros(spec.shape)).step_type is dm_env.StepType.FIRST
    for k in (1, 3, 6, 7, 14, 20):        # k dt / dt rounds above k for k = 3, 6 (0.05 s), 7, 14 (0.02 s)
        short = envs.load(domain, task, time_limit=k * env.task.learning_task.dt)
        assert len(_run(short)) == k + 1 and short.task.n_steps == k


# --- the physics it steps ------------------------------------------------------------------------
@pytest.mark.parametrize("domain,task", SWINGUPS, ids=_ids(SWINGUPS))
@pytest.mark.parametrize("start", ["default", "wide"])
def test_unforced_swingup_conserves_energy_and_observes_the_task(domain, task, start):
    sys_ = systems.load(domain)
    q0 = None if start == "default" else np.add(HANGING[domain], [0.0] * (sys_.nq - 1) + [2.0])
    env = envs.load(domain, task, random=3, q0=q0)
    learning = env.task.learning_task
    energies, step = [], env.reset()
    while True:
        q, v = env.physics.state_qv()
        np.testing.assert_array_equal(_x(step.observation), learning.observe(q, v))
        energies.append(sys_.energy(q, v))
        if step.last():
            break
        step = env.step(np.zeros(sys_.nu))
    energies = np.array(energies)
    assert len(energies) == env.task.n_steps + 1
    assert energies[0] > 0 and np.ptp(energies) > 0
    assert np.abs(energies - energies[0]).max() <= ENERGY_RTOL * energies[0]
    if start == "default":               # hanging: V(start) is the minimum, near 0
        assert sys_.potential(np.asarray(env.task.q0)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_step_equals_system_simulate(domain, task):
    env = envs.load(domain, task, random=4)
    sys_, dt = systems.load(domain), env.task.learning_task.dt
    rng = np.random.default_rng(4)
    env.reset()
    for k in range(30):
        q, v = env.physics.state_qv()
        u = rng.uniform(-1.0, 1.0, sys_.nu) * env.task.u_max
        asked = u * (3.0 if k % 5 == 4 else 1.0)        # beyond the limit: clipped to it
        env.step(asked)
        q1, v1 = env.physics.state_qv()
        qs, vs = sys_.simulate(q[None], v[None], np.clip(asked, -env.task.u_max,
                                                         env.task.u_max)[None], 1, dt)
        np.testing.assert_allclose(q1, qs[0, 1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(v1, vs[0, 1], rtol=0, atol=1e-12)
        assert env.physics.time() == pytest.approx((k + 1) * dt, rel=1e-12)


@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_seeded_starts_near_the_start(domain, task):
    def start(random, **kw):
        env = envs.load(domain, task, random=random, **kw)
        env.reset()
        return np.concatenate(env.physics.state_qv()), env

    a, env = start(7)
    b, _ = start(np.random.RandomState(7))
    c, _ = start(8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    nq = len(env.task.q0)
    assert np.all(np.abs(a[:nq] - env.task.q0) <= env.task.init_noise)
    assert np.all(np.abs(a[nq:]) <= env.task.init_noise)
    if task == "swingup":
        np.testing.assert_array_equal(env.task.q0, HANGING[domain])
    exact, _ = start(9, q0=UPRIGHT[domain], v0=np.ones(nq), init_noise=0.0)
    np.testing.assert_array_equal(exact, [*UPRIGHT[domain], *np.ones(nq)])


# --- the task's rewards and rules ----------------------------------------------------------------
@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_reward_is_one_upright_at_rest_and_small_hanging(domain, task):
    nu = systems.load(domain).nu
    up = envs.load(domain, task, q0=UPRIGHT[domain], init_noise=0.0)
    up.reset()
    assert up.task.get_reward(up.physics) == 1.0
    assert up.step(np.zeros(nu)).reward > 1 - 1e-9          # the unstable rest, one dt later
    assert up.step(up.task.u_max).reward < 1.0               # control costs
    down = envs.load(domain, task, q0=HANGING[domain], init_noise=0.0)
    down.reset()
    assert down.task.get_reward(down.physics) < 0.1
    for seed in range(5):
        steps = _run(envs.load(domain, task, q0=HANGING[domain], random=seed,
                               time_limit=5 * up.task.learning_task.dt))
        assert all(s.reward < 0.1 for s in steps[1:])
    moving = envs.load(domain, task, q0=UPRIGHT[domain], v0=np.full(len(UPRIGHT[domain]), 3.0),
                       init_noise=0.0)
    moving.reset()
    assert moving.task.get_reward(moving.physics) < 0.75
    if domain.startswith("acrobot"):     # link 1 up, link 2 hanging: not upright
        half = envs.load(domain, task, q0=(math.pi, math.pi), init_noise=0.0)
        half.reset()
        assert half.task.get_reward(half.physics) < 0.1
    if domain.startswith("cartpole"):    # upright but off centre: less
        off = envs.load(domain, task, q0=(2.0, 0.0), init_noise=0.0)
        off.reset()
        assert off.task.get_reward(off.physics) < 0.9


@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_reward_in_unit_interval_everywhere(domain, task):
    env = envs.load(domain, task)
    nq, u_max = len(env.task.q0), env.task.u_max
    rng = np.random.default_rng(11)
    n = 3000
    q = rng.uniform(-3.0, 3.0, (n, nq)) * np.where(rng.random((n, 1)) < 0.5, 1.0, 4.0)
    v = rng.normal(0.0, 3.0, (n, nq)) * (rng.random((n, 1)) < 0.7)
    q[: n // 3] = UPRIGHT[domain] + rng.normal(0.0, 0.02, (n // 3, nq)) * (rng.random((n // 3, 1)) < 0.5)
    u = rng.uniform(-1.0, 1.0, (n, len(u_max))) * u_max * (rng.random((n, 1)) < 0.7)
    u[::7] = np.sign(rng.normal(size=(len(u[::7]), len(u_max)))) * u_max     # at the limits
    r = np.array([env.task.reward(*row) for row in zip(q, v, u)])
    assert np.all((r >= 0.0) & (r <= 1.0))
    assert r.max() == 1.0 and r.min() < 1e-3      # both ends are reached


@pytest.mark.parametrize("domain,task", CARTS, ids=_ids(CARTS))
@pytest.mark.parametrize("cart_limit", [None, 1.0])
def test_cart_range_ends_the_episode(domain, task, cart_limit):
    kw = {} if cart_limit is None else {"cart_limit": cart_limit}
    env = envs.load(domain, task, q0=(0.0, math.pi), v0=(4.0, 0.0), init_noise=0.0, **kw)
    limit = 2.4 if cart_limit is None else cart_limit
    steps, xs = [env.reset()], [0.0]
    while not steps[-1].last():
        steps.append(env.step(np.zeros(env.action_spec().shape)))
        xs.append(env.physics.state_qv()[0][0])
    assert steps[-1].discount == 0.0 and len(steps) - 1 < env.task.n_steps
    assert abs(xs[-1]) > limit and all(abs(x) <= limit for x in xs[:-1])
    # inside the range, nothing ends early
    assert _run(envs.load(domain, task, q0=(0.0, math.pi), init_noise=0.0))[-1].discount == 1.0


def test_steps_are_the_recorded_ones():
    """Every recorded episode (tests/env_steps.py: seeded, both APIs, to a truncation and a
    termination) steps as recorded: x and rewards within 1e-12 (measured: bitwise equal), the
    discounts and end flags exactly; so a change of the API changed no physics or reward."""
    from tests import env_steps

    recorded = env_steps.unpack(np.load(env_steps.PATH))
    assert len(recorded) == sum(len(env_steps.episodes(d, t)) for d, t in envs.ALL_TASKS)
    ends = {name: (e["terminated"][-1], e["truncated"][-1]) for name, e in recorded.items()}
    assert (True, False) in ends.values() and (False, True) in ends.values()
    now = env_steps.unpack(env_steps.record())
    assert list(now) == list(recorded)
    for name, then in recorded.items():
        for field in ("x", "reward"):
            np.testing.assert_allclose(now[name][field], then[field], rtol=0, atol=1e-12,
                                       err_msg=f"{name} {field}")
        for field in ("discount", "last", "terminated", "truncated"):
            np.testing.assert_array_equal(now[name][field], then[field], f"{name} {field}")


# --- load, as dm_control's suite.load -----------------------------------------------------------
def test_load_takes_task_and_environment_kwargs_as_suite_load():
    from dm_control import suite

    ours = list(inspect.signature(envs.load).parameters)
    theirs = list(inspect.signature(suite.load).parameters)
    assert ours[2:5] == theirs[2:5] == ["task_kwargs", "environment_kwargs", "visualize_reward"]
    task_kw = {"random": 3, "u_max": 5.0, "cart_limit": 2.0, "q0": (0.5, math.pi)}
    env_kw = {"time_limit": 0.4, "flat_observation": True}
    made = [envs.load("cartpole", "swingup", task_kwargs=task_kw, environment_kwargs=env_kw),
            envs.load("cartpole", "swingup", **task_kw, **env_kw),           # today's form
            envs.load("cartpole", "swingup", task_kwargs={"random": 3, "u_max": 5.0},
                      environment_kwargs={"time_limit": 0.4}, cart_limit=2.0,
                      q0=(0.5, math.pi), flat_observation=True)]
    runs = []
    for env in made:
        assert env.action_spec().maximum.tolist() == [5.0]
        assert env.task.cart_limit == 2.0 and env.task.n_steps == 20
        assert env.task.q0.tolist() == [0.5, math.pi]
        steps = _run(env, np.array([4.0]))
        assert len(steps) == 21 and list(steps[0].observation) == ["observations"]
        runs.append(np.array([s.observation["observations"] for s in steps]))
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])
    default = envs.load("cartpole", "swingup", task_kwargs={"random": 3})
    assert default.task.n_steps == 500 and default.action_spec().maximum.tolist() == [10.0]
    assert not np.array_equal(_x(default.reset().observation), runs[0][0])
    assert envs.task_options("cartpole", "swingup") == ("u_max", "cart_limit", "init_noise",
                                                        "q0", "v0", "random", "plant_scale",
                                                        "push")
    assert set(envs.options("cartpole", "swingup")) == {
        *envs.task_options("cartpole", "swingup"), *envs.ENVIRONMENT_OPTIONS}


@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_visualize_reward_colours_the_moving_parts_by_the_reward(domain, task):
    from symoden_bench.envs import _base

    nu = systems.load(domain).nu
    own = systems.load(domain).model.material("link").rgba.copy()
    for start, near in ((UPRIGHT[domain], _base.REWARD_RGBA), (HANGING[domain], own)):
        env = envs.load(domain, task, q0=start, init_noise=0.0, visualize_reward=True)
        assert env.task.visualize_reward
        env.reset()
        reward = env.step(np.zeros(nu)).reward
        blend = reward ** 4
        np.testing.assert_allclose(env.physics.named.model.mat_rgba["link"],
                                   blend * _base.REWARD_RGBA + (1 - blend) * own, atol=1e-6)
        np.testing.assert_allclose(env.physics.named.model.mat_rgba["link"], near, atol=0.05)
    plain = envs.load(domain, task, q0=UPRIGHT[domain], init_noise=0.0)
    plain.reset()
    plain.step(np.zeros(nu))
    np.testing.assert_array_equal(plain.physics.named.model.mat_rgba["link"], own)


# --- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize("args,kwargs,match", [
    (("pendulm", "swingup"), {}, r"unknown domain 'pendulm'; known domains: pendulum, cartpole"),
    (("pendulum", "upright"), {}, r"unknown task 'upright' of domain 'pendulum'; known tasks: "
                                  r"swingup \(all: pendulum-swingup, cartpole-swingup"),
    (("cartpole-fa", "swingup"), {}, r"known tasks: upright"),
    (("pendulum", "swingup"), {"cart_limit": 2.0}, r"unknown option\(s\) 'cart_limit' .*known "
                                                   r"options: u_max, time_limit"),
    (("acrobot", "swingup"), {"umax": 2.0, "seed": 1}, r"'seed', 'umax'"),
    (("pendulum", "swingup"), {"u_max": 0.0}, r"u_max must be a finite number > 0"),
    (("pendulum", "swingup"), {"u_max": -2.0}, r"u_max must be a finite number > 0"),
    (("pendulum", "swingup"), {"u_max": float("inf")}, r"u_max must be a finite number > 0"),
    (("pendulum", "swingup"), {"u_max": float("nan")}, r"u_max must be a finite number > 0"),
    (("pendulum", "swingup"), {"u_max": True}, r"u_max must be"),
    (("pendulum", "swingup"), {"u_max": "2"}, r"u_max must be"),
    (("acrobot-fa", "upright"), {"u_max": (1.0, 2.0, 3.0)}, r"u_max must be .* 2 of them"),
    (("acrobot-fa", "upright"), {"u_max": (1.0, 0.0)}, r"u_max must be a finite number > 0"),
    (("pendulum", "swingup"), {"time_limit": 0.0}, r"time_limit must be a finite number > 0"),
    (("pendulum", "swingup"), {"time_limit": 0.33}, r"whole number of control steps of dt = 0.05"),
    (("cartpole", "swingup"), {"cart_limit": 0.0}, r"cart_limit must be a finite number > 0"),
    (("cartpole", "swingup"), {"cart_limit": float("nan")}, r"cart_limit must be"),
    (("cartpole", "swingup"), {"init_noise": -0.1}, r"init_noise must be a finite number >= 0"),
    (("cartpole", "swingup"), {"q0": (0.0,)}, r"q0 must be 2 finite number"),
    (("cartpole", "swingup"), {"v0": (0.0, float("nan"))}, r"v0 must be 2 finite number"),
    (("cartpole", "swingup"), {"flat_observation": 1}, r"flat_observation must be True or False"),
    (("cartpole", "swingup"), {"q0": "0 1"}, r"q0 must be 2 finite number"),
    (("cartpole", "swingup"), {"q0": {"x": 0}}, r"q0 must be 2 finite number"),
    (("pendulum", "swingup"), {"u_max": np.array(-1.0)}, r"u_max must be a finite number > 0"),
    (("pendulum", "swingup"), {"random": "seed"}, r"random must be None, an int seed >= 0"),
    (("pendulum", "swingup"), {"random": -1}, r"random must be None, an int seed >= 0"),
    (("pendulum", "swingup"), {"random": 1.5}, r"random must be None, an int seed >= 0"),
    (("pendulum", "swingup"), {"task_kwargs": {"time_limit": 4.0}},
     r"^unknown task option\(s\) 'time_limit' for pendulum swingup \('time_limit': environment "
     r"option\); known task options: u_max, init_noise, q0, v0, random, plant_scale, push$"),
    (("pendulum", "swingup"), {"environment_kwargs": {"u_max": 2.0, "n_sub_steps": 2}},
     r"^unknown environment option\(s\) 'n_sub_steps', 'u_max' for pendulum swingup \('u_max': "
     r"task option\); known environment options: time_limit, flat_observation$"),
    (("cartpole", "swingup"), {"task_kwargs": {"random": 0}, "random": 1},
     r"^option\(s\) 'random' given twice: as a keyword and in task_kwargs"),
    (("cartpole", "swingup"), {"environment_kwargs": {"time_limit": 2.0}, "time_limit": 2.0},
     r"option\(s\) 'time_limit' given twice"),
    (("cartpole", "swingup"), {"task_kwargs": [("u_max", 2.0)]},
     r"^task_kwargs must be a dict or None, got \[\('u_max', 2.0\)\]$"),
    (("cartpole", "swingup"), {"environment_kwargs": "time_limit=2"},
     r"^environment_kwargs must be a dict or None"),
    (("cartpole", "swingup"), {"task_kwargs": {"u_max": -1.0}}, r"u_max must be a finite number > 0"),
    (("cartpole", "swingup"), {"visualize_reward": 1}, r"visualize_reward must be True or False"),
])
def test_bad_names_and_options_are_refused(args, kwargs, match):
    with pytest.raises(ValueError, match=match) as caught:
        envs.load(*args, **kwargs)
    assert "\n" not in str(caught.value)


def test_bad_actions_are_refused_and_limits_are_options():
    env = envs.load("pendulum", "swingup", u_max=2.0, random=0)
    assert env.action_spec().maximum.tolist() == [2.0]
    env.reset()
    with pytest.raises(ValueError, match="non-finite"):
        env.step([float("nan")])
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        env.step([1.0, 2.0])
    env.step([5.0])
    assert env.physics.control().tolist() == [2.0]
    fa = envs.load("acrobot-fa", "upright", u_max=(3.0, 4.0))
    assert fa.action_spec().maximum.tolist() == [3.0, 4.0]


def test_flat_observation_is_the_task_observation():
    env = envs.load("cartpole", "swingup", random=0, flat_observation=True)
    obs = env.reset().observation
    assert list(obs) == ["observations"] and obs["observations"].shape == (5,)
    np.testing.assert_array_equal(obs["observations"],
                                  env.task.learning_task.observe(*env.physics.state_qv()))


# --- success, the rule of envs.success -------------------------------------------------------
def _verdicts_by_hand(env, steps_u):
    """(reached, held) after each step of ``env`` from reset under the actions ``steps_u``,
    computed here from the rule's words (not envs.success.Clock), and the task's own."""
    need = round(success.HOLD_S / env.task.learning_task.dt)
    env.reset()
    run, ever, broken, mine, its = 0, False, False, [], []
    for u in steps_u:
        ts = env.step(u)
        q, v = env.physics.state_qv()
        ok = (np.abs(env.task.tilts(q)).max() <= success.TILT_TOL
              and np.abs(v).max() <= success.SPEED_TOL)
        run = run + 1 if ok else 0
        ever = ever or run >= need
        broken = broken or abs(q[0]) > getattr(env.task, "cart_limit", np.inf)
        mine.append((ever and not broken, run >= need and not broken))
        its.append((env.task.reached, env.task.held))
        if ts.last():
            break
    return mine, its


def test_success_reached_and_held_follow_the_rule():
    need = round(success.HOLD_S / 0.05)
    # held up by a PD law for 30 steps, then turned by a constant torque: reached, not held
    env = envs.load("pendulum", "swingup", q0=(math.pi + 0.05,), init_noise=0.0)
    env.reset()
    law = []
    for k in range(200):
        q, v = env.physics.state_qv()
        u = -30.0 * (q - math.pi) - 8.0 * v if k < 30 else np.array([5.0])
        law.append(u)
        env.step(u)
    mine, its = _verdicts_by_hand(env, law)
    assert its == mine
    first = [r for r, _ in its].index(True)
    assert need - 1 <= first < 30 and its[29] == (True, True) and its[-1] == (True, False)
    # held to the end
    env = envs.load("pendulum", "swingup", q0=(math.pi + 0.05,), init_noise=0.0)
    env.reset()
    law = []
    for _ in range(200):
        q, v = env.physics.state_qv()
        u = -30.0 * (q - math.pi) - 8.0 * v
        law.append(u)
        env.step(u)
    mine, its = _verdicts_by_hand(env, law)
    assert its == mine and its[-1] == (True, True)
    # at rest exactly upright from the start: reached at the HOLD_S-th sample, not before
    env = envs.load("cartpole", "swingup", q0=(0.0, 0.0), init_noise=0.0)
    mine, its = _verdicts_by_hand(env, [np.zeros(1)] * 80)
    assert its == mine and [r for r, _ in its].index(True) == round(success.HOLD_S / 0.02) - 1
    # a cart upright and still on the rail, then pushed off it: fails, whatever it reached
    env = envs.load("cartpole", "swingup", q0=(2.0, 0.0), init_noise=0.0)
    push = [np.zeros(1)] * 60 + [np.array([10.0])] * 200
    mine, its = _verdicts_by_hand(env, push)
    assert its == mine
    assert its[59] == (True, True) and its[-1] == (False, False) and len(its) < len(push)
    fresh = envs.load("cartpole", "swingup")
    assert (fresh.task.reached, fresh.task.held) == (False, False)      # before any step
    fresh.reset()
    assert (fresh.task.reached, fresh.task.held) == (False, False)


def test_gymnasium_info_has_the_rules_verdict_on_every_step():
    import gymnasium

    env = gymnasium.make("symoden_bench/cartpole-swingup-v0", q0=(2.0, 0.0), init_noise=0.0)
    try:
        _, info = env.reset(seed=0)
        assert info["is_success"] is False and info["reached"] is False
        seen = []
        for k in range(300):
            _, _, terminated, truncated, info = env.step(np.zeros(1) if k < 60 else [10.0])
            assert type(info["is_success"]) is bool and type(info["reached"]) is bool
            task = env.unwrapped.task
            assert (info["reached"], info["is_success"]) == (task.reached, task.held)
            seen.append((info["reached"], info["is_success"]))
            if terminated or truncated:
                break
        assert terminated and seen[59] == (True, True) and seen[-1] == (False, False)
        _, info = env.reset(seed=1)                         # a new episode starts over
        assert info["is_success"] is False and info["reached"] is False
    finally:
        env.close()


# --- gymnasium -----------------------------------------------------------------------------
ACTION_ADVICE = r".*recommend using a symmetric and normalized space"
"""check_env's advice on the action space, which these physical environments decline (actions
in N and N m, limited at u_max): the only warning the gymnasium tests let pass."""


@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_gymnasium_ids_pass_check_env_with_bounded_box_observations(domain, task):
    import gymnasium
    from gymnasium.utils.env_checker import check_env, check_space_limit

    env_id = f"symoden_bench/{domain}-{task}-v0"
    assert env_id in envs.GYM_IDS and env_id in gymnasium.registry
    env = gymnasium.make(env_id)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            warnings.filterwarnings("ignore", message=ACTION_ADVICE, category=UserWarning)
            check_env(env.unwrapped)
        space, learning = env.observation_space, env.unwrapped.task.learning_task
        assert type(space) is gymnasium.spaces.Box and space.dtype == np.float64
        assert space.shape == (learning.obs_dim,)
        assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
        for name, lo, hi in zip(learning.obs_names, space.low, space.high):
            bound = (1.0 if name.startswith(("cos ", "sin ")) else
                     2 * env.unwrapped.task.cart_limit if name == "x" else
                     float(np.finfo(np.float32).max))
            assert (lo, hi) == (-bound, bound), name
        obs, _ = env.reset(seed=5)
        assert obs.dtype == np.float64 and obs in space
        np.testing.assert_array_equal(obs, learning.observe(*env.unwrapped.physics.state_qv()))
        obs, *_ = env.step(env.action_space.sample())
        np.testing.assert_array_equal(obs, learning.observe(*env.unwrapped.physics.state_qv()))
        assert env.action_space.shape == env.unwrapped.action_spec().shape
        assert env.unwrapped.metadata["render_fps"] == pytest.approx(1 / learning.dt)
    finally:
        env.close()
    # today's Dict, on request: the same x, but unbounded (check_env warns of it)
    old = gymnasium.make(env_id, obs_type="dict")
    try:
        assert list(old.observation_space) == ["position", "velocity"]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_space_limit(old.observation_space, "observation")
        assert any("infinity" in str(w.message) for w in caught)
        flat = gymnasium.wrappers.FlattenObservation(old)
        obs, _ = flat.reset(seed=5)
        box = gymnasium.make(env_id)
        np.testing.assert_array_equal(obs, box.reset(seed=5)[0])
        box.close()
    finally:
        old.close()


@pytest.mark.parametrize("domain,task", CARTS, ids=_ids(CARTS))
def test_the_step_that_leaves_the_rail_is_inside_the_box(domain, task):
    import gymnasium

    env = gymnasium.make(envs.gym_id(domain, task), q0=(2.0, math.pi), v0=(4.0, 0.0),
                         init_noise=0.0)
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(50):
            obs, _, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape))
            assert obs in env.observation_space
            if terminated or truncated:
                break
        assert terminated and 2.4 < obs[0] <= env.observation_space.high[0] == 4.8
    finally:
        env.close()


def test_gymnasium_obs_type_is_checked():
    with pytest.raises(ValueError, match=r"^obs_type must be one of box, dict, got 'flat'$"):
        envs.make_gym("pendulum", "swingup", obs_type="flat")


@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_gymnasium_time_limit_ends_the_episode_at_its_length(domain, task):
    import gymnasium

    env_id = envs.gym_id(domain, task)
    n = envs.episode_steps(domain, task)
    assert n == envs.load(domain, task).task.n_steps == {
        "pendulum": 200, "cartpole": 500, "cartpole-fa": 400, "acrobot": 400,
        "acrobot-fa": 400}[domain]
    spec = gymnasium.spec(env_id)
    assert spec.max_episode_steps == n and spec.reward_threshold == envs.reward_threshold(
        domain, task) == n / 2

    def ends(env):
        """(steps, terminated, truncated) of a zero-action episode; no earlier flag set."""
        env.reset(seed=0)
        for k in range(1, n + 2):
            _, _, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape))
            if terminated or truncated:
                return k, terminated, truncated
        return None

    made = gymnasium.make(env_id)
    limit = made
    while not isinstance(limit, gymnasium.wrappers.TimeLimit):
        limit = limit.env
    assert limit._max_episode_steps == n
    assert ends(made) == (n, False, True) and limit._elapsed_steps == n
    # without gymnasium's TimeLimit the dm_control episode ends at the same step, the same way
    assert ends(gymnasium.make(env_id, max_episode_steps=-1)) == (n, False, True)
    # and TimeLimit alone ends a shorter one, the dm_control episode going on beneath it
    short = gymnasium.make(env_id, max_episode_steps=7)
    assert ends(short) == (7, False, True) and not short.unwrapped._ended
    for e in (made, short):
        e.close()


def test_a_longer_time_limit_needs_its_max_episode_steps():
    import gymnasium

    def steps(env):
        env.reset(seed=0)
        k = 0
        while True:
            k += 1
            *_, terminated, truncated, _ = env.step(np.zeros(1))
            if terminated or truncated:
                return k

    assert steps(gymnasium.make("symoden_bench/pendulum-swingup-v0", time_limit=12.0,
                                max_episode_steps=240)) == 240
    # as register_gymnasium says: without it, gymnasium's TimeLimit cuts at the default 200
    cut = gymnasium.make("symoden_bench/pendulum-swingup-v0", time_limit=12.0)
    assert steps(cut) == 200 and cut.unwrapped.task.n_steps == 240


@pytest.mark.parametrize("domain,task", envs.ALL_TASKS, ids=_ids(envs.ALL_TASKS))
def test_reward_threshold_parts_the_true_model_controller_from_doing_nothing(domain, task):
    """The true-model controller's episode (seed 0, the id's defaults) clears the id's
    reward_threshold and ends with is_success; a zero-action episode does neither."""
    import gymnasium

    from symoden_bench.closedloop import ControlModel, EnergyShaping, SwingUpLQR, scenarios

    env = gymnasium.make(envs.gym_id(domain, task))
    u_max, cm = env.unwrapped.task.u_max, ControlModel.truth(domain)
    if task == "swingup":
        law = SwingUpLQR(cm, u_max=u_max)
    else:
        law = EnergyShaping(cm, u_max, **scenarios.get(f"{domain}-upright").law)
    threshold = env.spec.reward_threshold
    for policy, clears in ((law, True), (None, False)):
        if policy is not None:
            policy.reset(1)
        x, _ = env.reset(seed=0)
        total, done = 0.0, False
        while not done:
            u = (np.zeros(len(u_max)) if policy is None else
                 np.clip(np.asarray(policy(x[None]), dtype=np.float64).reshape(-1),
                         -u_max, u_max))
            x, reward, terminated, truncated, info = env.step(u)
            total += reward
            done = terminated or truncated
        assert truncated and (total >= threshold) is clears and info["is_success"] is clears
    env.close()


def test_gymnasium_options_and_termination():
    import gymnasium

    env = gymnasium.make("symoden_bench/cartpole-swingup-v0", u_max=3.0, v0=(5.0, 0.0),
                         init_noise=0.0)
    try:
        assert env.action_space.high.tolist() == [3.0]
        env.reset(seed=0)
        for _ in range(200):
            _, reward, terminated, truncated, _ = env.step(np.zeros(1))
            assert 0.0 <= reward <= 1.0
            if terminated or truncated:
                break
        assert terminated and not truncated
    finally:
        env.close()
    env = gymnasium.make("symoden_bench/pendulum-swingup-v0", time_limit=0.5)
    try:
        env.reset(seed=0)
        ends = [env.step(np.zeros(1))[2:4] for _ in range(10)]
        assert ends == [(False, False)] * 9 + [(False, True)]
    finally:
        env.close()


def test_gymnasium_registration_is_idempotent():
    import gymnasium

    before = {k: v for k, v in gymnasium.registry.items() if k.startswith("symoden_bench/")}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = envs.register_gymnasium()
    assert again == envs.GYM_IDS and len(again) == len(envs.ALL_TASKS)
    after = {k: v for k, v in gymnasium.registry.items() if k.startswith("symoden_bench/")}
    assert after == before and set(after) == set(again)


@pytest.mark.parametrize("absent", [("gymnasium", "shimmy"), ("shimmy",)])
def test_without_gymnasium_or_shimmy_only_dm_control(absent):
    code = (f"import sys\nfor m in {absent!r}: sys.modules[m] = None\n"
            "from symoden_bench import envs\n"
            "assert envs.GYM_IDS == (), envs.GYM_IDS\n"
            "assert envs.register_gymnasium() == ()\n"
            "env = envs.load('acrobot', 'swingup', random=0)\n"
            "env.reset(); assert env.step([0.5]).reward >= 0\n"
            "g = sys.modules.get('gymnasium')\n"
            "assert g is None or not any(k.startswith('symoden_bench/') for k in g.registry)\n"
            "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_gymnasium_rgb_array_renders_the_mjcf_scene():
    import gymnasium

    env = gymnasium.make("symoden_bench/pendulum-swingup-v0", render_mode="rgb_array",
                         render_kwargs={"width": 64, "height": 48, "camera_id": "front"},
                         q0=(math.pi / 2,), init_noise=0.0)
    try:
        env.reset(seed=0)
        first = env.render()
        for _ in range(10):
            env.step(np.zeros(1))
        later = env.render()
    finally:
        env.close()
    assert first.shape == later.shape == (48, 64, 3) and first.dtype == np.uint8
    assert first.std() > 0 and np.abs(first.astype(int) - later).max() > 0   # the rod moved


def test_envs_load_the_mjcf_inside_an_installed_package(tmp_path):
    """Laid out as the wheel lays it (symoden_bench/mjcf/, no checkout beside it), every
    environment reads its model from inside the package."""
    import shutil

    root = Path(__file__).resolve().parent.parent
    site = tmp_path / "site"
    shutil.copytree(root / "symoden_bench", site / "symoden_bench",
                    ignore=shutil.ignore_patterns("__pycache__", "mjcf"))
    shutil.copytree(root / "mjcf", site / "symoden_bench" / "mjcf")
    code = ("from symoden_bench import envs\n"
            "for d, t in envs.ALL_TASKS:\n"
            "    e = envs.load(d, t, random=0); e.reset(); e.step([0.0] * e.action_spec().shape[0])\n"
            "    print(e.task.xml_path)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
                         timeout=120)
    assert out.returncode == 0, out.stderr
    paths = [Path(p) for p in out.stdout.split()]
    assert paths == [site / "symoden_bench" / "mjcf" / f"{d}.xml" for d, _ in envs.ALL_TASKS]


# --- control under model error: a shifted plant, a push -------------------------------------------

@pytest.mark.parametrize("system", ["pendulum", "cartpole", "acrobot"])
def test_a_shifted_plant_scales_inertia_and_gravity_as_mass_times_length_powers(system):
    # every mass and length times s: M_ij(q) goes as s^(1 + a_i + a_j) and the gravity torque
    # g_i(q) as s^(1 + a_i), a = 1 for a hinge (an m L^2 or m g L term), 0 for a slide (m, m g)
    import mujoco

    from symoden_bench.envs._base import Physics
    s = 1.2
    nominal, shifted = Physics.of_system(system), Physics.of_system(system)
    shifted.scale_plant(s)
    a = np.array([0 if t == mujoco.mjtJoint.mjJNT_SLIDE else 1
                  for t in nominal.model.jnt_type], dtype=float)
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(-3, 3, nominal.model.nq)
        M, g = [], []
        for p in (nominal, shifted):
            p.data.qpos[:], p.data.qvel[:] = q, 0.0
            p.forward()
            full = np.zeros((p.model.nv, p.model.nv))
            mujoco.mj_fullM(p.model.ptr, p.data.ptr, full)
            M.append(full)
            g.append(p.data.qfrc_bias.copy())
        np.testing.assert_allclose(M[1], M[0] * s ** (1 + a[:, None] + a[None, :]), rtol=1e-12,
                                   atol=1e-14)
        np.testing.assert_allclose(g[1], g[0] * s ** (1 + a), rtol=1e-12, atol=1e-12)
    # the analytic system, the truth the models are scored against, keeps the nominal plant
    np.testing.assert_array_equal(systems.load(system).model.body_mass, nominal.model.body_mass)


@pytest.mark.parametrize("domain, impulse", [("pendulum", 1.0), ("cartpole", 0.25),
                                             ("acrobot", 0.25)])
def test_a_push_is_the_limit_of_a_short_hard_force_on_the_last_body(domain, impulse):
    # v += M^-1 J_c^T p, against MuJoCo integrating the force p / h on the last body's centre of
    # mass (xfrc_applied) for one step of h = 1e-6 s from the same state
    import mujoco

    from symoden_bench.envs._base import Physics
    kicked, hard = Physics.of_system(domain), Physics.of_system(domain)
    q = np.random.default_rng(1).uniform(-2, 2, kicked.model.nq)
    for p in (kicked, hard):
        p.data.qpos[:], p.data.qvel[:] = q, 0.3
        p.forward()
    v0 = kicked.data.qvel.copy()
    kicked.push(impulse)
    h = 1e-6
    hard.model.opt.timestep = h
    hard.data.xfrc_applied[hard.model.nbody - 1, 0] = impulse / h
    mujoco.mj_step(hard.model.ptr, hard.data.ptr)
    dv = kicked.data.qvel - v0
    assert np.linalg.norm(dv) > 0.05
    np.testing.assert_allclose(hard.data.qvel - v0, dv, rtol=1e-4, atol=1e-5)


def test_the_push_comes_at_the_episodes_midpoint_and_only_then():
    env = envs.load("pendulum", "swingup", init_noise=0.0, time_limit=1.0, push=1.0)
    env.reset()
    states = []
    for _ in range(20):
        env.step(np.zeros(1))
        states.append(env.physics.state_qv())
    speeds = [abs(float(v[0])) for _, v in states]
    assert speeds[:10] == [0.0] * 10 and speeds[10] > 1.0       # hanging at rest, then kicked
    # a uniform rod about its end: p at the centre (0.5 m) gives 0.5 p / (1/3) = 1.5 p rad/s
    assert speeds[10] == pytest.approx(1.5, rel=0.05)
    # and only then: from the state after the kick, an episode without a push steps the same
    q, v = states[10]
    free = envs.load("pendulum", "swingup", init_noise=0.0, time_limit=0.45, q0=q, v0=v)
    free.reset()
    for k in range(9):
        free.step(np.zeros(1))
        np.testing.assert_allclose(np.concatenate(free.physics.state_qv()),
                                   np.concatenate(states[11 + k]), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="plant_scale must be"):
        envs.load("pendulum", "swingup", plant_scale=0.0)
