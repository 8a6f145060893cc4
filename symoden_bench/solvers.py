"""ODE solvers for torch, callable like ``torchdiffeq.odeint``.

torchdiffeq's ``method="rk4"`` is Kutta's 3/8 rule, not the classic RK4 that MuJoCo integrates
with: over 40 steps of 0.05 s the two differ by ~2e-4, far above the benchmark's ground-truth
precision. `odeint` here is a drop-in for ``torchdiffeq.odeint`` whose fixed-grid methods are our
own (plain autograd through the steps, no adjoint) and which hands every other method (``dopri5``,
...) to torchdiffeq unchanged.

| method      | order | properties                                                          |
|-------------|-------|---------------------------------------------------------------------|
| ``rk4``     | 4     | Classic Runge-Kutta (1/6, 1/3, 1/3, 1/6). Fixed step. MuJoCo's RK4. |
| ``rk38``    | 4     | Kutta's 3/8 rule. Fixed step. torchdiffeq's ``rk4``.                |
| ``midpoint``| 2     | Explicit midpoint. Fixed step.                                      |
| ``euler``   | 1     | Forward Euler. Fixed step.                                          |
| others      |       | torchdiffeq's (``dopri5``, ``bosh3``, ...), adaptive or fixed.      |
"""

from __future__ import annotations

import math
from typing import Callable

import torch

Func = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def rk4_step(func: Func, t, h, y):
    """One classic RK4 step of size h from (t, y)."""
    k1 = func(t, y)
    k2 = func(t + h / 2, y + (h / 2) * k1)
    k3 = func(t + h / 2, y + (h / 2) * k2)
    k4 = func(t + h, y + h * k3)
    return y + (h / 6) * (k1 + 2 * (k2 + k3) + k4)


def rk38_step(func: Func, t, h, y):
    """One step of Kutta's 3/8 rule."""
    k1 = func(t, y)
    k2 = func(t + h / 3, y + (h / 3) * k1)
    k3 = func(t + 2 * h / 3, y + h * (k2 - k1 / 3))
    k4 = func(t + h, y + h * (k1 - k2 + k3))
    return y + (h / 8) * (k1 + 3 * (k2 + k3) + k4)


def midpoint_step(func: Func, t, h, y):
    return y + h * func(t + h / 2, y + (h / 2) * func(t, y))


def euler_step(func: Func, t, h, y):
    return y + h * func(t, y)


FIXED_STEP = {"rk4": rk4_step, "rk38": rk38_step, "midpoint": midpoint_step, "euler": euler_step}

ADAPTIVE = ("dopri5", "bosh3", "adaptive_heun", "dopri8")
"""torchdiffeq's adaptive methods a training run may name (`TrainConfig.solver`, beside
`FIXED_STEP`)."""


def odeint(func: Func, y0: torch.Tensor, t: torch.Tensor, *, method: str = "rk4",
           options: dict | None = None, **kwargs) -> torch.Tensor:
    """Solve dy/dt = func(t, y) from y(t[0]) = y0; returns y at every t, shape (len(t), *y0.shape)
    (time first, as torchdiffeq).

    Fixed-step methods take ``options={"step_size": h}`` (each interval of ``t`` split into
    ceil(interval / h) equal steps) or ``{"substeps": n}``; by default one step per interval.
    Other methods and keyword arguments (``rtol``, ``atol``, ...) go to ``torchdiffeq.odeint``.
    """
    if method not in FIXED_STEP:
        import importlib

        import torchdiffeq

        their = importlib.import_module("torchdiffeq._impl.odeint").SOLVERS
        known = sorted(set(FIXED_STEP) | set(their))
        if method not in known:
            raise ValueError(f"unknown ODE method {method!r}; known methods: {', '.join(known)}")
        return torchdiffeq.odeint(func, y0, t, method=method, options=options, **kwargs)
    if kwargs:
        raise TypeError(f"fixed-step method {method!r} takes no {', '.join(kwargs)}")
    options = dict(options or {})
    step_size, substeps = options.pop("step_size", None), options.pop("substeps", None)
    if options:
        raise TypeError(f"unknown options for {method!r}: {', '.join(options)}")
    if t.ndim != 1 or len(t) < 1:
        raise ValueError(f"t must be a 1-d tensor of at least one time, got shape {tuple(t.shape)}")
    step = FIXED_STEP[method]
    t = t.to(y0.dtype)
    ys, y = [y0], y0
    for t0, t1 in zip(t[:-1], t[1:]):
        if substeps is not None:
            n = int(substeps)
        elif step_size is not None:
            # a hair below the ratio, so that float round-off never adds a step
            n = max(1, math.ceil(abs(float(t1 - t0)) / step_size - 1e-9))
        else:
            n = 1
        h = (t1 - t0) / n
        for k in range(n):
            y = step(func, t0 + k * h, h, y)
        ys.append(y)
    return torch.stack(ys)
