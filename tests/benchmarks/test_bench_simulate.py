"""Ground-truth generation speed: batched MuJoCo rollouts (1024 initial states x 5 controls x
19 steps of the task's dt = 4 RK4 substeps each) per system, and, for the same work on the
pendulum, a Python loop of single ``mj_step`` calls as the yardstick.

    pytest tests/benchmarks --benchmark-enable --benchmark-only
"""

import mujoco
import numpy as np
import pytest

from symoden_bench import systems, tasks

N_IC, N_CONTROLS, STEPS = 1024, 5, 19
TASK_OF = {"pendulum": "pendulum-embed", "cartpole": "cartpole", "acrobot": "acrobot",
           "cartpole-fa": "cartpole-fa", "acrobot-fa": "acrobot-fa"}


def _batch(task):
    rng = np.random.default_rng(0)
    q0, v0 = task.sample_initial(rng, N_IC)
    controls = np.array(task.controls[:N_CONTROLS])
    u = np.repeat(controls, N_IC, axis=0)
    return np.tile(q0, (N_CONTROLS, 1)), np.tile(v0, (N_CONTROLS, 1)), u


@pytest.mark.parametrize("name", systems.names())
def test_batched_rollout(benchmark, name):
    task = tasks.get(TASK_OF[name])
    q0, v0, u = _batch(task)
    benchmark.extra_info["rk4_steps"] = len(q0) * STEPS * task.sys.substeps(task.dt)
    q, v = benchmark.pedantic(task.sys.simulate, args=(q0, v0, u, STEPS, task.dt),
                              rounds=5, warmup_rounds=1)
    assert q.shape == (N_IC * N_CONTROLS, STEPS + 1, task.nq) and np.isfinite(v).all()


def test_python_step_loop_pendulum(benchmark):
    task = tasks.get("pendulum-embed")
    s = task.sys
    q0, v0, u = _batch(task)
    n = s.substeps(task.dt)
    model, d = s.model, mujoco.MjData(s.model)
    benchmark.extra_info["rk4_steps"] = len(q0) * STEPS * n

    def loop():
        out = np.empty((len(q0), STEPS + 1, 1))
        for b in range(len(q0)):
            mujoco.mj_resetData(model, d)
            d.qpos[:], d.qvel[:], d.ctrl[:] = q0[b], v0[b], u[b]
            out[b, 0] = d.qpos
            for k in range(STEPS):
                for _ in range(n):
                    mujoco.mj_step(model, d)
                out[b, k + 1] = d.qpos
        return out

    q = benchmark.pedantic(loop, rounds=2, warmup_rounds=0)
    np.testing.assert_array_equal(q, s.simulate(q0, v0, u, STEPS, task.dt)[0])
