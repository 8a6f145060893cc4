"""Network blocks shared by every model family: tanh MLPs and a positive-definite matrix net.
Imports neither the SymODEN models nor ``baselines`` (both import this).

Both blocks can `linearize`: return their value at y with closed-form input derivatives (a
forward tangent and a vector-Jacobian product), built from ordinary differentiable ops. A vector
field that needs dH/dy or d/dt(M^-1) then costs one forward and one backward pass for the
parameter gradient, instead of the double (or triple) backward of autograd with create_graph.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn

# Subnormal floats (below 1.2e-38 in float32) appear as training goes on and make CPU arithmetic
# on them many times slower: an unstructured SymODEN's task 2 update at epoch 480 took 2.78 s with
# them and 0.66 s flushed to zero (one thread), 1.62 and 0.36 s on two. Flushed for the process
# here, when the model families are imported: torch's worker threads inherit the setting only
# if it is made before they start (before the first parallel operation; made later it reaches
# the calling thread alone: 1.45 s on two threads).
torch.set_flush_denormal(True)


class Linearized:
    """A function F at a point y: ``out`` = F(y), ``jvp(ydot)`` = (dF/dy) ydot (shaped as out) and
    ``vjp(cot)`` = cot^T dF/dy (shaped as y), each differentiable in the parameters."""

    __slots__ = ("out", "jvp", "vjp")

    def __init__(self, out: torch.Tensor, jvp: Callable, vjp: Callable):
        self.out, self.jvp, self.vjp = out, jvp, vjp


# matrix products with both sides at least this wide run in `MLP.compute_dtype`; the thin
# input and output layers (2-6 inputs, 1-3 outputs) stay in the weights' dtype
_WIDE = 16


class MLP(nn.Module):
    """tanh MLP ``in_dim -> hidden... -> out_dim`` (no activation on the output); weights
    orthogonal, biases zero.

    ``compute_dtype`` (default None: the weights' own) is the dtype of the products of the wide
    (hidden-to-hidden) layers: ``torch.bfloat16`` is mixed precision, each such product taking
    its operands in bfloat16 and returning float32, while weights, biases, tanh and every other
    operation stay float32 (set it on a whole model with `set_compute_dtype`)."""

    compute_dtype: torch.dtype | None = None

    def __init__(self, in_dim: int, hidden: tuple[int, ...], out_dim: int, gain: float = 1.0):
        super().__init__()
        dims = (in_dim, *hidden, out_dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        for layer in self.layers:
            nn.init.orthogonal_(layer.weight, gain=gain)
            nn.init.zeros_(layer.bias)

    def _mm(self, a: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
        """a @ W, in compute_dtype where both of W's sides are wide."""
        low = self.compute_dtype
        if low is None or low == W.dtype or min(W.shape) < _WIDE:
            return a @ W
        return (a.to(low) @ W.to(low)).to(W.dtype)

    def _affine(self, layer: nn.Linear, x: torch.Tensor) -> torch.Tensor:
        if self.compute_dtype is None:
            return layer(x)
        return self._mm(x, layer.weight.T) + layer.bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = torch.tanh(self._affine(layer, x))
        return self._affine(self.layers[-1], x)

    def linearize(self, x: torch.Tensor) -> Linearized:
        """The network at x (B, in_dim) with its closed-form input derivatives: tanh' = 1 - tanh^2
        at each hidden layer, kept from the forward pass."""
        slopes = []
        for layer in self.layers[:-1]:
            x = torch.tanh(self._affine(layer, x))
            slopes.append(1 - x * x)
        out = self._affine(self.layers[-1], x)
        weights = [layer.weight for layer in self.layers]
        mm = self._mm

        def jvp(xdot):
            for W, s in zip(weights[:-1], slopes):
                xdot = s * mm(xdot, W.T)
            return mm(xdot, weights[-1].T)

        def vjp(cot):
            g = mm(cot, weights[-1])
            for W, s in zip(reversed(weights[:-1]), reversed(slopes)):
                g = mm(g * s, W)
            return g
        return Linearized(out, jvp, vjp)

    @property
    def widths(self) -> tuple[int, ...]:
        return (self.layers[0].in_features, *(layer.out_features for layer in self.layers))


class PositiveDefinite(nn.Module):
    """A matrix function A(y) = L(y) L(y)^T + eps I, positive definite for every input: an MLP gives
    the d (d + 1) / 2 entries of the lower-triangular L. Output (B, d, d).

    Initialised near A = (1 + eps) I (the output biases of L's diagonal are 1): as M^-1, the
    momenta p = M v then start at the scale of the velocities. With L near 0, A = eps I made
    p = v / eps = 10 v, which saturated the tanh layers of the networks that take p (measured on
    task 2, 16 initial conditions, 200 updates: unstructured SymODEN's test error 390 -> 4.7,
    geometric 1.9 -> 1.2, SymODEN unchanged at 0.2)."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], d: int, eps: float = 0.1):
        super().__init__()
        self.d, self.eps = d, eps
        self.net = MLP(in_dim, hidden, d * (d + 1) // 2)
        rows, cols = torch.tril_indices(d, d)
        self.register_buffer("rows", rows, persistent=False)
        self.register_buffer("cols", cols, persistent=False)
        with torch.no_grad():
            self.net.layers[-1].bias[rows == cols] = 1.0

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        L = _scatter_tril(self.net(y), self.d, self.rows, self.cols)
        eye = torch.eye(self.d, dtype=y.dtype, device=y.device)
        return L @ L.transpose(-1, -2) + self.eps * eye

    def linearize(self, y: torch.Tensor) -> Linearized:
        """A(y) with dA/dt = Ldot L^T + L Ldot^T along ydot, and the cotangent C of A pulled back
        through L: dL = (C + C^T) L, restricted to the lower triangle. With d = 1, L is a scalar
        function: one backward pass gives its whole gradient, and the forward tangent is a dot
        product with it (one pass instead of two)."""
        net = self.net.linearize(y)
        L = _scatter_tril(net.out, self.d, self.rows, self.cols)
        eye = torch.eye(self.d, dtype=y.dtype, device=y.device)
        A = L @ L.transpose(-1, -2) + self.eps * eye
        if self.d == 1:
            dL_dy = net.vjp(torch.ones_like(net.out))                   # (B, dy)
            return Linearized(
                A, lambda ydot: (2 * L[..., 0, 0] * (dL_dy * ydot).sum(-1))[..., None, None],
                lambda C: (2 * C[..., 0, 0] * L[..., 0, 0]).unsqueeze(-1) * dL_dy)

        def jvp(ydot):
            Ldot_Lt = _scatter_tril(net.jvp(ydot), self.d, self.rows, self.cols) @ L.transpose(-1, -2)
            return Ldot_Lt + Ldot_Lt.transpose(-1, -2)

        def vjp(C):
            dL = (C + C.transpose(-1, -2)) @ L
            return net.vjp(dL[..., self.rows, self.cols])
        return Linearized(A, jvp, vjp)


def set_compute_dtype(module: nn.Module, dtype: torch.dtype | None) -> None:
    """Set `MLP.compute_dtype` on every MLP inside ``module`` (None: back to the weights')."""
    for m in module.modules():
        if isinstance(m, MLP):
            m.compute_dtype = dtype


def _scatter_tril(entries, d, rows, cols):
    """(..., d (d + 1) / 2) entries into (..., d, d) lower-triangular matrices (differentiable,
    forward-mode included)."""
    flat = rows * d + cols
    out = entries.new_zeros(*entries.shape[:-1], d * d)
    out = out.index_add(-1, flat, entries)
    return out.reshape(*entries.shape[:-1], d, d)
