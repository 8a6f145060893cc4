"""Sampling-based model-predictive control (MPPI, Williams et al. 2017, "Information theoretic MPC
for model-based reinforcement learning", ICRA) through any model's field, naive and geometric
included: batched torch rollouts of dx/dt = f(x, u) in the task's observation coordinates with
the project's classic RK4 (`symoden_bench.solvers.rk4_step`, one step per control interval dt).

Every replan (each REPLAN control steps), for each of the batch's N states: SAMPLES sequences of
HORIZON controls, the current plan plus Gaussian noise (sigma = NOISE * u_max; sample 0 is the
plan itself), clipped to +-u_max; each rolled out through the model, scored by the cost below,
and averaged with weights exp(-(S - S_min) / lambda), lambda = TEMPERATURE * (median S - S_min);
ITERATIONS such rounds per replan, the noise halved each round. The first REPLAN controls are
applied, the rest shifted on as the next plan's start.

Cost per step, from the observation x (never the true state): W_UP * (1 - cos of each link's
tilt from upright) + W_V * |v|^2 + W_X * x_cart^2 + W_U * |u / u_max|^2, the last step weighted
TERMINAL times; a cart beyond 0.9 of its range costs W_RANGE per step; a non-finite rollout (a
learned model blowing up) costs +inf.

`MPPICatch` (the control benchmark's ``mppi-lqr``) hands a state to the LQR catch of
`symoden_bench.closedloop.swingup`, from the same model, once it is near upright, and replans
only the states not caught.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from symoden_bench.closedloop.model import ControlModel
from symoden_bench.closedloop.swingup import CATCH, LEAVE, Catch
from symoden_bench.envs.cartpole import CART_LIMIT
from symoden_bench.solvers import rk4_step

SIZES = {
    # tuned once on the true model (with the LQR catch, `MPPICatch`), then frozen for every family
    "pendulum": {"samples": 64, "horizon": 20, "replan": 2, "iterations": 1},
    "cartpole": {"samples": 32, "horizon": 25, "replan": 2, "iterations": 1},
    "acrobot": {"samples": 128, "horizon": 40, "replan": 4, "iterations": 1},
}
"""Per domain: samples per state, horizon (control steps of dt), replanning interval (control
steps), MPPI rounds per replan. How they were chosen, and what each costs: docs/control.md,
"MPPI sizes"."""

NOISE = 0.5
"""Sampling standard deviation, as a fraction of u_max."""
TEMPERATURE = 0.1
"""lambda as a fraction of the spread (median - min) of the sampled costs."""
W_UP, W_V, W_X, W_U, TERMINAL, W_RANGE = 1.0, 0.01, 0.1, 0.01, 10.0, 100.0
"""Cost weights (see the module docstring); per step of dt."""
THREADS = 1
"""torch intra-op threads during a replan (restored after): at these batch sizes more threads
cost more than they give on a shared machine (measured: 0.25 ms per true-pendulum field call of
1024 states on one thread, 23 ms on two beside a training campaign)."""


def stage_cost(domain: str, x, u_rel):
    """Cost (..., ) of observations x (..., obs_dim) under u / u_max (..., nu)."""
    if domain == "pendulum":
        up = 1.0 + x[..., 0]                              # cos q = -1 upright
        v, cart = x[..., 2:], None
    elif domain == "cartpole":
        up = 1.0 - x[..., 1]
        v, cart = x[..., 3:], x[..., 0]
    elif domain == "acrobot":
        c1, c2, s1, s2 = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        up = (1.0 + c1) + (1.0 + c1 * c2 - s1 * s2)        # both links' world angles
        v, cart = x[..., 4:], None
    else:
        raise ValueError(f"no MPC cost for domain {domain!r}")
    c = W_UP * up + W_V * (v ** 2).sum(-1) + W_U * (u_rel ** 2).sum(-1)
    if cart is not None:
        c = c + W_X * cart ** 2 + W_RANGE * (cart.abs() > 0.9 * CART_LIMIT)
    return c


class MPPI:
    """MPPI through ``cm``'s field in observation coordinates, frozen SIZES of its domain;
    actions within +-u_max (N or N m). ``seed``: the sampling noise's generator; ``dtype``: of
    the rollouts (float32 halves a learned model's cost: 1.8 against 4.0 ms per 256-state call
    of the pendulum's SymODEN, measured on one shared core). Stateful per
    episode (the batch's plans): call `reset(n)` first."""

    name = "mppi"
    needs = ("field",)

    def __init__(self, cm: ControlModel, u_max, seed: int = 0, dtype=torch.float64, **sizes):
        cm.require(self.needs, "MPPI")
        unknown = sorted(set(sizes) - set(SIZES[cm.domain]))
        if unknown:
            raise ValueError(f"unknown MPPI size(s) {', '.join(unknown)}; known: "
                             f"{', '.join(SIZES[cm.domain])}")
        self.cm, self.domain, self.dtype = cm, cm.domain, dtype
        self.sizes = {**SIZES[cm.domain], **sizes}
        self.u_max = torch.tensor(np.broadcast_to(np.asarray(u_max, dtype=float), (cm.nu,)),
                                  dtype=dtype)
        self.gen = torch.Generator().manual_seed(seed)
        self.dt = cm.dt
        self.plan = None
        self.k = 0

    def reset(self, n: int) -> None:
        self.plan = torch.zeros(n, self.sizes["horizon"], self.cm.nu, dtype=self.dtype)
        self.k = 0

    @torch.no_grad()
    def rollout_cost(self, x0, U):
        """Costs (N, K) of control sequences U (N, K, H, nu) from observations x0 (N, obs_dim)."""
        N, K, H, nu = U.shape
        x = x0[:, None].expand(N, K, x0.shape[-1]).reshape(N * K, -1)
        Uf = U.reshape(N * K, H, nu)
        S = torch.zeros(N * K, dtype=x0.dtype)
        for h in range(H):
            u_h = Uf[:, h]                                # held over the step (zero-order hold)
            x = rk4_step(lambda t, x_, u_h=u_h: self.cm.field_x(x_, u_h), 0.0, self.dt, x)
            w = TERMINAL if h == H - 1 else 1.0
            S = S + w * stage_cost(self.domain, x, u_h / self.u_max)
        S = torch.where(torch.isfinite(S), S, torch.full_like(S, math.inf))
        return S.reshape(N, K)

    @torch.no_grad()
    def replan(self, x0, plan):
        """The plan (n, H, nu) updated from observations x0 (n, obs_dim)."""
        threads = torch.get_num_threads()
        torch.set_num_threads(THREADS)
        try:
            return self._replan(x0, plan)
        finally:
            torch.set_num_threads(threads)

    def _replan(self, x0, plan):
        N, H, nu = plan.shape
        K = self.sizes["samples"]
        sigma = NOISE * self.u_max
        for _ in range(self.sizes["iterations"]):
            eps = torch.randn(N, K, H, nu, generator=self.gen, dtype=self.dtype) * sigma
            eps[:, 0] = 0.0
            U = torch.maximum(torch.minimum(plan[:, None] + eps, self.u_max), -self.u_max)
            S = self.rollout_cost(x0, U)
            S_min = S.min(1, keepdim=True).values
            finite = torch.isfinite(S_min[:, 0])
            median = S.nan_to_num(posinf=0.0).median(1, keepdim=True).values
            spread = (median - S_min).clamp_min(1e-9)
            w = torch.exp(-(S - S_min) / (TEMPERATURE * spread))
            w = torch.where(torch.isfinite(S), w, torch.zeros_like(w))
            w = w / w.sum(1, keepdim=True).clamp_min(1e-300)
            new = (w[..., None, None] * U).sum(1)
            plan = torch.where(finite[:, None, None], new, plan)
            sigma = sigma / 2
        return plan

    def act(self, x, rows):
        """u (N, nu) at observations x (N, obs_dim), replanning (every REPLAN calls) the rows
        ``rows`` (bool (N,)) only: the others' plans are shifted on unchanged."""
        x = torch.as_tensor(np.asarray(x, dtype=np.float64)).to(self.dtype)
        if self.plan is None or self.plan.shape[0] != x.shape[0]:
            self.reset(x.shape[0])
        r = self.sizes["replan"]
        if self.k % r == 0:
            if self.k:
                self.plan = torch.cat([self.plan[:, r:], self.plan[:, -1:].expand(-1, r, -1)], 1)
            # a state already non-finite keeps its plan; the runner fails it on its own
            idx = torch.nonzero(torch.isfinite(x).all(-1) & torch.as_tensor(rows))[:, 0]
            if len(idx):
                self.plan[idx] = self.replan(x[idx], self.plan[idx])
        u = self.plan[:, self.k % r]
        self.k += 1
        return u.double().numpy().copy()

    def __call__(self, x):
        """u (N, nu) at observations x (N, obs_dim)."""
        return self.act(x, np.ones(len(x), dtype=bool))


class MPPICatch(Catch):
    """MPPI (`MPPI`, through the same model) far from upright, the LQR catch of
    `symoden_bench.closedloop.swingup` near it; replans only the states not caught. Needs
    only the field, so it runs from every family."""

    name = "mppi-lqr"
    needs = ("field",)

    def __init__(self, cm: ControlModel, u_max, seed: int = 0, dtype=torch.float64,
                 catch: float = CATCH, leave: float = LEAVE, lqr: dict | None = None, **sizes):
        cm.require(self.needs, "MPPI + LQR")
        super().__init__(cm, u_max, MPPI(cm, u_max, seed=seed, dtype=dtype, **sizes), catch,
                         leave, lqr)
