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
from torch.autograd.function import once_differentiable

# Subnormal floats (below 1.2e-38 in float32) appear as training goes on and make CPU arithmetic
# on them many times slower: an unstructured SymODEN's task 2 update at epoch 480 took 2.78 s with
# them and 0.66 s flushed to zero (one thread), 1.62 and 0.36 s on two. Flushed for the process
# here, when the model families are imported: torch's worker threads inherit the setting only
# if it is made before they start (before the first parallel operation; made later it reaches
# the calling thread alone: 1.45 s on two threads).
torch.set_flush_denormal(True)


class Linearized:
    """A function F at a point y: ``out`` = F(y), ``jvp(ydot)`` = (dF/dy) ydot (shaped as out),
    ``vjp(cot)`` = cot^T dF/dy (shaped as y), and ``grad()`` = the vjp of an all-ones cotangent
    (for a scalar F, its gradient), each differentiable in the parameters."""

    __slots__ = ("out", "jvp", "vjp", "_grad")

    def __init__(self, out: torch.Tensor, jvp: Callable, vjp: Callable,
                 grad: Callable | None = None):
        self.out, self.jvp, self.vjp, self._grad = out, jvp, vjp, grad

    def grad(self) -> torch.Tensor:
        return self._grad() if self._grad is not None else self.vjp(torch.ones_like(self.out))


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

    def _affine(self, layer: nn.Linear, x: torch.Tensor) -> torch.Tensor:
        if self.compute_dtype is None:
            return layer(x)
        return _mm(self.compute_dtype, x, layer.weight.T, layer.weight) + layer.bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = torch.tanh(self._affine(layer, x))
        return self._affine(self.layers[-1], x)

    def linearize(self, x: torch.Tensor) -> Linearized:
        """The network at x (B, in_dim) with its closed-form input derivatives. Each of the value,
        the forward tangent and the vector-Jacobian product is one autograd node with a
        hand-written backward (`_Value`, `_Tangent`, `_Cotangent`): the hidden activations h_k
        are computed once and shared, tanh' = 1 - h_k^2 is never stored, and the parameter
        gradient costs two matrix products per layer and chain with a few fused elementwise
        passes, where autograd's own backward of the same ops made ~25 kernel calls per layer."""
        low = self.compute_dtype
        Wb = [t for layer in self.layers for t in (layer.weight, layer.bias)]
        out, *hs = _Value.apply(low, x, *Wb)
        Ws = Wb[0::2]
        return Linearized(out, lambda xdot: _Tangent.apply(low, xdot, *hs, *Ws),
                          lambda cot: _Cotangent.apply(low, cot, *hs, *Ws),
                          lambda: _Cotangent.apply(low, None, *hs, *Ws))

    @property
    def widths(self) -> tuple[int, ...]:
        return (self.layers[0].in_features, *(layer.out_features for layer in self.layers))


def _mm(low: torch.dtype | None, a: torch.Tensor, b: torch.Tensor, W: torch.Tensor):
    """a @ b, in ``low`` (returned in a's dtype) where both sides of the layer's weight W are
    wide: every product of a hidden-to-hidden layer, forward or backward, the same way."""
    if low is None or low == a.dtype or min(W.shape) < _WIDE:
        return a @ b
    return (a.to(low) @ b.to(low)).to(a.dtype)


def _affine(low, x, W, b):
    """x W^T + b (bias fused into the product where it runs in x's dtype)."""
    if low is None or low == x.dtype or min(W.shape) < _WIDE:
        return torch.addmm(b, x, W.T)
    return _mm(low, x, W.T, W).add_(b)


_tanh_grad = torch.ops.aten.tanh_backward      # (g, h) -> g * (1 - h^2): tanh' from its output


def _add(a, b):
    return b if a is None else a if b is None else a + b


# The three nodes of `MLP.linearize`, for a tanh MLP with weights W_1..W_{K+1} (W_k (out, in))
# and hidden activations h_k = tanh(a_k), a_k = h_{k-1} W_k^T + b_k, h_0 = x:
#   value      out = h_K W_{K+1}^T + b_{K+1}
#   tangent    t_0 = xdot, t_k = (1 - h_k^2) (t_{k-1} W_k^T), jvp = t_K W_{K+1}^T
#   cotangent  r_K = cot W_{K+1}, r_{k-1} = ((1 - h_k^2) r_k) W_k, vjp = r_0
# The tangent and cotangent nodes take the h_k as inputs and return their gradients (through
# tanh' = 1 - h^2), which autograd sums into the value node's backward. Their backwards are not
# themselves differentiable (`once_differentiable`): nothing here differentiates twice.

