"""Array-namespace helpers so the analytic physics runs on numpy float64 arrays and on torch
tensors (differentiably) with one implementation. torch is never imported here: a tensor can
only exist if the caller already imported it."""

from __future__ import annotations

import sys

import numpy as np


def is_torch(x) -> bool:
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def xp(x):
    """The module (numpy or torch) that operates on ``x``."""
    return sys.modules["torch"] if is_torch(x) else np


def stack(arrays, axis: int = -1):
    if is_torch(arrays[0]):
        return sys.modules["torch"].stack(list(arrays), dim=axis)
    return np.stack(arrays, axis=axis)


def atan2(y, x):
    return xp(y).atan2(y, x) if is_torch(y) else np.arctan2(y, x)


def constant_like(value, like, batch_shape):
    """``value`` (a numpy array) broadcast to ``batch_shape + value.shape``, same kind, dtype and
    device as ``like``."""
    if is_torch(like):
        torch = sys.modules["torch"]
        c = torch.as_tensor(value, dtype=like.dtype, device=like.device)
        return c.expand(*batch_shape, *value.shape)
    return np.broadcast_to(np.asarray(value, dtype=np.result_type(like, np.float64)),
                           (*batch_shape, *value.shape))


def solve(A, b):
    """Solve A x = b for batched square A (..., n, n) and b (..., n)."""
    if is_torch(A):
        return sys.modules["torch"].linalg.solve(A, b)
    return np.linalg.solve(A, b[..., None])[..., 0]


def inv(A):
    return sys.modules["torch"].linalg.inv(A) if is_torch(A) else np.linalg.inv(A)
