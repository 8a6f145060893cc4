"""Control and video speed: off-screen frames per second (320 x 240 and 640 x 480, shadows off,
the backend of MUJOCO_GL) and one closed-loop control step (controller + one dt of MuJoCo RK4).

    pytest tests/benchmarks/test_bench_control.py --benchmark-enable --benchmark-only
"""

import numpy as np
import pytest

from symoden_bench import render, systems, tasks
from symoden_bench.closedloop import scenarios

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


@pytest.mark.parametrize("scenario", scenarios.tagged("paper"))
def test_closed_loop_step(benchmark, scenario):
    from symoden_bench.closedloop import ControlModel, EnergyShaping
    s = scenarios.get(scenario)
    task = tasks.get(s.model_task)
    c = EnergyShaping(ControlModel.truth(s.domain), **s.law)
    q = np.array([s.options["q0"]]) + 0.3
    v = np.zeros_like(q)

    def step():
        u = c.control(q, v)
        return task.sys.simulate(q, v, u, 1, task.dt)
    qs, _ = benchmark.pedantic(step, rounds=50, warmup_rounds=2)
    assert np.isfinite(qs).all()


MPC_FAMILIES = ("truth", "naive", "geometric", "unstructured", "symoden")
MPC_CASES = [pytest.param(d, f, id=f"{d}-{f}",
                          # seconds per call: in the default suite only where they are cheap
                          marks=pytest.mark.slow if d != "pendulum" and f != "truth" else ())
             for d in ("pendulum", "cartpole", "acrobot") for f in MPC_FAMILIES]


@pytest.mark.parametrize("domain, family", MPC_CASES)
def test_mpc_control_step(benchmark, domain, family):
    """One MPPI replanning step (the frozen SIZES, float32 rollouts as the control benchmark
    runs them, one torch thread) for ONE state: what a single controlled system waits for each
    replan. Real time when the mean is below replan * dt (extra_info); the weights are fresh
    (the cost does not depend on them), the architecture the paper's."""
    import torch

    from symoden_bench.closedloop import MPPI, ControlModel, domain_task
    from symoden_bench.closedloop.cells import MPC_DTYPE
    from symoden_bench.models import build

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        task = tasks.get(domain_task(domain))
        cm = (ControlModel.truth(domain) if family == "truth"
              else ControlModel.learned(build(family, task), domain))
        ctrl = MPPI(cm, u_max=2.0 if domain == "pendulum" else 10.0, dtype=MPC_DTYPE)
        ctrl.reset(1)
        q = torch.as_tensor(cm.q_up[None]) * 0.5
        x = cm.observe(q, torch.zeros_like(q)).to(MPC_DTYPE)
        benchmark.extra_info.update(
            dt_s=task.dt, replan_every=ctrl.sizes["replan"], sizes=ctrl.sizes,
            real_time_budget_s=task.dt * ctrl.sizes["replan"])
        plan = benchmark.pedantic(ctrl.replan, args=(x, ctrl.plan), rounds=3, warmup_rounds=1)
    finally:
        torch.set_num_threads(threads)
    assert plan.shape == ctrl.plan.shape and torch.isfinite(plan).all()
