"""The one closed loop: a controller driving N environments of `symoden_bench.envs` in lockstep
(one controller call per control step for the whole batch), scored by the one success rule of
`symoden_bench.envs.success`.

Every command is clipped to the environment's actuator limit here, the same way for every
controller (a law may keep a smooth limit of its own inside it). An episode fails, and stops
there, where its controller raises or gives a non-finite u, the simulation fails, or a rule of
its task is broken (the cart's range); the others go on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from symoden_bench import envs as _envs
from symoden_bench.envs import success as _success


@dataclass
class Episodes:
    """N episodes of one controller. Per episode (N,): ``reached`` and ``held`` (the success
    rule's two verdicts, False for a failed episode), time_to_target_s (the start of the first
    window held, NaN where none), ``returns`` (the sum of the environment's rewards), peak_abs_u
    and effort (sum u^2 dt, N^2 s or (N m)^2 s) of the applied u, clipped_fraction (of the steps
    whose command exceeded the limit), failure ('' or why), steps (control steps taken); the
    recorded x (N, T + 1, obs_dim), NaN after a failed episode stopped, and the applied u
    (N, T, nu); dt (s); ms_per_step: the controller's wall time per batched call."""

    reached: np.ndarray
    held: np.ndarray
    time_to_target_s: np.ndarray
    returns: np.ndarray
    peak_abs_u: np.ndarray
    effort: np.ndarray
    clipped_fraction: np.ndarray
    failure: list
    steps: np.ndarray
    x: np.ndarray
    u: np.ndarray
    dt: float
    ms_per_step: float
    info: dict = field(default_factory=dict)

    ARRAYS = ("reached", "held", "time_to_target_s", "returns", "peak_abs_u", "effort",
              "clipped_fraction", "steps", "x", "u")
    """The fields that are arrays (what a saved episode keeps)."""

    @property
    def n(self) -> int:
        return len(self.reached)


def _obs(ts) -> np.ndarray:
    o = ts.observation
    return np.concatenate([np.asarray(o["position"]).ravel(), np.asarray(o["velocity"]).ravel()])


def run_episodes(controller, domain: str, task: str = "swingup", seeds=(0,), **options) -> Episodes:
    """Run ``controller`` (x (N, obs_dim) -> u (N, nu), optionally with `reset(N)`) in
    ``envs.load(domain, task, random=seed, **options)`` for each seed, to the time limit. Never
    raises for what the controller does: that episode fails with the reason."""
    from dm_control.rl.control import PhysicsError

    seeds = list(seeds)
    n = len(seeds)
    envs = [_envs.load(domain, task, random=int(s), **options) for s in seeds]
    ts = [e.reset() for e in envs]
    t0 = envs[0].task
    u_max, dt, steps, nu = t0.u_max, t0.learning_task.dt, t0.n_steps, t0.sys.nu
    x = np.full((n, steps + 1, len(_obs(ts[0]))), np.nan)
    u = np.zeros((n, steps, nu))
    x[:, 0] = [_obs(t) for t in ts]
    returns, clipped = np.zeros(n), np.zeros(n)
    taken = np.zeros(n, dtype=int)
    alive = np.ones(n, dtype=bool)
    failure = [""] * n
    clock = _success.Clock(n, dt)
    if hasattr(controller, "reset"):
        controller.reset(n)
    wall, calls = 0.0, 0

    def fail(i, why):
        failure[i], alive[i] = why, False

    for k in range(steps):
        idx = np.nonzero(alive)[0]
        if len(idx) == 0:
            break
        tic = time.perf_counter()
        try:
            uk = np.asarray(controller(x[:, k]), dtype=np.float64).reshape(n, nu)
        except (FloatingPointError, np.linalg.LinAlgError, ValueError, RuntimeError) as e:
            uk = None
            for i in idx:
                fail(i, f"the controller raised {type(e).__name__} at t = {k * dt:.2f} s: {e}")
        wall += time.perf_counter() - tic
        calls += 1
        ok = np.zeros(n, dtype=bool)
        for i in (idx if uk is not None else ()):
            if not np.all(np.isfinite(uk[i])):
                fail(i, f"non-finite u at t = {k * dt:.2f} s")
                continue
            ui = np.clip(uk[i], -u_max, u_max)
            clipped[i] += bool(np.any(ui != uk[i]))
            u[i, k] = ui
            try:
                t = envs[i].step(ui)
            except PhysicsError as e:
                fail(i, f"the simulation failed at t = {k * dt:.2f} s: {e}")
                continue
            taken[i] = k + 1
            returns[i] += float(t.reward or 0.0)
            x[i, k + 1] = _obs(t)
            q, v = envs[i].physics.state_qv()
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
                fail(i, f"the state became non-finite at t = {(k + 1) * dt:.2f} s")
            elif envs[i].task.out_of_range(q):
                fail(i, f"out of the task's range at t = {(k + 1) * dt:.2f} s")
            else:
                ok[i] = bool(_success.upright_and_still(envs[i].task.tilts(q), v))
        clock.tick(ok)
    good = np.array([not f for f in failure])
    reached, held = clock.reached & good, clock.held & good
    return Episodes(
        reached=reached, held=held,
        time_to_target_s=np.where(reached, clock.reached_at * dt, np.nan), returns=returns,
        peak_abs_u=np.abs(u).max(axis=(1, 2)), effort=(u ** 2).sum(axis=(1, 2)) * dt,
        clipped_fraction=clipped / np.maximum(taken, 1), failure=failure, steps=taken,
        x=x, u=u, dt=dt, ms_per_step=1e3 * wall / max(calls, 1),
        info={"domain": domain, "task": task, "seeds": seeds, "options": options,
              "rule": _success.RULE, "u_max": u_max.tolist()})
