"""Training throughput of SymODEN, the fast path against the reference method (`reference.py`,
the paper's public code's way), on tasks 2 and 3 at the paper's settings: one Adam update over one
control group's windows (1088 windows of tau = 3). In one run, so that their ratio is fair: the
table's parentheses give each row's time relative to the fastest of its group.

    pytest tests/benchmarks/test_bench_training.py --benchmark-enable --benchmark-only

Fast-path variants: ``fast`` (float32), ``fast-bf16`` (mixed precision: the hidden layers'
matrix products in bfloat16, as ``TrainConfig(dtype="bfloat16")``), and both through
``torch.compile`` (``-compiled``, as ``compile=True``; slow-marked, since each compiles for 15-30
s in its warm-up round; ``symoden-bench bench`` runs them).

``extra_info``: window-steps per update (windows x tau), the loss, the peak resident memory, and
the FLOPs of one update (counted by torch's FlopCounterMode on the fast path; the reference
computes the same function with more work, so the same count gives its useful FLOP/s). The
matrix-multiply benchmarks measure what this machine's BLAS reaches at the layers' shapes, in
float32 and bfloat16, in the same run: the distance of a training step to the hardware.

The equivalence test (fast path and reference give the same loss and gradient for the same
weights and data, float64) runs in the default test suite.
"""

import resource

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from symoden_bench.models.layers import set_compute_dtype
from symoden_bench.train import group_update, loss_fn
from tests.benchmarks.reference import ReferenceField, reference_loss

TASKS = ("pendulum-embed", "cartpole")
# compiling takes 15-30 s per model: those two are slow-marked, run by `symoden-bench bench`
METHODS = ("fast", "fast-bf16", pytest.param("fast-compiled", marks=pytest.mark.slow),
           pytest.param("fast-bf16-compiled", marks=pytest.mark.slow), "reference",
           "reference-no-adjoint")


def _group(name, dtype, group=1):
    """A fresh SymODEN (seed 0, the paper's widths) and one control group's windows."""
    _, model, (x0, target, u), task = group_update(name, "symoden", group=group, dtype=dtype)
    return task, model, x0, target, u


def _fit_model(method, model):
    """The model the loss runs, as `train` makes it: mixed precision for ``-bf16`` methods
    (TrainConfig(dtype="bfloat16")), torch.compile for ``-compiled`` (compile=True)."""
    set_compute_dtype(model, torch.bfloat16 if "bf16" in method else None)
    return torch.compile(model, dynamic=False) if method.endswith("compiled") else model


def _loss(method, task, fit_model, x0, target, u):
    if method.startswith("fast"):
        return loss_fn(fit_model, x0, target, u, task.dt, "rk4", "trajectory")
    return reference_loss(ReferenceField(fit_model), x0, target, u, task.dt,
                          adjoint=method == "reference")


def _flat_grad(model):
    return torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).flatten()
                      for p in model.parameters()])


@pytest.mark.parametrize("name", TASKS)
def test_fast_path_is_the_reference(name):
    """Same loss and gradient, float64, to 1e-6 relative (round-off: ~1e-15 is seen); the
    reference's own solver here is classic RK4 without the adjoint."""
    task, model, x0, target, u = _group(name, torch.float64)
    out = {}
    for method in ("fast", "reference-no-adjoint"):
        model.zero_grad()
        loss = _loss(method, task, model, x0, target, u)
        loss.backward()
        out[method] = loss.item(), _flat_grad(model)
    (l1, g1), (l2, g2) = out["fast"], out["reference-no-adjoint"]
    assert abs(l1 - l2) <= 1e-6 * abs(l2)
    assert (g1 - g2).norm() <= 1e-6 * g2.norm()
    assert g2.norm() > 0


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", TASKS)
def test_training_update(benchmark, name, method):
    task, model, x0, target, u = _group(name, torch.float32)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    fit_model = _fit_model(method, model)

    def update():
        loss = _loss(method, task, fit_model, x0, target, u)
        opt.zero_grad()
        loss.backward()
        opt.step()
        return loss.item()
    benchmark.group = f"training update, SymODEN, {name}"
    loss = benchmark.pedantic(update, rounds=3, warmup_rounds=1)
    benchmark.extra_info.update(
        window_steps=len(x0) * target.shape[1], loss=loss, threads=torch.get_num_threads(),
        flops=_update_flops(name), matmul=MATMUL_OF[name], peak_rss_MiB=_peak_rss_MiB())
    assert loss == loss


def _peak_rss_MiB() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _update_flops(name) -> int:
    """FLOPs of one fast-path update (forward and backward) on one control group."""
    task, model, x0, target, u = _group(name, torch.float32)
    with FlopCounterMode(display=False) as counter:
        _loss("fast", task, model, x0, target, u).backward()
    return counter.get_total_flops()


# (rows, inner, outer): one control group's windows through the widest hidden layers
MATMUL_SHAPES = [(1088, 300, 300), (1088, 400, 400), (5440, 800, 800)]
MATMUL_OF = {"pendulum-embed": "1088x300x300", "cartpole": "1088x400x400"}


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
@pytest.mark.parametrize("shape", MATMUL_SHAPES, ids=lambda s: "x".join(map(str, s)))
def test_matmul(benchmark, shape, dtype):
    m, k, n = shape
    dt = getattr(torch, dtype)
    a, b = torch.randn(m, k, dtype=dt), torch.randn(k, n, dtype=dt)
    benchmark.group = "matrix multiply (the machine's limit)"
    out = benchmark.pedantic(lambda: a @ b, rounds=20, iterations=5, warmup_rounds=2)
    benchmark.extra_info.update(flops=2 * m * k * n, threads=torch.get_num_threads())
    assert out.shape == (m, n)
