"""Time to the paper's task 2 SymODEN test error (0.052 per trajectory), the fast path against
the reference method, training from the same initial weights on the same data (64 initial
conditions, tau = 3, one Adam update per control group, float32):

- ``fast-paper``: our training at the paper's settings (constant lr 1e-3);
- ``fast-tuned``: lr 5e-3 with the cosine schedule (``schedule = "cosine"``) over the 1000
  epochs; ``fast-tuned-bf16`` the same in mixed precision (``dtype = "bfloat16"``), and
  ``fast-tuned-bf16-compiled`` also through ``torch.compile`` (its compilation counted);
- ``reference``: the paper's public code's method (`reference.py`: create_graph, n^2 autograd
  calls, torchdiffeq's adjoint RK4) at the paper's settings, capped at its 1000 epochs.

The test error is measured every 5 epochs; a run stops at the first measurement at or below the
target. Minutes to an hour each on a CPU: marked slow, outside CI.

    pytest tests/benchmarks/test_bench_convergence.py -m slow --benchmark-enable --benchmark-only
"""

import time

import pytest
import torch

from symoden_bench import data, metrics, models, tasks
from symoden_bench.train import TrainConfig, train, training_batches
from tests.benchmarks.reference import ReferenceField, reference_loss

TARGET = 0.052
EVERY = 5
EPOCHS = 1000


def _test_error(model, ds):
    with torch.no_grad():
        return metrics.split_error(model, ds.test, ds.task.dt)[0]["mean"]


FAST = {"fast-paper": {}, "fast-tuned": {"lr": 5e-3, "schedule": "cosine"},
        "fast-tuned-bf16": {"lr": 5e-3, "schedule": "cosine", "dtype": "bfloat16"},
        "fast-tuned-bf16-compiled": {"lr": 5e-3, "schedule": "cosine", "dtype": "bfloat16",
                                     "compile": True}}


def _fast(settings, tmp_path, ds):
    config = TrainConfig(task="pendulum-embed", model="symoden", epochs=EPOCHS, **settings)
    state = {"eval_s": 0.0, "error": None, "epoch": None}

    def check(epoch, model, history):
        if epoch % EVERY:
            return False
        t0 = time.perf_counter()
        state["error"], state["epoch"] = _test_error(model, ds), epoch
        state["eval_s"] += time.perf_counter() - t0
        return state["error"] <= TARGET
    run = train(config, tmp_path, progress=False, dataset=ds, on_epoch=check)
    return state, run.history["wall_s"][-1] - state["eval_s"]


def _reference(ds):
    task = ds.task
    c = TrainConfig(task="pendulum-embed", model="symoden").resolved()
    torch.manual_seed(c.seed)
    model = models.build("symoden", task)
    field = ReferenceField(model)
    x0, target, u, group = (torch.as_tensor(a) for a in training_batches(c, ds))
    x0, target, u = x0.float(), target.float(), u.float()
    opt = torch.optim.Adam(model.parameters(), lr=c.lr, weight_decay=c.weight_decay)
    gen = torch.Generator().manual_seed(c.seed)
    groups = torch.unique(group)
    state, train_s = {"error": None, "epoch": None}, 0.0
    for epoch in range(1, EPOCHS + 1):
        t0 = time.perf_counter()
        for g in groups[torch.randperm(len(groups), generator=gen)]:
            idx = torch.nonzero(group == g).squeeze(-1)
            loss = reference_loss(field, x0[idx], target[idx], u[idx], task.dt)
            opt.zero_grad()
            loss.backward()
            opt.step()
        train_s += time.perf_counter() - t0
        if epoch % EVERY == 0:
            state["error"], state["epoch"] = _test_error(model, ds), epoch
            if state["error"] <= TARGET:
                break
    return state, train_s


@pytest.mark.slow
@pytest.mark.parametrize("method", [*FAST, "reference"])
def test_time_to_paper_test_error(benchmark, method, tmp_path):
    ds = data.load(tasks.get("pendulum-embed"), 64)
    out = {}

    def run():
        if method == "reference":
            out["state"], out["train_s"] = _reference(ds)
        else:
            out["state"], out["train_s"] = _fast(FAST[method], tmp_path, ds)
    benchmark.group = "time to the paper's task 2 SymODEN test error (0.052)"
    benchmark.pedantic(run, rounds=1, iterations=1)
    s = out["state"]
    benchmark.extra_info.update(reached=s["error"] <= TARGET, epochs=s["epoch"],
                                test_error=s["error"], train_s=out["train_s"],
                                threads=torch.get_num_threads())
    assert s["error"] is not None
