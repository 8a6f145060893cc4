"""The interface every model family implements, and the geometry of observations on R^n x T^m.

A model is a vector field ``f(x, u) -> dx/dt`` in observation coordinates (a ``torch.nn.Module``).
This module imports neither the SymODEN models nor ``baselines``; both build on it, and the
registry (`symoden_bench.models`) names both, importing each on first use.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import ClassVar

import torch
from torch import nn

from symoden_bench.models.layers import Linearized


class UnsupportedTask(ValueError):
    """A model family cannot be built for a task (e.g. it needs momenta the task does not give)."""


@dataclass(frozen=True)
class Geometry:
    """How an observation x splits on R^n x T^m.

    ``embed``: x = (y, v) with the position embedding y = (r, cos phi, sin phi), dim n + 2m, and
    the velocities v = (rdot, phidot), dim n + m. ``qp``: x = (q, p), the coordinates treated as
    translational (n = nq, m = 0; section 3.2 of the paper), p the momenta.
    """

    kind: str
    n: int
    m: int
    nu: int

    @classmethod
    def of(cls, task) -> "Geometry":
        s = task.sys
        if task.observation == "qp":
            return cls("qp", s.nq, 0, s.nu)
        if s.translational != tuple(range(len(s.translational))):
            raise UnsupportedTask(f"{task.name}: translational coordinates must come first")
        return cls("embed", len(s.translational), len(s.angles), s.nu)

    @property
    def dof(self) -> int:
        return self.n + self.m

    @property
    def dy(self) -> int:
        """Dimension of the position part y."""
        return self.n + 2 * self.m

    @property
    def obs_dim(self) -> int:
        return self.dy + self.dof

    def split(self, x):
        """(y, second half): positions (..., dy) and velocities or momenta (..., dof)."""
        return x[..., :self.dy], x[..., self.dy:]

    def y_rate(self, y, qdot):
        """dy/dt = (rdot, -sin phi * phidot, cos phi * phidot)."""
        n, m = self.n, self.m
        cos, sin, phidot = y[..., n:n + m], y[..., n + m:], qdot[..., n:]
        return torch.cat([qdot[..., :n], -sin * phidot, cos * phidot], dim=-1)

    def dq_from_dy(self, y, dH_dy):
        """dH/dq = (dH/dr, -sin phi * dH/dcos + cos phi * dH/dsin): the chain rule from y to q."""
        n, m = self.n, self.m
        cos, sin = y[..., n:n + m], y[..., n + m:]
        return torch.cat([dH_dy[..., :n], -sin * dH_dy[..., n:n + m] + cos * dH_dy[..., n + m:]],
                         dim=-1)

    def q_of(self, y):
        """Generalised coordinates q = (r, atan2(sin phi, cos phi)) of positions y."""
        n, m = self.n, self.m
        return torch.cat([y[..., :n], torch.atan2(y[..., n + m:], y[..., n:n + m])], dim=-1)


class VectorField(nn.Module):
    """A learned dynamics model: ``forward(x, u)`` with x (B, obs_dim), u (B, nu) -> dx/dt.

    Class attributes a family sets: ``family`` (its registry name), ``exposes`` (which of
    ``M_inv``, ``V``, ``g``, ``H`` it can evaluate, e.g. for control), ``kinds`` (observation kinds
    it supports), ``fits`` (``"trajectory"``: trained through the ODE solver on windows;
    ``"derivative"``: on finite-difference derivatives, as HNN), ``kinds_reason`` (why other kinds
    are unsupported, for the error), ``takes_u`` (False for a field with no input for u: no
    controller can act through it). ``arch`` holds the keyword
    arguments (widths) that rebuild it with the geometry.
    """

    family: ClassVar[str]
    exposes: ClassVar[frozenset[str]] = frozenset()
    kinds: ClassVar[frozenset[str]] = frozenset({"qp", "embed"})
    kinds_reason: ClassVar[str] = ""
    fits: ClassVar[str] = "trajectory"
    takes_u: ClassVar[bool] = True

    def __init__(self, geometry: Geometry, **arch):
        super().__init__()
        self.geometry = geometry
        self.arch = arch

    @classmethod
    def check_supports(cls, geometry: Geometry) -> None:
        """Raise `UnsupportedTask` where the family cannot model this geometry."""
        if geometry.kind not in cls.kinds:
            why = f" ({cls.kinds_reason})" if cls.kinds_reason else ""
            raise UnsupportedTask(f"model family {cls.family!r} needs {'/'.join(sorted(cls.kinds))} "
                                  f"observations, the task gives {geometry.kind!r}{why}")

    @classmethod
    def preset(cls, task) -> dict:
        """The paper's architecture (appendix A) for ``task``: keyword arguments of __init__."""
        raise NotImplementedError

    @property
    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters())

    task: str | None = None
    """The name of the task it was built for (`symoden_bench.models.build` sets it)."""

    def spec(self) -> dict:
        """What rebuilds this model (with `symoden_bench.models.build_from_spec`)."""
        spec = {"family": self.family, "geometry": asdict(self.geometry), "arch": self.arch}
        return {**spec, "task": self.task} if self.task else spec


def tracked(y: torch.Tensor) -> torch.Tensor:
    """y itself if autograd tracks it, else a leaf copy that it does (needed for input gradients)."""
    return y if y.requires_grad else y.detach().requires_grad_(True)


