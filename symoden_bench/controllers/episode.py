"""Run one controller in one environment for an episode, batched over N seeded initial states
(N environments stepped in lockstep, one controller call per step for the whole batch).

Success rule (one for every swing-up): every link within TILT_TOL of upright (the task's
`tilts`) and every velocity within SPEED_TOL, continuously for HOLD_S, before the episode ends;
an episode whose controller gives a non-finite u or a |u| beyond the actuator limit, or that
breaks a rule of the task (the cart's range), fails there and stops; the others go on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from symoden_bench import envs as _envs

TILT_TOL = 0.1
"""rad: the largest link angle from upright that counts as upright."""
SPEED_TOL = 0.5
"""rad/s and m/s: the largest |v_i| that counts as still."""
HOLD_S = 1.0
"""s: how long the state must stay upright and still."""


@dataclass
class Episodes:
    """N episodes of one controller: per episode (N,) success, time_to_target_s (NaN where not
    reached), held_to_end (upright and still over the episode's last HOLD_S too), peak_abs_u,
    effort (sum u^2 dt, N^2 s or (N m)^2 s), failure ('' or why), and the
    recorded x (N, T + 1, obs_dim), u (N, T, nu); ms_per_step: the controller's wall time per
    batched call."""

    success: np.ndarray
    time_to_target_s: np.ndarray
    held_to_end: np.ndarray
    peak_abs_u: np.ndarray
    effort: np.ndarray
    failure: list
    x: np.ndarray
    u: np.ndarray
    dt: float
    ms_per_step: float
    info: dict = field(default_factory=dict)

    @property
    def rate(self) -> float:
        return float(np.mean(self.success))


def _obs(ts) -> np.ndarray:
    o = ts.observation
    return np.concatenate([np.asarray(o["position"]).ravel(), np.asarray(o["velocity"]).ravel()])


def run_episodes(controller, domain: str, task: str = "swingup", seeds=(0,), **options) -> Episodes:
    """Run ``controller`` (x (N, obs_dim) -> u (N, nu), with `reset(N)`) in ``envs.load(domain,
    task, random=seed, **options)`` for each seed, to the time limit; never raises for what the
    controller outputs (a NaN or an over-limit u fails that episode)."""
    seeds = list(seeds)
    n = len(seeds)
    envs = [_envs.load(domain, task, random=int(s), **options) for s in seeds]
    ts = [e.reset() for e in envs]
    t0 = envs[0].task
    u_max, dt, steps = t0.u_max, t0.learning_task.dt, t0.n_steps
    nu, nq = t0.sys.nu, t0.sys.nq
    x = np.full((n, steps + 1, len(_obs(ts[0]))), np.nan)
    u = np.zeros((n, steps, nu))
    x[:, 0] = [_obs(t) for t in ts]
    alive = np.ones(n, dtype=bool)
    ok_run = np.zeros(n, dtype=int)                      # consecutive upright-and-still samples
    reached = np.full(n, -1)
    failure = [""] * n
    held = int(round(HOLD_S / dt))
    if hasattr(controller, "reset"):
        controller.reset(n)
    wall, calls = 0.0, 0
    for k in range(steps):
        idx = np.nonzero(alive)[0]
        if len(idx) == 0:
            break
        tic = time.perf_counter()
        try:
            uk = np.asarray(controller(x[:, k]), dtype=np.float64).reshape(n, nu)
        except (FloatingPointError, np.linalg.LinAlgError, ValueError) as e:
            uk = np.full((n, nu), np.nan)
            for i in idx:
                failure[i] = f"controller raised {type(e).__name__}: {e}"
        wall += time.perf_counter() - tic
        calls += 1
        for i in idx:
            if failure[i]:
                alive[i] = False
                continue
            if not np.all(np.isfinite(uk[i])):
                failure[i], alive[i] = f"non-finite u at t = {k * dt:.2f} s", False
                continue
            if np.any(np.abs(uk[i]) > u_max * (1 + 1e-9)):
                failure[i] = f"|u| = {np.abs(uk[i]).max():.3g} beyond u_max at t = {k * dt:.2f} s"
                alive[i] = False
                continue
            u[i, k] = uk[i]
            t = envs[i].step(uk[i])
            x[i, k + 1] = _obs(t)
            q, v = envs[i].physics.state_qv()
            if envs[i].task.out_of_range(q):
                failure[i], alive[i] = f"out of range at t = {(k + 1) * dt:.2f} s", False
                continue
            good = (np.abs(envs[i].task.tilts(q)).max() <= TILT_TOL
                    and np.abs(v).max() <= SPEED_TOL)
            ok_run[i] = ok_run[i] + 1 if good else 0
            if ok_run[i] >= held and reached[i] < 0:
                reached[i] = k + 1 - held + 1        # the first sample of the held window
    success = (reached >= 0) & np.array([not f for f in failure])
    ttt = np.where(reached >= 0, reached * dt, np.nan)
    held_to_end = success & (ok_run >= held)
    return Episodes(success=success, time_to_target_s=ttt, held_to_end=held_to_end,
                    peak_abs_u=np.abs(u).max(axis=(1, 2)), effort=(u ** 2).sum(axis=(1, 2)) * dt,
                    failure=failure, x=x, u=u, dt=dt, ms_per_step=1e3 * wall / max(calls, 1),
                    info={"domain": domain, "task": task, "seeds": seeds, "options": options,
                          "tilt_tol": TILT_TOL, "speed_tol": SPEED_TOL, "hold_s": HOLD_S,
                          "nq": nq})
