"""A SymODEN whose networks are the system's analytic M^-1, V and g: a "learned" model equal to
the truth, shared by the tests of models, training and control."""

import torch

from symoden_bench import models
from symoden_bench.models.base import Geometry


class Fn(torch.nn.Module):
    """A torch module that calls fn: plugs a plain function in where a network goes."""

    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, y):
        return self.fn(y)


def true_symoden(task):
    """SymODEN whose networks are replaced by the system's analytic M^-1, V and g."""
    s, G = task.sys, Geometry.of(task)
    q_of = G.q_of
    return models.SymODEN(G, M_inv_fn=Fn(lambda y: s.inverse_mass_matrix(q_of(y))),
                          V_fn=Fn(lambda y: s.potential(q_of(y))),
                          g_fn=Fn(lambda y: s.input_matrix(q_of(y)).reshape(len(y), -1))).double()
