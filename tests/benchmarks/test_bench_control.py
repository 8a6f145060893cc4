"""Control and video speed: off-screen frames per second (320 x 240 and 640 x 480, shadows off,
the backend of MUJOCO_GL) and one closed-loop control step (controller + one dt of MuJoCo RK4).

    pytest tests/benchmarks/test_bench_control.py --benchmark-enable --benchmark-only
"""

import numpy as np
import pytest

from symoden_bench import control, render, systems, tasks

N_FRAMES = 50


@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
@pytest.mark.parametrize("name", ["pendulum", "cartpole", "acrobot"])
def test_render_frames(benchmark, name, size):
    s = systems.load(name)
    q = np.linspace(0, 3, N_FRAMES)[:, None] * np.ones((1, s.nq))
    benchmark.extra_info["frames"] = N_FRAMES
    out = benchmark.pedantic(render.frames, args=(s, q), kwargs=dict(width=size[0],
                             height=size[1]), rounds=3, warmup_rounds=1)
    assert out.shape == (N_FRAMES, size[1], size[0], 3)


@pytest.mark.parametrize("scenario", sorted(control.SCENARIOS))
def test_closed_loop_step(benchmark, scenario):
    s = control.SCENARIOS[scenario]
    task = tasks.get(s.task)
    c = control.analytic_controller(task.sys, **s.law)
    q, v = np.array([s.q0]) + 0.3, np.array([s.v0])

    def step():
        u = c(q, v)
        return task.sys.simulate(q, v, u, 1, task.dt)
    qs, _ = benchmark.pedantic(step, rounds=50, warmup_rounds=2)
    assert np.isfinite(qs).all()
