"""The model-free reference row: Stable-Baselines3's SAC (Haarnoja et al. 2018, "Soft
actor-critic", ICML) trained on a swing-up scenario's gymnasium id with the scenario's options
(its actuator limit and episode length), then scored as every other cell is, by `run_episodes`
over the same seeded starts with the same limits, reward and success rule.

    symoden-bench sac --scenario pendulum-swingup-u2 --steps 200000 --out docs/results/sac/pendulum-swingup-u2

A SAC folder holds ``sac.zip`` (the policy), ``config.json`` (scenario, task, steps, seed, the
hyperparameters and versions), ``monitor.csv`` (every training episode's return, length and
time, Stable-Baselines3's `Monitor`), ``learning-curve.png`` and ``status.json`` ("finished"
once the policy is saved). What it buys is counted in environment steps: `STEPS` at most,
against the 6,080 transitions (64 initial conditions x 5 controls x 19 steps) a learned model of
the paper's table trains on.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

STEPS = 200_000
"""Environment steps of training at most (the issue's budget), per scenario."""
HYPERPARAMETERS = {"policy": "MlpPolicy", "learning_rate": 3e-4, "buffer_size": 1_000_000,
                   "learning_starts": 100, "batch_size": 256, "gamma": 0.99, "tau": 0.005,
                   "train_freq": 1, "gradient_steps": 1}
"""Stable-Baselines3's SAC defaults (2.x), written out so that a folder records what it ran."""


def require() -> None:
    """Raise ImportError (one line) unless the ``rl`` extra is installed: without shimmy the
    gymnasium ids are not registered, without Stable-Baselines3 there is no SAC."""
    import importlib.util
    missing = [m for m in ("stable_baselines3", "gymnasium", "shimmy")
               if importlib.util.find_spec(m) is None]
    if missing:
        raise ImportError(f"the SAC row needs {', '.join(missing)}: pip install -c "
                          f"constraints.txt -e \".[rl]\"")


def _env(scenario, seed: int, monitor=None):
    import gymnasium

    from symoden_bench import envs
    from symoden_bench.closedloop.scenarios import get
    s = get(scenario)
    steps = envs.load(s.domain, s.env_task, **s.options).task.n_steps
    env = gymnasium.make(envs.gym_id(s.domain, s.env_task), max_episode_steps=steps, **s.options)
    env.reset(seed=seed)
    if monitor is not None:
        from stable_baselines3.common.monitor import Monitor
        env = Monitor(env, str(monitor))
    return s, env, steps


def train(scenario: str, out, steps: int = STEPS, seed: int = 0, progress: bool = True) -> Path:
    """Train SAC on ``scenario`` for ``steps`` environment steps (one torch thread) into the
    folder ``out`` (new or empty); returns it."""
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from symoden_bench import provenance
    from symoden_bench._io import write_json

    require()
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= STEPS:
        raise ValueError(f"steps must be an integer in 1 ... {STEPS}, got {steps!r}")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} is not empty: give a new folder for the SAC policy")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    s, env, episode = _env(scenario, seed, monitor=out / "monitor")
    config = {"config": {"scenario": s.name, "task": s.model_task, "model": "sac", "seed": seed,
                         "steps": steps, "episode_steps": episode, "options": dict(s.options),
                         "hyperparameters": HYPERPARAMETERS}}
    write_json(out / "config.json", config)
    write_json(out / "status.json", {"status": "running"})

    class Bar(BaseCallback):
        def _on_training_start(self):
            from tqdm.auto import tqdm
            self.bar = tqdm(total=steps, desc=f"sac {s.name}", unit="step", mininterval=2.0,
                            disable=not progress)

        def _on_step(self):
            self.bar.update(1)
            return True

        def _on_training_end(self):
            self.bar.close()

    hp = {k: v for k, v in HYPERPARAMETERS.items() if k != "policy"}
    model = SAC(HYPERPARAMETERS["policy"], env, seed=seed, device="cpu", verbose=0, **hp)
    t0 = time.perf_counter()
    try:
        model.learn(total_timesteps=steps, callback=Bar())
    finally:
        env.close()                                         # the Monitor's csv with it
    wall = time.perf_counter() - t0
    model.save(out / "sac.zip")
    learning_curve(out)
    write_json(out / "provenance.json", provenance.record())
    write_json(out / "status.json", {"status": "finished", "steps": steps, "wall_s": wall})
    return out


