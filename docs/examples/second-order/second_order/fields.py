"""A second-order model: the kinematics dy/dt exact, the accelerations dv/dt = MLP(y, v, u).

Between the naive baseline (one network for all of dx/dt) and the Lagrangian families: it knows
that positions move with the velocities, and nothing about forces."""

from __future__ import annotations

import torch

from symoden_bench.models.base import Geometry, VectorField
from symoden_bench.models.layers import MLP


class SecondOrder(VectorField):
    """x = (y, v) -> (dy/dt, dv/dt). ``hidden``: hidden widths of the acceleration network."""

    family = "second_order"                  # its name in the registry, stores and reports
    kinds = frozenset({"embed"})             # it needs velocities: tasks 2-6
    kinds_reason = "its kinematics need the velocities dq/dt, and (q, p) data gives momenta"

    def __init__(self, geometry: Geometry, hidden=(200, 200)):
        super().__init__(geometry, hidden=tuple(hidden))
        G = geometry
        self.net = MLP(G.obs_dim + G.nu, tuple(hidden), G.dof)

    @classmethod
    def preset(cls, task) -> dict:
        return {"hidden": (200, 200)}

    def forward(self, x, u):
        y, v = self.geometry.split(x)
        vdot = self.net(torch.cat([x, u], dim=-1))
        return torch.cat([self.geometry.y_rate(y, v), vdot], dim=-1)
