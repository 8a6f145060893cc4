"""Model speed per family on tasks 2 and 3, the paper's widths: one vector-field evaluation and
one training step on one control group's windows (1088, tau = 3, classic RK4), and one evaluation
rollout of the test set (320 trajectories x 19 steps).

    pytest tests/benchmarks/test_bench_models.py --benchmark-enable --benchmark-only
"""

import pytest
import torch

from symoden_bench import data, metrics, models, tasks
from symoden_bench.train import TrainConfig, loss_fn, training_batches

CASES = [(f, t) for t in ("pendulum-embed", "cartpole") for f in models.names()
         if models.supports(f, tasks.get(t))]


def _setup(family, name):
    task = tasks.get(name)
    ds = data.load(task, n_train=64)
    torch.manual_seed(0)
    model = models.build(family, task)
    x0, target, u, group = (torch.as_tensor(a) for a in
                            training_batches(TrainConfig(task=name, model=family).resolved(), ds))
    idx = torch.nonzero(group == 0).squeeze(-1)
    return task, ds, model, x0[idx].float(), target[idx].float(), u[idx].float()


@pytest.mark.parametrize("family, name", CASES)
def test_vector_field(benchmark, family, name):
    task, _, model, x0, _, u = _setup(family, name)
    out = benchmark.pedantic(lambda: model(x0, u), rounds=10, warmup_rounds=1)
    assert out.shape == x0.shape


@pytest.mark.parametrize("family, name", CASES)
def test_training_step(benchmark, family, name):
    task, _, model, x0, target, u = _setup(family, name)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step():
        loss = loss_fn(model, x0, target, u, task.dt, "rk4", type(model).fits)
        opt.zero_grad()
        loss.backward()
        opt.step()
        return loss.item()
    benchmark.extra_info["windows"] = len(x0)
    assert torch.isfinite(torch.tensor(benchmark.pedantic(step, rounds=3, warmup_rounds=1)))


@pytest.mark.parametrize("family, name", CASES)
def test_evaluation_rollout(benchmark, family, name):
    task, ds, model, *_ = _setup(family, name)
    stats = benchmark.pedantic(lambda: metrics.split_error(model, ds.test, task.dt)[0],
                               rounds=2, warmup_rounds=0)
    assert stats["n"] == len(ds.test.x)
