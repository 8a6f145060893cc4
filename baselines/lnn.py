"""Lagrangian Neural Network (LNN; Cranmer, Greydanus, Hoyer, Battaglia, Spergel, Ho,
"Lagrangian Neural Networks", ICLR 2020 workshop on integration of deep neural models and
differential equations): one network L(y, v) with v = dq/dt, and the accelerations from the
Euler-Lagrange equations through its Hessian,

    dv/dt = (d2L/dv2)^-1 (dL/dq - d2L/(dq dv) dq/dt + B(y) u),

here with a learned input matrix B(y) (as SymODEN's g) and on embedded angles (R^n x T^m). It
learns from velocities: (q, p) data is not its input."""

from __future__ import annotations

import torch

from symoden_bench import paper
from symoden_bench.models.base import Geometry, VelocityField, _solve, tracked
from symoden_bench.models.layers import MLP, Scalar


class LNN(VelocityField):
    """x = (y, v) -> (dy/dt, dv/dt). ``L``: hidden widths of the Lagrangian network, ``g``: of
    the input matrix. ``kinetic`` (kg or kg m^2): L = network(y, v) + kinetic |v|^2 / 2, so that
    the Hessian d2L/dv2 starts near kinetic * I rather than near 0 or indefinite (ours: a near-
    singular Hessian at initialisation makes the first rollouts blow up). ``L_fn`` (a module
    (y, v) -> (B,)) replaces the whole L, e.g. by the true one; ``g_fn`` replaces B."""

    family = "lnn"
    exposes = frozenset({"H", "g"})

    def __init__(self, geometry: Geometry, L=(300, 300), g=(200, 200), kinetic=1.0,
                 L_fn=None, g_fn=None):
        super().__init__(geometry, L=tuple(L), g=tuple(g), kinetic=kinetic)
        G = geometry
        self.L_net = Scalar(MLP(G.obs_dim, tuple(L), 1)) if L_fn is None else None
        self.L_fn = L_fn
        self.g_net = g_fn or MLP(G.dy, tuple(g), G.dof * G.nu)

    @classmethod
    def preset(cls, task) -> dict:
        return paper.widths(cls.family, task.paper_task)

    def lagrangian(self, x):
        """L(y, v), (B,)."""
        if self.L_fn is not None:
            return self.L_fn(x)
        v = self.geometry.split(x)[1]
        return self.L_net(x) + 0.5 * self.arch["kinetic"] * (v * v).sum(-1)

    def _derivatives(self, x, hessian: bool):
        """L, dL/dx (B, obs_dim) and, if ``hessian``, the rows d(dL/dv_j)/dx (B, dof, obs_dim)."""
        x = tracked(x)
        L = self.lagrangian(x)
        dL, = torch.autograd.grad(L.sum(), x, create_graph=True)
        if not hessian:
            return L, dL, None
        dy = self.geometry.dy
        rows = [torch.autograd.grad(dL[:, dy + j].sum(), x, create_graph=True)[0]
                for j in range(self.geometry.dof)]
        return L, dL, torch.stack(rows, dim=1)

    def hamiltonian(self, x):
        """The energy E = v . dL/dv - L, (B,)."""
        keep_graph = torch.is_grad_enabled()
        with torch.enable_grad():
            L, dL, _ = self._derivatives(x, hessian=False)
            v = self.geometry.split(x)[1]
            E = (v * dL[:, self.geometry.dy:]).sum(-1) - L
        return E if keep_graph else E.detach()

    def acceleration(self, x, y, v, ydot, u):
        G = self.geometry
        _, dL, rows = self._derivatives(x, hessian=True)
        H_vv, H_vy = rows[..., G.dy:], rows[..., :G.dy]
        force = (self.input_matrix(y) @ u.unsqueeze(-1)).squeeze(-1)
        rhs = G.dq_from_dy(y, dL[:, :G.dy]) - (H_vy @ ydot.unsqueeze(-1)).squeeze(-1) + force
        # H_vv is symmetric in exact arithmetic; symmetrised so that _solve's closed form applies
        return _solve(0.5 * (H_vv + H_vv.transpose(-1, -2)), rhs)
