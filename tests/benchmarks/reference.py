"""The reference method: SymODEN's vector field and training step computed the way the paper's
public code computes them, written by us as the yardstick for the fast path. Only the benchmarks
and their equivalence tests use it.

What makes it the reference (Zhong et al.'s public code, as docs/paper.md describes it):

- dH/d(y, p) by ``torch.autograd.grad(H.sum(), (y, p), create_graph=True)``, H evaluated at the
  node (y, p) with M^-1 computed a second time from y;
- d/dt(M^-1) by dof^2 separate autograd calls, one per entry (dM^-1_ij/dy) . ydot;
- ``torchdiffeq.odeint_adjoint`` with its ``rk4`` (Kutta's 3/8 rule), one update per control
  group.

It reads the networks of a `symoden_bench.models.SymODEN` (``M_inv_net``, ``V_net``, ``g_net``),
so the fast path and the reference compute the same function of the same weights. With
``adjoint=False`` and ``method="rk4"`` (our classic RK4) it differs from the fast path only in
how the derivatives are taken, and both must give the same loss and gradient.
"""

from __future__ import annotations

import torch
from torch import nn

from symoden_bench.solvers import odeint


class ReferenceField(nn.Module):
    """The public code's way of evaluating ``model``'s field at x (B, obs), u (B, nu)."""

    def __init__(self, model):
        super().__init__()
        self.model = model
        self.u = None     # torchdiffeq's adjoint calls func(t, x): the control is held here

    def forward(self, t, x):
        m, G = self.model, self.model.geometry
        with torch.enable_grad():
            y, s = G.split(x)
            if not y.requires_grad:
                y = y.detach().requires_grad_(True)
            M_inv = m.M_inv_net(y)
            p = s if G.kind == "qp" else torch.linalg.solve(M_inv, s.unsqueeze(-1)).squeeze(-1)
            z = torch.cat([y, p], dim=-1)           # H at the node (y, p): partials, as theirs
            if not z.requires_grad:
                z = z.detach().requires_grad_(True)
            y_z, p_z = z[..., :G.dy], z[..., G.dy:]
            M_inv_z = m.M_inv_net(y_z)
            H = 0.5 * (p_z * (M_inv_z @ p_z.unsqueeze(-1)).squeeze(-1)).sum(-1) + m.V_net(y_z)
            dH, = torch.autograd.grad(H.sum(), z, create_graph=True)
            dH_dy, dH_dp = dH[..., :G.dy], dH[..., G.dy:]
            g = m.input_matrix(y)
            qdot = dH_dp
            pdot = -G.dq_from_dy(y, dH_dy) + (g @ self.u.unsqueeze(-1)).squeeze(-1)
            if G.kind == "qp":
                return torch.cat([qdot, pdot], dim=-1)
            ydot = G.y_rate(y, qdot)
            rows = []
            for i in range(G.dof):                   # dof^2 autograd calls for d/dt(M^-1)
                row = []
                for j in range(G.dof):
                    dM_ij, = torch.autograd.grad(M_inv[..., i, j].sum(), y, create_graph=True)
                    row.append((dM_ij * ydot).sum(-1))
                rows.append(torch.stack(row, dim=-1))
            dM_inv = torch.stack(rows, dim=-2)
            vdot = (dM_inv @ p.unsqueeze(-1) + M_inv @ pdot.unsqueeze(-1)).squeeze(-1)
            return torch.cat([ydot, vdot], dim=-1)


def reference_loss(field: ReferenceField, x0, target, u, dt, *, adjoint=True, method=None):
    """The training loss (MSE of the next tau states) the reference way. ``adjoint``: through
    ``torchdiffeq.odeint_adjoint`` (method default: torchdiffeq's ``rk4``, the 3/8 rule), else
    plain autograd through our `odeint` (method default: classic ``rk4``)."""
    field.u = u
    tau = target.shape[1]
    t = torch.arange(tau + 1, dtype=x0.dtype) * dt
    if adjoint:
        from torchdiffeq import odeint_adjoint
        pred = odeint_adjoint(field, x0, t, method=method or "rk4",
                              adjoint_params=tuple(field.parameters()))
    else:
        pred = odeint(field, x0, t, method=method or "rk4")
    return (pred[1:].transpose(0, 1) - target).pow(2).mean()
