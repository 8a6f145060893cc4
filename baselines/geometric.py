"""Geometric baseline: a learned M^-1(y) maps velocities to momenta and an MLP gives
(dq/dt, dp/dt) from (y, p, u); the embedding's kinematics keep every (cos, sin) pair on the circle
(up to integration error), but nothing is Hamiltonian."""

from __future__ import annotations

import torch

from symoden_bench import paper
from symoden_bench.models.base import Geometry, PhaseSpaceField
from symoden_bench.models.layers import MLP, PositiveDefinite


class Geometric(PhaseSpaceField):
    """``L``: hidden widths of the M^-1 network; ``hidden``: of the (dq/dt, dp/dt) MLP."""

    family = "geometric"
    exposes = frozenset({"M_inv"})
    kinds = frozenset({"embed"})

    def __init__(self, geometry: Geometry, L=(300, 300), hidden=(600, 600), eps=0.1):
        super().__init__(geometry, L=tuple(L), hidden=tuple(hidden), eps=eps)
        G = geometry
        self.M_inv_net = PositiveDefinite(G.dy, tuple(L), G.dof, eps)
        self.net = MLP(G.dy + G.dof + G.nu, tuple(hidden), 2 * G.dof)

    @classmethod
    def preset(cls, task) -> dict:
        return paper.widths(cls.family, task.paper_task)

    def rates(self, y, p, u, M_inv):
        out = self.net(torch.cat([y, p, u], dim=-1))
        return out[..., :self.geometry.dof], out[..., self.geometry.dof:]
