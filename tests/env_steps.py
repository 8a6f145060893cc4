"""Fixed seeded episodes of every environment, through `envs.load` and `gymnasium.make`, so that a
test can show their steps never change (tests/test_envs.py::test_steps_are_the_recorded_ones).

Per (domain, task) of ``envs.ALL_TASKS``, seed 0, actions uniform in +-1.25 u_max (a fifth of
them beyond the limit, clipped) from ``np.random.default_rng(0)``:

- ``steps``: STEPS steps from the default start (hanging, or the fully-actuated tasks' start);
- ``short``: from upright (the rewards near 1), a time limit of SHORT control steps, run to its
  end (truncated);
- ``rail`` (the cartpoles): from (x, phi) = (2 m, pi) at xdot = 4 m/s, run until the cart leaves
  the rail (terminated).

The file packs every episode into five arrays (a few KB; an npz entry costs about 300 bytes):
`record` and `unpack` say how.

Record again (only where a change of the physics or rewards is meant) from the repository root:
``python -m tests.env_steps``, which writes tests/data/env-steps.npz.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from symoden_bench import envs

STEPS = 20
"""Control steps of the ``steps`` episode."""
SHORT = 10
"""Control steps of the ``short`` episode's time limit."""
SEED = 0
UPRIGHT = {"pendulum": (math.pi,), "cartpole": (0.0, 0.0), "cartpole-fa": (0.0, 0.0),
           "acrobot": (math.pi, 0.0), "acrobot-fa": (math.pi, 0.0)}
"""Each domain's upright q."""
WIDTH = 6
"""Columns of the packed x: the largest obs_dim (the acrobots'); narrower rows are NaN-padded."""
PATH = Path(__file__).resolve().parent / "data" / "env-steps.npz"


def _x(obs) -> np.ndarray:
    """The flat observation x (obs_dim,) of a Dict (position, velocity) or an array."""
    if isinstance(obs, dict):
        return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in obs.values()])
    return np.asarray(obs, dtype=np.float64).ravel()


def episodes(domain: str, task: str) -> dict[str, dict]:
    """The options of each recorded episode of ``domain``'s ``task``, by name."""
    dt = envs.load(domain, task).task.learning_task.dt
    out = {"steps": {}, "short": {"time_limit": SHORT * dt, "q0": UPRIGHT[domain]}}
    if domain.startswith("cartpole"):
        out["rail"] = {"q0": (2.0, math.pi), "v0": (4.0, 0.0), "init_noise": 0.0}
    return out


def actions(domain: str, task: str) -> np.ndarray:
    """The episode's actions (STEPS, nu)."""
    u_max = envs.load(domain, task).task.u_max
    rng = np.random.default_rng(SEED)
    return rng.uniform(-1.25, 1.25, (STEPS, len(u_max))) * u_max


def dm_episode(domain: str, task: str, **options) -> dict[str, np.ndarray]:
    """``x`` (k + 1, obs_dim), ``reward``, ``discount`` and ``last`` (k,) of k <= STEPS steps of
    ``envs.load(domain, task, random=SEED, **options)``, to its end if it ends sooner."""
    env = envs.load(domain, task, random=SEED, **options)
    ts = env.reset()
    x, reward, discount, last = [_x(ts.observation)], [], [], []
    for a in actions(domain, task):
        ts = env.step(a)
        x.append(_x(ts.observation))
        reward.append(ts.reward)
        discount.append(ts.discount)
        last.append(ts.last())
        if ts.last():
            break
    return {"x": np.array(x), "reward": np.array(reward), "discount": np.array(discount),
            "last": np.array(last)}


def gym_episode(domain: str, task: str, **options) -> dict[str, np.ndarray]:
    """``x``, ``reward``, ``terminated`` and ``truncated`` of the same episode through
    ``gymnasium.make(envs.gym_id(domain, task), **options)``, reset with seed SEED."""
    import gymnasium

    env = gymnasium.make(envs.gym_id(domain, task), **options)
    try:
        obs, _ = env.reset(seed=SEED)
        x, reward, terminated, truncated = [_x(obs)], [], [], []
        for a in actions(domain, task):
            obs, r, term, trunc, _ = env.step(a)
            x.append(_x(obs))
            reward.append(r)
            terminated.append(term)
            truncated.append(trunc)
            if term or trunc:
                break
    finally:
        env.close()
    return {"x": np.array(x), "reward": np.array(reward, dtype=np.float64),
            "terminated": np.array(terminated), "truncated": np.array(truncated)}


def record() -> dict[str, np.ndarray]:
    """Every episode, packed: ``episode`` (E,) names ``<domain>-<task>/<name>``, ``steps`` (E,)
    their lengths k, ``x`` (sum (k + 1), WIDTH) their observations, ``reward`` (sum k,) and
    ``ends`` (sum k, 4) int8: discount and last (dm_env), terminated and truncated (gymnasium).
    x and reward are the same through both APIs (checked here)."""
    names, steps, xs, rewards, ends = [], [], [], [], []
    for domain, task in envs.ALL_TASKS:
        for name, options in episodes(domain, task).items():
            dm, gym = dm_episode(domain, task, **options), gym_episode(domain, task, **options)
            for field in ("x", "reward"):
                np.testing.assert_array_equal(gym[field], dm[field])
            names.append(f"{domain}-{task}/{name}")
            steps.append(len(dm["reward"]))
            x = np.full((len(dm["x"]), WIDTH), np.nan)
            x[:, :dm["x"].shape[1]] = dm["x"]
            xs.append(x)
            rewards.append(dm["reward"])
            ends.append(np.stack([dm["discount"], dm["last"], gym["terminated"],
                                  gym["truncated"]], axis=1).astype(np.int8))
    return {"episode": np.array(names), "steps": np.array(steps), "x": np.concatenate(xs),
            "reward": np.concatenate(rewards), "ends": np.concatenate(ends)}


def unpack(data) -> dict[str, dict[str, np.ndarray]]:
    """`record`'s arrays by episode name: x (k + 1, obs_dim), reward, discount, last,
    terminated, truncated (k,)."""
    out, row, step = {}, 0, 0
    for name, k in zip(data["episode"].tolist(), data["steps"].tolist()):
        x = data["x"][row:row + k + 1]
        e = data["ends"][step:step + k]
        out[name] = {"x": x[:, ~np.isnan(x[0])], "reward": data["reward"][step:step + k],
                     "discount": e[:, 0].astype(np.float64), "last": e[:, 1].astype(bool),
                     "terminated": e[:, 2].astype(bool), "truncated": e[:, 3].astype(bool)}
        row, step = row + k + 1, step + k
    return out


if __name__ == "__main__":
    data = record()
    np.savez_compressed(PATH, **data)
    print(f"{PATH}: {len(data['episode'])} episodes, {PATH.stat().st_size} bytes")
