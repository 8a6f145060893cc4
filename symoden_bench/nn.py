"""Network blocks shared by every model family: tanh MLPs and a positive-definite matrix net.
Imports neither the SymODEN models nor ``baselines`` (both import this)."""

from __future__ import annotations

import torch
from torch import nn


class MLP(nn.Module):
    """tanh MLP ``in_dim -> hidden... -> out_dim`` (no activation on the output); weights
    orthogonal, biases zero."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], out_dim: int, gain: float = 1.0):
        super().__init__()
        dims = (in_dim, *hidden, out_dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        for layer in self.layers:
            nn.init.orthogonal_(layer.weight, gain=gain)
            nn.init.zeros_(layer.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = torch.tanh(layer(x))
        return self.layers[-1](x)

    @property
    def widths(self) -> tuple[int, ...]:
        return (self.layers[0].in_features, *(layer.out_features for layer in self.layers))


class PositiveDefinite(nn.Module):
    """A matrix function A(y) = L(y) L(y)^T + eps I, positive definite for every input: an MLP gives
    the d (d + 1) / 2 entries of the lower-triangular L. Output (B, d, d)."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], d: int, eps: float = 0.1):
        super().__init__()
        self.d, self.eps = d, eps
        self.net = MLP(in_dim, hidden, d * (d + 1) // 2)
        rows, cols = torch.tril_indices(d, d)
        self.register_buffer("rows", rows, persistent=False)
        self.register_buffer("cols", cols, persistent=False)

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        L = _scatter_tril(self.net(y), self.d, self.rows, self.cols)
        eye = torch.eye(self.d, dtype=y.dtype, device=y.device)
        return L @ L.transpose(-1, -2) + self.eps * eye


def _scatter_tril(entries, d, rows, cols):
    """(..., d (d + 1) / 2) entries into (..., d, d) lower-triangular matrices (differentiable,
    forward-mode included)."""
    flat = rows * d + cols
    out = entries.new_zeros(*entries.shape[:-1], d * d)
    out = out.index_add(-1, flat, entries)
    return out.reshape(*entries.shape[:-1], d, d)
