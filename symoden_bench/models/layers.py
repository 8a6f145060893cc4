"""Network blocks shared by every model family: tanh MLPs and a positive-definite matrix net,
and their mixed precision (`set_compute_dtype`; `slow_bfloat16`, where the hardware makes it
slow). Imports neither the SymODEN models nor ``baselines`` (both import this).

Both blocks can `linearize`: return their value at y with closed-form input derivatives (a
forward tangent and a vector-Jacobian product). A vector field that needs dH/dy or d/dt(M^-1) then
costs one forward and one backward pass for the parameter gradient, instead of the double (or
triple) backward of autograd with create_graph. The MLP's are autograd nodes with hand-written
backwards, differentiable once: a second derivative through a linearized network (a Hessian of
a learned field, say) raises; a network's plain ``forward`` is ordinary autograd throughout.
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
        if not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden):
            raise ValueError(f"hidden widths must be integers >= 1, got {list(hidden)}")
        dims = (in_dim, *hidden, out_dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        for layer in self.layers:
            nn.init.orthogonal_(layer.weight, gain=gain)
            nn.init.zeros_(layer.bias)

    def _affine(self, layer: nn.Linear, x: torch.Tensor) -> torch.Tensor:
        W = layer.weight
        low = _low_for(self.compute_dtype, W)
        if low is None:
            return layer(x)
        return (x.to(low) @ W.T.to(low)).to(W.dtype) + layer.bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = torch.tanh(self._affine(layer, x))
        return self._affine(self.layers[-1], x)

    def linearize(self, x: torch.Tensor) -> Linearized:
        """The network at x (B, in_dim) with its closed-form input derivatives. Each of the value,
        the forward tangent and the vector-Jacobian product is one autograd node with a
        hand-written backward (`_Value`, `_Tangent`, `_Cotangent`): the hidden activations h_k
        are computed once and shared, tanh' = 1 - h_k^2 is never stored, the all-ones cotangent
        (``grad``) needs no product, and in mixed precision every operand is cast once."""
        Wb = [t for layer in self.layers for t in (layer.weight, layer.bias)]
        Ws = Wb[0::2]
        P = _Products(self.compute_dtype, Ws)
        out, *hs = _Value.apply(P, x, *Wb)
        return Linearized(out, lambda xdot: _Tangent.apply(P, xdot, *hs, *Ws),
                          lambda cot: _Cotangent.apply(P, cot, *hs, *Ws),
                          lambda: _Cotangent.apply(P, None, *hs, *Ws))

    @property
    def widths(self) -> tuple[int, ...]:
        return (self.layers[0].in_features, *(layer.out_features for layer in self.layers))


def _low_for(low: torch.dtype | None, W: torch.Tensor) -> torch.dtype | None:
    """The dtype a layer of weight W runs its products in: ``low`` where it differs from W's and
    both of W's sides are wide, else None (W's own)."""
    return low if low is not None and low != W.dtype and min(W.shape) >= _WIDE else None


class _Products:
    """How one linearization's matrix products run, layer by layer (k = 0..K for W_1..W_{K+1}):
    in ``low[k]`` (None: the weights' dtype) and with the weights ``W[k]`` cast to it once."""

    def __init__(self, low: torch.dtype | None, Ws):
        self.dtype = Ws[0].dtype
        self.low = [_low_for(low, W) for W in Ws]
        with torch.no_grad():
            self.W = [W.detach().to(lo) if lo else W.detach() for W, lo in zip(Ws, self.low)]

    def cast(self, k: int, t: torch.Tensor) -> torch.Tensor:
        """t as an operand of layer k's products."""
        return t.to(self.low[k]) if self.low[k] else t

    def mm(self, k: int, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """a @ b of cast operands, in the weights' dtype."""
        return (a @ b).to(self.dtype) if self.low[k] else a @ b

    def affine(self, k: int, x: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """x W_k^T + b_k of a cast operand x (the bias fused into the product when not low)."""
        if self.low[k]:
            return self.mm(k, x, self.W[k].T).add_(b)
        return torch.addmm(b, x, self.W[k].T)


_tanh_grad = torch.ops.aten.tanh_backward      # (g, h) -> g * (1 - h^2): tanh' from its output


def _slope_grad(a, g, h):
    """The gradient in h of (1 - h^2) a, given the gradient g of that product: -2 h a g."""
    return torch.mul(a, g).mul_(h).mul_(-2)


def _add(a, b):
    return b if a is None else a if b is None else a + b


# The three nodes of `MLP.linearize`, for a tanh MLP with weights W_1..W_{K+1} (W_k (out, in))
# and hidden activations h_k = tanh(a_k), a_k = h_{k-1} W_k^T + b_k, h_0 = x:
#   value      out = h_K W_{K+1}^T + b_{K+1}
#   tangent    t_0 = xdot, t_k = (1 - h_k^2) (t_{k-1} W_k^T), jvp = t_K W_{K+1}^T
#   cotangent  r_K = cot W_{K+1}, r_{k-1} = ((1 - h_k^2) r_k) W_k, vjp = r_0
# The tangent and cotangent nodes take the h_k as inputs and return their gradients (through
# tanh' = 1 - h^2), which autograd sums into the value node's backward. Their backwards are not
# themselves differentiable (`once_differentiable`): nothing here differentiates twice. Lists
# are 0-based: Ws[k] = W_{k+1}, hs[k] = h_{k+1}, and each node saves its products' operands as
# cast (``ins``, ``tins``, ``es``), so that the backward casts only the incoming gradients.

class _Value(torch.autograd.Function):
    @staticmethod
    def forward(ctx, P, x, *Wb):
        bs, K = Wb[1::2], len(Wb) // 2 - 1
        h, hs, ins = x, [], []
        for k in range(K + 1):
            ins.append(P.cast(k, h))
            h = P.affine(k, ins[k], bs[k])
            if k < K:
                h = torch.tanh_(h)
                hs.append(h)
        ctx.P = P
        ctx.set_materialize_grads(False)
        ctx.save_for_backward(*ins, *hs)
        return (h, *hs)

    @staticmethod
    @once_differentiable
    def backward(ctx, g_out, *g_hs):
        P, K = ctx.P, len(g_hs)
        ins, hs = ctx.saved_tensors[:K + 1], ctx.saved_tensors[K + 1:]
        grads = [None] * (2 * (K + 1))
        g = None
        if g_out is not None:
            gc = P.cast(K, g_out)
            grads[2 * K], grads[2 * K + 1] = P.mm(K, gc.T, ins[K]), g_out.sum(0)
            g = P.mm(K, gc, P.W[K])
        for k in range(K - 1, -1, -1):     # g: the gradient of h_{k+1}
            g = _add(g, g_hs[k])
            if g is None:
                continue
            a_bar = _tanh_grad(g, hs[k])
            ac = P.cast(k, a_bar)
            grads[2 * k], grads[2 * k + 1] = P.mm(k, ac.T, ins[k]), a_bar.sum(0)
            g = P.mm(k, ac, P.W[k]) if k > 0 or ctx.needs_input_grad[1] else None
        return (None, g, *grads)


class _Tangent(torch.autograd.Function):
    @staticmethod
    def forward(ctx, P, xdot, *hs_Ws):
        K = (len(hs_Ws) - 1) // 2
        hs = hs_Ws[:K]
        t, tins, us = xdot, [], []
        for k in range(K):
            tins.append(P.cast(k, t))
            us.append(P.mm(k, tins[k], P.W[k].T))
            t = _tanh_grad(us[k], hs[k])
        tins.append(P.cast(K, t))
        ctx.P = P
        ctx.save_for_backward(*tins, *us, *hs)
        return P.mm(K, tins[K], P.W[K].T)

    @staticmethod
    @once_differentiable
    def backward(ctx, g_j):
        P, saved = ctx.P, ctx.saved_tensors
        K = (len(saved) - 1) // 3
        tins, us, hs = saved[:K + 1], saved[K + 1:2 * K + 1], saved[2 * K + 1:]
        gWs, ghs = [None] * (K + 1), [None] * K
        gc = P.cast(K, g_j)
        gWs[K], gt = P.mm(K, gc.T, tins[K]), P.mm(K, gc, P.W[K])
        for k in range(K - 1, -1, -1):     # t_{k+1} = (1 - h^2) u, u = t_k W_{k+1}^T
            ghs[k] = _slope_grad(us[k], gt, hs[k])
            gc = P.cast(k, _tanh_grad(gt, hs[k]))
            gWs[k] = P.mm(k, gc.T, tins[k])
            gt = P.mm(k, gc, P.W[k]) if k > 0 or ctx.needs_input_grad[1] else None
        return (None, gt, *ghs, *gWs)


class _Cotangent(torch.autograd.Function):
    """cot None: the all-ones cotangent, whose r_K = sum of W_{K+1}'s rows is one row, broadcast
    (no product, no (B, H) tensor)."""

    @staticmethod
    def forward(ctx, P, cot, *hs_Ws):
        K = (len(hs_Ws) - 1) // 2
        hs, W_out = hs_Ws[:K], hs_Ws[-1]
        rs, es = [None] * K, [None] * K
        r = W_out.sum(0, keepdim=True) if cot is None else P.mm(K, P.cast(K, cot), P.W[K])
        for k in range(K - 1, -1, -1):     # r -> e = (1 - h^2) r -> the next r = e W_{k+1}
            rs[k] = r
            es[k] = P.cast(k, _tanh_grad(r.expand_as(hs[k]), hs[k]))
            r = P.mm(k, es[k], P.W[k])
        ctx.P = P
        ctx.save_for_backward(cot, *rs, *es, *hs)
        return r

    @staticmethod
    @once_differentiable
    def backward(ctx, g_r):
        P, saved = ctx.P, ctx.saved_tensors
        K = (len(saved) - 1) // 3
        cot, rs, es, hs = saved[0], saved[1:K + 1], saved[K + 1:2 * K + 1], saved[2 * K + 1:]
        gWs, ghs = [None] * (K + 1), [None] * K
        for k in range(K):                 # g_r: the gradient of e_{k+1} W_{k+1}
            gc = P.cast(k, g_r)
            gWs[k] = P.mm(k, es[k].T, gc)
            ge = P.mm(k, gc, P.W[k].T)
            ghs[k] = _slope_grad(rs[k], ge, hs[k])
            g_r = _tanh_grad(ge, hs[k])
        g_cot = None
        if cot is None:
            gWs[K] = g_r.sum(0, keepdim=True).expand(P.W[K].shape)
        else:
            gc, cc = P.cast(K, g_r), P.cast(K, cot)
            gWs[K] = P.mm(K, cc.T, gc)
            if ctx.needs_input_grad[1]:
                g_cot = P.mm(K, gc, P.W[K].T)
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


class Scalar(nn.Module):
    """A network with one output, returned as shape (B,) (and so linearized)."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, z):
        return self.net(z).squeeze(-1)

    def linearize(self, z):
        f = self.net.linearize(z)
        return Linearized(f.out.squeeze(-1), lambda zdot: f.jvp(zdot).squeeze(-1),
                          lambda cot: f.vjp(cot.unsqueeze(-1)), f.grad)


def set_compute_dtype(module: nn.Module, dtype: torch.dtype | None) -> None:
    """Set `MLP.compute_dtype` on every MLP inside ``module`` (None: back to the weights')."""
    for m in module.modules():
        if isinstance(m, MLP):
            m.compute_dtype = dtype


def slow_bfloat16(device: str = "cpu") -> str | None:
    """Why mixed precision (bfloat16) would be slow on ``device``, or None where the hardware has
    a bfloat16 path (a GPU; a CPU whose oneDNN runs bfloat16 natively, AVX-512 or AMX). On an
    AVX2-only CPU oneDNN has none: a cartpole update took about 12x float32's time on an AMD EPYC
    (docs/speed.md)."""
    if not str(device).startswith("cpu"):
        return None
    capability = torch.backends.cpu.get_cpu_capability()
    if torch.ops.mkldnn._is_mkldnn_bf16_supported() and capability.startswith("AVX512"):
        return None
    return (f"this CPU ({capability}) has no bfloat16 hardware path: mixed precision runs about "
            f"12x slower per update than float32 here (measured on an AVX2-only AMD EPYC)")


def _scatter_tril(entries, d, rows, cols):
    """(..., d (d + 1) / 2) entries into (..., d, d) lower-triangular matrices (differentiable,
    forward-mode included)."""
    if d == 1:
        return entries.unsqueeze(-1)
    flat = rows * d + cols
    out = entries.new_zeros(*entries.shape[:-1], d * d)
    out = out.index_add(-1, flat, entries)
    return out.reshape(*entries.shape[:-1], d, d)
