"""Symplectic ODE-Net on R^n x T^m (sections 3.2-3.5 of the paper): the controlled Hamiltonian
vector field dq/dt = dH/dp, dp/dt = -dH/dq + g(q) u, learned in observation coordinates.

- `SymODEN`: H = p^T M^-1(y) p / 2 + V(y), networks for M^-1 = L L^T + eps I, V and g.
- `Unstructured`: a network for H(y, p), with a learned M^-1 to map velocities to momenta, and g.
- `Dissipative`: SymODEN with a learned positive semi-definite damping D(y) (Zhong, Dey,
  Chakraborty, "Dissipative SymODEN", ICLR 2020 workshop on integration of deep neural models and
  differential equations): dp/dt = -dH/dq - D(y) dH/dp + g(y) u.
"""

from __future__ import annotations

import torch

from symoden_bench.models.base import Geometry, PhaseSpaceField, linearize
from symoden_bench import paper
from symoden_bench.models.layers import MLP, Linearized, PositiveDefinite, Scalar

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
        self.V_net = V_fn or Scalar(MLP(G.dy, tuple(V), 1))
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


class Dissipative(SymODEN):
    """Dissipative SymODEN: SymODEN's H and g, and a damping D(y) = L_D L_D^T (positive
    semi-definite, (B, dof, dof), N m s or N s / m) in dp/dt = -dH/dq - D dH/dp + g u.

    ``D``: hidden widths of the damping network (ours: the paper has no such model). ``D_fn``
    replaces it (a module y -> (B, dof, dof)); the rest as `SymODEN`.
    """

    family = "dissipative"
    exposes = frozenset({"M_inv", "V", "g", "H", "D"})

    def __init__(self, geometry: Geometry, L=(300, 300), V=(50, 50), g=(200, 200), D=(100, 100),
                 eps=0.1, M_inv_fn=None, V_fn=None, g_fn=None, D_fn=None):
        super().__init__(geometry, L=L, V=V, g=g, eps=eps, M_inv_fn=M_inv_fn, V_fn=V_fn, g_fn=g_fn)
        self.arch["D"] = tuple(D)
        self.D_net = D_fn or _small(PositiveDefinite(geometry.dy, tuple(D), geometry.dof, 0.0))

    def damping(self, y):
        """D(y), (B, dof, dof)."""
        return self.D_net(y)

    def rates(self, y, p, u, M_inv):
        qdot, pdot = super().rates(y, p, u, M_inv)      # qdot = dH/dp
        return qdot, pdot - (self.D_net(y) @ qdot.unsqueeze(-1)).squeeze(-1)


def _small(net: PositiveDefinite, gain: float = 0.1) -> PositiveDefinite:
    """``net`` started near A = 0 (no damping): its factor's output layer scaled by ``gain``, the
    diagonal biases zero. Not exactly 0: at L = 0 the gradient of L L^T in L vanishes."""
    with torch.no_grad():
        last = net.net.layers[-1]
        last.weight.mul_(gain)
        last.bias.zero_()
    return net


class Unstructured(_Hamiltonian):
    """Unstructured SymODEN: a network for H(y, p); a learned M^-1(y) maps velocities to momenta
    (embedded data; none with (q, p) data), and g(y).

    ``H``, ``L``, ``g``: hidden widths of the Hamiltonian, M^-1 and input-matrix networks.
    """

    family = "unstructured"

    def __init__(self, geometry: Geometry, H=(500, 500), L=(300, 300), g=(200, 200), eps=0.1):
        super().__init__(geometry, H=tuple(H), L=tuple(L), g=tuple(g), eps=eps)
        G = geometry
        self.H_net = Scalar(MLP(G.dy + G.dof, tuple(H), 1))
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
