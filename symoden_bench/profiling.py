"""Where a training update's time goes: every ATen operation of a call timed as it runs (a
``TorchDispatchMode``; on the CPU each operation is synchronous, so its wall time is its cost),
grouped by kind and set against the call's wall time.

    >>> from symoden_bench import profiling
    >>> p = profiling.profile_update("pendulum-embed")
    >>> print(p.table())

Unlike ``torch.profiler``, which on this project's CPU inflated the cost of memory-bound
operations 2-4x (a 1088 x 300 ``tanh_backward``: 322 us under it, 98 us timed this way, 42 us
alone with its operands in cache), the only overhead here is a Python call around each
operation, counted apart (``timed_s``) and kept out of the per-operation times.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
from torch.utils._python_dispatch import TorchDispatchMode

# a matrix product is "wide" when both sides of its weight-like operand are at least this (the
# hidden-to-hidden layers), and a tensor "large" from this many elements (a batch of 1088
# windows by 16 features): the operations whose cost is memory traffic rather than dispatch
WIDE = 16
LARGE = 16384
_MATMULS = {"mm", "addmm", "bmm", "baddbmm", "matmul"}


@dataclass
class OpTimes:
    """Per operation (name, input shapes): [calls, seconds], summed over ``repeats`` calls of a
    function; ``wall_s``: one untimed call's wall time (the fastest of ``repeats``)."""

    ops: dict = field(default_factory=dict)
    repeats: int = 1
    wall_s: float = 0.0
    timed_s: float = 0.0
    title: str = ""

    def kind(self, key) -> str:
        """The kind of an operation: wide or thin matrix product, large or small other."""
        name, shapes = key
        mats = [s for s in shapes if len(s) >= 2]
        if name in _MATMULS and len(mats) >= 2:
            m, k, n = _mnk(mats[-2], mats[-1])
            return "wide matmul" if min(k, n) >= WIDE and min(m, k, n) >= WIDE else "thin matmul"
        if any(_numel(s) >= LARGE for s in shapes):
            return "large other (elementwise, casts, sums)"
        return "small other (and views)"

    def flops(self, key) -> int:
        name, shapes = key
        mats = [s for s in shapes if len(s) >= 2]
        if name not in _MATMULS or len(mats) < 2:
            return 0
        m, k, n = _mnk(mats[-2], mats[-1])
        batch = _numel(mats[-2][:-2])
        return 2 * batch * m * k * n

    def by_kind(self) -> dict:
        """kind -> (calls, seconds, flops), per call of the function."""
        out = {}
        for key, (n, s) in self.ops.items():
            c = out.setdefault(self.kind(key), [0, 0.0, 0])
            c[0] += n / self.repeats
            c[1] += s / self.repeats
            c[2] += self.flops(key) * n / self.repeats
        return {k: tuple(v) for k, v in sorted(out.items(), key=lambda kv: -kv[1][1])}

    @property
    def op_s(self) -> float:
        """Seconds inside operations, per call."""
        return sum(s for _, s in self.ops.values()) / self.repeats

    def table(self, top: int = 12) -> str:
        """A readable breakdown: by kind, then the ``top`` operations by time."""
        wall = self.wall_s
        lines = [self.title, f"wall time {wall * 1e3:.1f} ms per call (untimed); inside "
                 f"operations {self.op_s * 1e3:.1f} ms (timed run)", "",
                 f"  {'kind':<42}{'calls':>7}{'ms':>9}{'share':>8}   achieved"]
        for kind, (n, s, fl) in self.by_kind().items():
            rate = f"{fl / s / 1e9:7.0f} GFLOP/s" if fl and s else ""
            lines.append(f"  {kind:<42}{n:7.0f}{s * 1e3:9.1f}{100 * s / wall:7.0f}%   {rate}")
        rest = max(wall - self.op_s, 0.0)     # two different runs: a few % of noise either way
        lines.append(f"  {'outside operations (wall - operations)':<42}{'':>7}{rest * 1e3:9.1f}"
                     f"{100 * rest / wall:7.0f}%   Python, autograd engine")
        lines += ["", f"  {'operation':<30}{'input shapes':<44}{'calls':>6}{'ms':>8}{'us/call':>9}"]
        ranked = sorted(self.ops.items(), key=lambda kv: -kv[1][1])[:top]
        for (name, shapes), (n, s) in ranked:
            shp = ", ".join("x".join(map(str, sh)) for sh in shapes if sh)
            lines.append(f"  {name:<30}{shp[:43]:<44}{n / self.repeats:6.0f}"
                         f"{s / self.repeats * 1e3:8.2f}{s / n * 1e6:9.0f}")
        return "\n".join(lines)


def _numel(shape) -> int:
    out = 1
    for d in shape:
        out *= d
    return out


def _mnk(a, b):
    """(m, k, n) of a product of operands shaped (..., m, k) and (..., k, n)."""
    return a[-2], a[-1], b[-1]


class _Timer(TorchDispatchMode):
    def __init__(self, ops: dict):
        super().__init__()
        self.ops = ops

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        t = time.perf_counter()
        out = func(*args, **(kwargs or {}))
        dt = time.perf_counter() - t
        name = func.overloadpacket.__name__
        shapes = tuple(tuple(a.shape) for a in args if isinstance(a, torch.Tensor))
        entry = self.ops.setdefault((name, shapes), [0, 0.0])
        entry[0] += 1
        entry[1] += dt
        return out


def op_times(fn, repeats: int = 3, warmup: int = 2, title: str = "") -> OpTimes:
    """Time every operation of ``fn()`` (CPU), over ``repeats`` calls after ``warmup``; the wall
    time is the fastest of ``repeats`` untimed calls."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    for _ in range(warmup):
        fn()
    walls = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t)
    result = OpTimes(repeats=repeats, wall_s=min(walls), title=title)
    t = time.perf_counter()
    with _Timer(result.ops):
        for _ in range(repeats):
            fn()
    result.timed_s = (time.perf_counter() - t) / repeats
    return result


def profile_update(task_name: str, family: str = "symoden", precision: str = "float32",
                   repeats: int = 3, threads: int | None = None) -> OpTimes:
    """`op_times` of one training update (`symoden_bench.train.group_update`) at the paper's
    settings, on ``threads`` torch threads (default: torch's)."""
    from symoden_bench import models, tasks
    from symoden_bench.train import group_update

    if not models.supports(family, tasks.get(task_name)):
        raise ValueError(f"model family {family!r} does not support task {task_name!r}")
    if threads:
        torch.set_num_threads(threads)
    update, model, (x0, target, _), task = group_update(task_name, family, precision)
    what = (f"{len(x0)} windows x tau {target.shape[1]}" if type(model).fits == "trajectory"
            else f"{len(x0)} derivative points")
    title = (f"one training update: {family} on {task.name}, {what}, {precision}, "
             f"{torch.get_num_threads()} threads")
    return op_times(update, repeats=repeats, title=title)
