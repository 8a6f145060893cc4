"""Hamiltonian Neural Network (Greydanus, Dzamba, Yosinski, 2019): an MLP H(q, p) whose
symplectic gradient (dH/dp, -dH/dq) is the vector field, fitted to finite-difference derivatives
of unforced trajectories (the paper's appendix D ablation). It has no input for u."""

from __future__ import annotations

import torch

from symoden_bench import paper
from symoden_bench.models.base import Geometry, VectorField, linearize
from symoden_bench.models.layers import MLP


class HNN(VectorField):
    """``hidden``: hidden widths of the H network."""

    family = "hnn"
    exposes = frozenset({"H"})
    kinds = frozenset({"qp"})
    fits = "derivative"
    takes_u = False

    def __init__(self, geometry: Geometry, hidden=(400, 400)):
        super().__init__(geometry, hidden=tuple(hidden))
        self.net = MLP(geometry.obs_dim, tuple(hidden), 1)

    @classmethod
    def preset(cls, task) -> dict:
        return paper.widths(cls.family, task.paper_task)

    def hamiltonian(self, x):
        return self.net(x).squeeze(-1)

    def forward(self, x, u):
        H = linearize(self.net, x)           # dH/dx in closed form: no double backward to train
        dH = H.grad()
        d = self.geometry.dof
        return torch.cat([dH[..., d:], -dH[..., :d]], dim=-1)
