"""The benchmark's mechanical systems: MJCF models stepped by MuJoCo's RK4, with analytic
M(q), V(q), g(q), bias forces and energy.

    >>> from symoden_bench import systems
    >>> pend = systems.load("pendulum")
    >>> q, v = pend.simulate(q0, v0, u, steps=19, dt=0.05)    # (B, 20, nq) each
"""

from __future__ import annotations

from functools import lru_cache

from symoden_bench.systems.acrobot import Acrobot, AcrobotFA
from symoden_bench.systems.base import ModelFileError, System, mjcf_dir, mjcf_files
from symoden_bench.systems.cartpole import Cartpole, CartpoleFA
from symoden_bench.systems.pendulum import Pendulum

_REGISTRY: dict[str, type[System]] = {
    cls.name: cls for cls in (Pendulum, Cartpole, Acrobot, CartpoleFA, AcrobotFA)}


def names() -> tuple[str, ...]:
    """The names `load` accepts."""
    return tuple(_REGISTRY)


def load(name: str, damping: tuple[float, ...] | None = None) -> System:
    """The system called ``name``, with linear joint damping ``damping`` (nq,; N s/m or
    N m s/rad) where given: a variant of the same MJCF file (one instance per name, damping and
    process: it holds a MuJoCo model and a rollout thread pool)."""
    if name not in _REGISTRY:
        raise KeyError(f"unknown system {name!r}; known systems: {', '.join(_REGISTRY)}")
    key = None if damping is None or not any(damping) else tuple(float(b) for b in damping)
    return _load(name, key)


@lru_cache(maxsize=None)
def _load(name: str, damping: tuple[float, ...] | None = None) -> System:
    return _REGISTRY[name](damping=damping)


__all__ = ["System", "ModelFileError", "load", "names", "mjcf_dir", "mjcf_files",
           "Pendulum", "Cartpole", "CartpoleFA", "Acrobot", "AcrobotFA"]