def input_grad(outputs, y, cotangents):
    """sum_k cotangent_k^T d output_k / dy, differentiable (create_graph); zeros for outputs that
    do not depend on y (a constant M^-1, say)."""
    pairs = [(o, c) for o, c in zip(outputs, cotangents) if o.requires_grad]
    if not pairs:
        return torch.zeros_like(y)
    outs, cots = zip(*pairs)
    g, = torch.autograd.grad(outs, y, cots, create_graph=True, allow_unused=True,
                             materialize_grads=True)
    return g


def directional_derivative(out: torch.Tensor, y: torch.Tensor, ydot: torch.Tensor):
    """d out / dt = (d out / dy) ydot for out = F(y) already computed, by the double-vjp trick
    (two backward calls, whatever the size of out), differentiable. out (B, ...), y, ydot (B, dy)."""
    if not out.requires_grad:
        return torch.zeros_like(out)
    w = torch.zeros_like(out, requires_grad=True)
    vjp = input_grad((out,), y, (w,))
    jvp, = torch.autograd.grad(vjp, w, ydot, create_graph=True)
    return jvp


def linearize(f, y: torch.Tensor) -> Linearized:
    """f at y with its input derivatives: in closed form where f knows them (`symoden_bench.models.layers`
    blocks), else by autograd with create_graph (any module, e.g. true physics plugged in)."""
    if hasattr(f, "linearize"):
        return f.linearize(y)
    with torch.enable_grad():
        y = tracked(y)
        out = f(y)

    def jvp(ydot):
        with torch.enable_grad():
            return directional_derivative(out, y, ydot)

    def vjp(cot):
        with torch.enable_grad():
            return input_grad((out,), y, (cot,))
    return Linearized(out, jvp, vjp)


class PhaseSpaceField(VectorField):
    """Skeleton of the families that work in phase space (q, p) through a learned M^-1(y).

    From x = (y, v) (embedded) it forms p = M(y) v with M = (M^-1)^-1, asks the family for
    (dq/dt, dp/dt) = `rates`, and maps them back: dy/dt from dq/dt, and
    dv/dt = d/dt(M^-1) p + M^-1 dp/dt (sections 3.3-3.4), where d/dt(M^-1) is one directional
    derivative of the M^-1 network along dy/dt. From x = (q, p) it returns (dq/dt, dp/dt).
    """

    M_inv_net: nn.Module | None

    def rates(self, y, p, u, M_inv: Linearized | None):
        """(dq/dt, dp/dt), each (B, dof), at positions y (B, dy), momenta p, controls u;
        ``M_inv`` the linearized M^-1 network at y (its ``out`` (B, dof, dof))."""
        raise NotImplementedError

    def forward(self, x, u):
        keep_graph = torch.is_grad_enabled()   # under no_grad (evaluation) return plain values
        out = self._forward(x, u)
        return out if keep_graph else out.detach()

    def _forward(self, x, u):
        G = self.geometry
        y, s = G.split(x)
        M = linearize(self.M_inv_net, y) if self.M_inv_net is not None else None
        p = s if G.kind == "qp" else _solve(M.out, s)
        qdot, pdot = self.rates(y, p, u, M)
        if G.kind == "qp":
            return torch.cat([qdot, pdot], dim=-1)
        ydot = G.y_rate(y, qdot)
        vdot = (M.jvp(ydot) @ p.unsqueeze(-1) + M.out @ pdot.unsqueeze(-1)).squeeze(-1)
        return torch.cat([ydot, vdot], dim=-1)

    def momentum(self, x):
        """p of observations x: x's second half (qp), or M(y) v (embed)."""
        y, s = self.geometry.split(x)
        if self.geometry.kind == "qp":
            return s
        return _solve(self.M_inv_net(y), s)


class VelocityField(VectorField):
    """Skeleton of the families that learn from velocities (the Lagrangian ones): x = (y, v) ->
    (dy/dt, dv/dt), dy/dt from the embedding's kinematics and dv/dt = `acceleration`, with g(y)
    from ``g_net``. Their input derivatives need autograd even in evaluation, so the field is
    computed with gradients on and returned as plain values under ``no_grad``."""

    kinds = frozenset({"embed"})
    kinds_reason = "it learns from velocities dq/dt, and (q, p) data gives momenta"
    g_net: nn.Module

    def input_matrix(self, y):
        """g(y), shape (B, dof, nu)."""
        G = self.geometry
        return self.g_net(y).reshape(*y.shape[:-1], G.dof, G.nu)

    def acceleration(self, x, y, v, ydot, u):
        """dv/dt (B, dof) at x = (y, v), with dy/dt ``ydot`` and controls u."""
        raise NotImplementedError

    def forward(self, x, u):
        keep_graph = torch.is_grad_enabled()
        with torch.enable_grad():
            G = self.geometry
            y, v = G.split(x)
            ydot = G.y_rate(y, v)
            out = torch.cat([ydot, self.acceleration(x, y, v, ydot, u)], dim=-1)
        return out if keep_graph else out.detach()


def _solve(A, b):
    """A^-1 b for a batch of small SPD matrices A (B, d, d), b (B, d); closed form for d <= 2
    (cheaper than a batched LU at the sizes of these tasks)."""
    d = A.shape[-1]
    if d == 1:
        return b / A[..., 0]
    if d == 2:
        a, c, e = A[..., 0, 0], A[..., 0, 1], A[..., 1, 1]      # A symmetric: [[a, c], [c, e]]
        det = a * e - c * c
        return torch.stack([e * b[..., 0] - c * b[..., 1], a * b[..., 1] - c * b[..., 0]],
                           dim=-1) / det.unsqueeze(-1)
    return torch.linalg.solve(A, b.unsqueeze(-1)).squeeze(-1)