def episodes(folder) -> dict:
    """The training episodes of a SAC folder (its monitor.csv): ``return``, ``length`` and
    ``steps`` (the environment steps at each episode's end), numpy arrays."""
    path = next(Path(folder).glob("*monitor.csv"))
    rows = np.loadtxt(path, delimiter=",", skiprows=2, ndmin=2)
    length = rows[:, 1].astype(int)
    return {"return": rows[:, 0], "length": length, "steps": np.cumsum(length)}


def _running_mean(returns, k: int):
    """The mean of each k returns in a row, (len(returns) - k + 1,)."""
    return np.convolve(returns, np.ones(k) / k, mode="valid")


def steps_to(ep: dict, fraction: float = 0.9, k: int = 20) -> int | None:
    """The environment steps SAC took until the mean return of k training episodes in a row
    (``ep``, a folder's `episodes`) first reached ``fraction`` of the last k's (None: fewer than
    k episodes, or a final mean <= 0)."""
    if len(ep["return"]) < k or ep["return"][-k:].mean() <= 0:
        return None
    mean = _running_mean(ep["return"], k)
    return int(ep["steps"][k - 1 + np.argmax(mean >= fraction * mean[-1])])


def learned_transitions(task, n_train: int = 64) -> int:
    """The transitions a learned model of ``task`` trains on from ``n_train`` initial conditions
    (the paper's table: 64): n_train x controls x (points - 1), 64 x 5 x 19 = 6,080 for each
    swing-up's task."""
    from symoden_bench import tasks
    t = tasks.get(task)
    return n_train * len(t.controls) * (t.points - 1)


def _draw(ax, folder, references=None) -> None:
    cfg = json.loads((Path(folder) / "config.json").read_text())["config"]
    ep = episodes(folder)
    ax.plot(ep["steps"], ep["return"], ".", ms=2, color="C0", alpha=0.5, label="training episode")
    k = min(20, len(ep["return"]))
    if k > 1:                                    # at each episode, the mean of its last k
        ax.plot(ep["steps"][k - 1:], _running_mean(ep["return"], k), color="C0", lw=1.2,
                label=f"mean of {k}")
    ax.axhline(cfg["episode_steps"] / 2, color="k", lw=0.8, ls="--", label="reward threshold")
    ax.axvline(learned_transitions(cfg["task"]), color="C2", lw=0.8, ls=":",
               label="a learned model's data")
    for i, (label, value) in enumerate((references or {}).items()):
        ax.axhline(value, color=f"C{3 + i}", lw=0.9, label=label)
    ax.set(xscale="log", xlabel="environment steps", ylabel="return",
           title=f"SAC, {cfg['scenario']}")
    ax.legend(fontsize=6)


def learning_curve(folder) -> Path:
    """``learning-curve.png``: each training episode's return against the environment steps,
    with the id's reward_threshold and a learned model's transitions (`learned_transitions`)."""
    return learning_curves([folder], Path(folder) / "learning-curve.png")


def learning_curves(folders, path, references=None) -> Path:
    """One panel per SAC folder (as `learning_curve`) side by side at ``path``; ``references``:
    folder -> {label: return} drawn as lines (the evaluation's mean return of other cells)."""
    from symoden_bench._io import atomic_path
    from symoden_bench.plots import _pyplot
    plt = _pyplot()
    folders = list(folders)
    fig, axes = plt.subplots(1, len(folders), figsize=(5.0 * len(folders), 3.2), squeeze=False,
                             constrained_layout=True)
    for ax, folder in zip(axes[0], folders):
        _draw(ax, folder, (references or {}).get(folder))
    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)


class Policy:
    """A trained SAC policy as a controller: x (N, obs_dim) -> u (N, nu), deterministic (the
    mean action), within the limits it was trained under."""

    name = "policy"
    needs = ()

    def __init__(self, folder):
        require()
        from stable_baselines3 import SAC
        self.folder = Path(folder)
        self.config = json.loads((self.folder / "config.json").read_text())["config"]
        self.model = SAC.load(self.folder / "sac.zip", device="cpu")

    def reset(self, n: int) -> None:
        pass

    def __call__(self, x):
        u, _ = self.model.predict(np.asarray(x, dtype=np.float32), deterministic=True)
        return np.asarray(u, dtype=np.float64)
