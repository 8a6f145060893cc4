"""Naive baseline: one MLP for f(x, u), blind to any structure (it does see u, unlike the task 1
baseline of the paper's public code)."""

from __future__ import annotations

import torch

from symoden_bench import paper
from symoden_bench.models.base import Geometry, VectorField
from symoden_bench.models.layers import MLP


class Naive(VectorField):
    """dx/dt = MLP(x, u). ``hidden``: hidden widths."""

    family = "naive"

    def __init__(self, geometry: Geometry, hidden=(800, 800)):
        super().__init__(geometry, hidden=tuple(hidden))
        self.net = MLP(geometry.obs_dim + geometry.nu, tuple(hidden), geometry.obs_dim)

    @classmethod
    def preset(cls, task) -> dict:
        return paper.widths(cls.family, task.paper_task)

    def forward(self, x, u):
        return self.net(torch.cat([x, u], dim=-1))
