"""Deep Lagrangian Network (DeLaN; Lutter, Ritter, Peters, "Deep Lagrangian Networks: Using
Physics as Model Prior for Deep Learning", ICLR 2019): a mass matrix M(y) = L L^T + eps I from a
Cholesky network, a potential V(y) and an input matrix g(y), with the Euler-Lagrange equations
in closed form,

    M dv/dt = g u - (dM/dt) v + d/dq (v^T M v / 2) - dV/dq,

here with the control input u and on embedded angles (R^n x T^m, as SymODEN). It learns from
velocities v = dq/dt: (q, p) data is not its input."""

from __future__ import annotations

import torch

from symoden_bench import paper
from symoden_bench.models.base import Geometry, VelocityField, _solve, linearize
from symoden_bench.models.layers import MLP, PositiveDefinite, Scalar


class DeLaN(VelocityField):
    """x = (y, v) -> (dy/dt, dv/dt). ``L``, ``V``, ``g``: hidden widths of the M (its Cholesky
    factor), potential and input-matrix networks; ``eps`` (kg or kg m^2): M's diagonal floor. Any
    of ``M_fn``, ``V_fn``, ``g_fn`` (modules y -> (B, dof, dof), (B,), (B, dof, nu)) replaces its
    network, e.g. by the true physics."""

    family = "delan"
    exposes = frozenset({"M", "M_inv", "V", "g", "H"})

    def __init__(self, geometry: Geometry, L=(300, 300), V=(50, 50), g=(200, 200), eps=0.01,
                 M_fn=None, V_fn=None, g_fn=None):
        super().__init__(geometry, L=tuple(L), V=tuple(V), g=tuple(g), eps=eps)
        G = geometry
        self.M_net = M_fn or PositiveDefinite(G.dy, tuple(L), G.dof, eps)
        self.V_net = V_fn or Scalar(MLP(G.dy, tuple(V), 1))
        self.g_net = g_fn or MLP(G.dy, tuple(g), G.dof * G.nu)

    @classmethod
    def preset(cls, task) -> dict:
        return paper.widths(cls.family, task.paper_task)

    def mass_matrix(self, y):
        """M(y), (B, dof, dof)."""
        return self.M_net(y)

    def M_inv_net(self, y):
        """M(y)^-1, (B, dof, dof): what the controllers and metrics read from every family."""
        return torch.linalg.inv(self.M_net(y))

    def potential(self, y):
        return self.V_net(y)

    def hamiltonian(self, x):
        """The energy v^T M v / 2 + V, (B,)."""
        y, v = self.geometry.split(x)
        return 0.5 * (v * (self.M_net(y) @ v.unsqueeze(-1)).squeeze(-1)).sum(-1) + self.V_net(y)

    def acceleration(self, x, y, v, ydot, u):
        G = self.geometry
        M = linearize(self.M_net, y)
        V = linearize(self.V_net, y)
        Mdot_v = (M.jvp(ydot) @ v.unsqueeze(-1)).squeeze(-1)
        dT_dq = G.dq_from_dy(y, M.vjp(0.5 * v.unsqueeze(-1) * v.unsqueeze(-2)))
        force = (self.input_matrix(y) @ u.unsqueeze(-1)).squeeze(-1)
        return _solve(M.out, force - Mdot_v + dT_dq - G.dq_from_dy(y, V.grad()))