class _Value(torch.autograd.Function):
    @staticmethod
    def forward(ctx, low, x, *Wb):
        Ws, bs = Wb[0::2], Wb[1::2]
        h, hs = x, []
        for W, b in zip(Ws[:-1], bs[:-1]):
            h = torch.tanh_(_affine(low, h, W, b))
            hs.append(h)
        out = _affine(low, h, Ws[-1], bs[-1])
        ctx.low = low
        ctx.set_materialize_grads(False)
        ctx.save_for_backward(x, *hs, *Ws)
        return (out, *hs)

    @staticmethod
    @once_differentiable
    def backward(ctx, g_out, *g_hs):
        x, *rest = ctx.saved_tensors
        K = len(g_hs)
        hs, Ws, low = [x, *rest[:K]], rest[K:], ctx.low
        grads = [None] * (2 * (K + 1))
        g = None
        if g_out is not None:
            grads[2 * K] = _mm(low, g_out.T, hs[K], Ws[K])
            grads[2 * K + 1] = g_out.sum(0)
            g = _mm(low, g_out, Ws[K], Ws[K])
        for k in range(K, 0, -1):          # layer k: W_k = Ws[k - 1], h_k = hs[k]
            g = _add(g, g_hs[k - 1])
            if g is None:
                continue
            a_bar = _tanh_grad(g, hs[k])
            grads[2 * k - 2] = _mm(low, a_bar.T, hs[k - 1], Ws[k - 1])
            grads[2 * k - 1] = a_bar.sum(0)
            g = _mm(low, a_bar, Ws[k - 1], Ws[k - 1]) if k > 1 or ctx.needs_input_grad[1] \
                else None
        return (None, g, *grads)


class _Tangent(torch.autograd.Function):
    @staticmethod
    def forward(ctx, low, xdot, *hs_Ws):
        K = (len(hs_Ws) - 1) // 2
        hs, Ws = hs_Ws[:K], hs_Ws[K:]
        t, ts, us = xdot, [xdot], []
        for W, h in zip(Ws[:-1], hs):
            u = _mm(low, t, W.T, W)
            t = _tanh_grad(u, h)
            us.append(u)
            ts.append(t)
        ctx.low = low
        ctx.save_for_backward(*ts, *us, *hs, *Ws)
        return _mm(low, t, Ws[-1].T, Ws[-1])

    @staticmethod
    @once_differentiable
    def backward(ctx, g_j):
        saved, low = ctx.saved_tensors, ctx.low
        K = (len(saved) - 2) // 4
        ts, us, hs, Ws = saved[:K + 1], saved[K + 1:2 * K + 1], saved[2 * K + 1:3 * K + 1], \
            saved[3 * K + 1:]
        gWs, ghs = [None] * (K + 1), [None] * K
        gWs[K] = _mm(low, g_j.T, ts[K], Ws[K])
        gt = _mm(low, g_j, Ws[K], Ws[K])
        for k in range(K, 0, -1):          # t_k = (1 - h_k^2) u_k, u_k = t_{k-1} W_k^T
            ghs[k - 1] = (us[k - 1] * gt).mul_(hs[k - 1]).mul_(-2)
            gu = _tanh_grad(gt, hs[k - 1])
            gWs[k - 1] = _mm(low, gu.T, ts[k - 1], Ws[k - 1])
            gt = _mm(low, gu, Ws[k - 1], Ws[k - 1]) if k > 1 or ctx.needs_input_grad[1] \
                else None
        return (None, gt, *ghs, *gWs)


class _Cotangent(torch.autograd.Function):
    """cot None: the all-ones cotangent, whose r_K = sum of W_{K+1}'s rows is one row, broadcast
    (no product, no (B, H) tensor)."""

    @staticmethod
    def forward(ctx, low, cot, *hs_Ws):
        K = (len(hs_Ws) - 1) // 2
        hs, Ws = hs_Ws[:K], hs_Ws[K:]
        rs, es = [None] * K, [None] * K
        r = Ws[K].sum(0, keepdim=True) if cot is None else _mm(low, cot, Ws[K], Ws[K])
        for k in range(K, 0, -1):          # r_k -> e_k = (1 - h_k^2) r_k -> r_{k-1} = e_k W_k
            rs[k - 1] = r
            es[k - 1] = _tanh_grad(r.expand_as(hs[k - 1]), hs[k - 1])
            r = _mm(low, es[k - 1], Ws[k - 1], Ws[k - 1])
        ctx.low = low
        ctx.save_for_backward(cot, *rs, *es, *hs, *Ws)
        return r

    @staticmethod
    @once_differentiable
    def backward(ctx, g_r):
        saved, low = ctx.saved_tensors, ctx.low
        K = (len(saved) - 2) // 4
        cot, rs, es, hs, Ws = saved[0], saved[1:K + 1], saved[K + 1:2 * K + 1], \
            saved[2 * K + 1:3 * K + 1], saved[3 * K + 1:]
        gWs, ghs = [None] * (K + 1), [None] * K
        for k in range(1, K + 1):          # g_r: the gradient of r_{k-1} = e_k W_k
            gWs[k - 1] = _mm(low, es[k - 1].T, g_r, Ws[k - 1])
            ge = _mm(low, g_r, Ws[k - 1].T, Ws[k - 1])
            ghs[k - 1] = (ge * rs[k - 1]).mul_(hs[k - 1]).mul_(-2)
            g_r = _tanh_grad(ge, hs[k - 1])
        if cot is None:
            gWs[K] = g_r.sum(0, keepdim=True).expand_as(Ws[K])
            g_cot = None
        else:
            gWs[K] = _mm(low, cot.T, g_r, Ws[K])
            g_cot = _mm(low, g_r, Ws[K].T, Ws[K]) if ctx.needs_input_grad[1] else None
        return (None, g_cot, *ghs, *gWs)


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
            dL_dy = net.grad()                   # (B, dy)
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
