"""Symplectic ODE-Net on R^n x T^m (sections 3.2-3.5 of the paper): the controlled Hamiltonian
vector field dq/dt = dH/dp, dp/dt = -dH/dq + g(q) u, learned in observation coordinates.

- `SymODEN`: H = p^T M^-1(y) p / 2 + V(y), networks for M^-1 = L L^T + eps I, V and g.
- `Unstructured`: a network for H(y, p), with a learned M^-1 to map velocities to momenta, and g.
"""

from __future__ import annotations

import torch

from symoden_bench.models.base import Geometry, PhaseSpaceField, linearize
from symoden_bench import paper
from symoden_bench.models.layers import MLP, Linearized, PositiveDefinite

class _Hamiltonian(PhaseSpaceField):
    """dq/dt = dH/dp, dp/dt = -dH/dq + g(y) u, with dH/dq through the embedding's chain rule."""

    exposes = frozenset({"M_inv", "g", "H"})

    def input_matrix(self, y):
        """g(y), shape (B, dof, nu)."""
        G = self.geometry
        return self.g_net(y).reshape(*y.shape[:-1], G.dof, G.nu)

    def rates(self, y, p, u, M_inv):
        dH_dy, dH_dp = self.hamiltonian_grads(y, p, M_inv)
        force = (self.input_matrix(y) @ u.unsqueeze(-1)).squeeze(-1)
        return dH_dp, -self.geometry.dq_from_dy(y, dH_dy) + force


class SymODEN(_Hamiltonian):
    """SymODEN: H(y, p) = p^T M^-1(y) p / 2 + V(y).

    ``L``, ``V``, ``g``: hidden widths of the M^-1 (L L^T + eps I), potential and input-matrix
    networks, each a function of the positions y. Any of ``M_inv_fn``, ``V_fn``, ``g_fn`` (modules
    y -> (B, dof, dof), (B,), (B, dof, nu)) replaces its network, e.g. by the true physics.
    """

    family = "symoden"
    exposes = frozenset({"M_inv", "V", "g", "H"})

    def __init__(self, geometry: Geometry, L=(300, 300), V=(50, 50), g=(200, 200), eps=0.1,
                 M_inv_fn=None, V_fn=None, g_fn=None):
        super().__init__(geometry, L=tuple(L), V=tuple(V), g=tuple(g), eps=eps)
        G = geometry
        self.M_inv_net = M_inv_fn or PositiveDefinite(G.dy, tuple(L), G.dof, eps)
        self.V_net = V_fn or _Scalar(MLP(G.dy, tuple(V), 1))
        self.g_net = g_fn or MLP(G.dy, tuple(g), G.dof * G.nu)

    @classmethod
    def preset(cls, task) -> dict:
        return paper.widths(cls.family, task.paper_task)

    def potential(self, y):
        return self.V_net(y)

    def hamiltonian(self, x):
        y, _ = self.geometry.split(x)
        p = self.momentum(x)
        M_inv = self.M_inv_net(y)
        return 0.5 * (p * (M_inv @ p.unsqueeze(-1)).squeeze(-1)).sum(-1) + self.V_net(y)

    def hamiltonian_grads(self, y, p, M_inv: Linearized):
        # dH/dy at fixed p: vector-Jacobian products of M^-1 with p p^T / 2 and of V with 1
        V = linearize(self.V_net, y)
        dH_dy = M_inv.vjp(0.5 * p.unsqueeze(-1) * p.unsqueeze(-2)) + V.grad()
        return dH_dy, (M_inv.out @ p.unsqueeze(-1)).squeeze(-1)


class Unstructured(_Hamiltonian):
    """Unstructured SymODEN: a network for H(y, p); a learned M^-1(y) maps velocities to momenta
    (embedded data; none with (q, p) data), and g(y).

    ``H``, ``L``, ``g``: hidden widths of the Hamiltonian, M^-1 and input-matrix networks.
    """

    family = "unstructured"

    def __init__(self, geometry: Geometry, H=(500, 500), L=(300, 300), g=(200, 200), eps=0.1):
        super().__init__(geometry, H=tuple(H), L=tuple(L), g=tuple(g), eps=eps)
        G = geometry
        self.H_net = _Scalar(MLP(G.dy + G.dof, tuple(H), 1))
        self.M_inv_net = None if G.kind == "qp" else PositiveDefinite(G.dy, tuple(L), G.dof, eps)
        self.g_net = MLP(G.dy, tuple(g), G.dof * G.nu)

    @classmethod
    def preset(cls, task) -> dict:
        return paper.widths(cls.family, task.paper_task)

    def hamiltonian(self, x):
        y, _ = self.geometry.split(x)
        return self.H_net(torch.cat([y, self.momentum(x)], dim=-1))

    def hamiltonian_grads(self, y, p, M_inv):
        H = linearize(self.H_net, torch.cat([y, p], dim=-1))   # partials at (y, p), not via p(y)
        dz = H.grad()
        return dz[..., :self.geometry.dy], dz[..., self.geometry.dy:]


class _Scalar(torch.nn.Module):
    """A network with one output, returned as shape (B,)."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, z):
        return self.net(z).squeeze(-1)

    def linearize(self, z):
        f = self.net.linearize(z)
        return Linearized(f.out.squeeze(-1), lambda zdot: f.jvp(zdot).squeeze(-1),
                          lambda cot: f.vjp(cot.unsqueeze(-1)), f.grad)
