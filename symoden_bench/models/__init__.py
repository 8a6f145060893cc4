"""The model families by name: ``symoden``, ``unstructured`` (here) and the baselines ``naive``,
``geometric``, ``hnn`` (package ``baselines``).

    >>> from symoden_bench import models, tasks
    >>> model = models.build("symoden", tasks.get("pendulum-embed"))   # the paper's widths
    >>> model(x, u)                                                      # dx/dt, (B, obs_dim)

To add a family: subclass `symoden_bench.field.VectorField` (or `PhaseSpaceField`), set
``family``, ``kinds``, ``exposes``, implement ``forward`` and ``preset``, and add the class to
``FAMILIES`` below; the conformance tests then run it on every task it supports.
"""

from __future__ import annotations

import torch

from baselines import HNN, Geometric, Naive
from symoden_bench.field import Geometry, UnsupportedTask, VectorField
from symoden_bench.models.symoden import SymODEN, Unstructured

FAMILIES: dict[str, type[VectorField]] = {
    cls.family: cls for cls in (SymODEN, Unstructured, Naive, Geometric, HNN)}


def names() -> tuple[str, ...]:
    return tuple(FAMILIES)


def get(name: str) -> type[VectorField]:
    if name not in FAMILIES:
        raise KeyError(f"unknown model family {name!r}; known families: {', '.join(FAMILIES)}")
    return FAMILIES[name]


def supports(name: str, task) -> bool:
    """Whether family ``name`` can be built for ``task``."""
    try:
        get(name).check_supports(Geometry.of(task))
    except UnsupportedTask:
        return False
    return True


def build(name: str, task, **arch) -> VectorField:
    """Family ``name`` for ``task`` with the paper's widths, overridden by ``arch``."""
    cls = get(name)
    geometry = Geometry.of(task)
    try:
        cls.check_supports(geometry)
    except UnsupportedTask as e:
        raise UnsupportedTask(f"{e} (task {task.name})") from None
    return cls(geometry, **{**cls.preset(task), **arch})


def build_from_spec(spec: dict) -> VectorField:
    """The model a `VectorField.spec` describes (untrained: load a state dict into it)."""
    return get(spec["family"])(Geometry(**spec["geometry"]), **spec["arch"])


def save(model: VectorField, path) -> None:
    """A checkpoint loadable with ``torch.load(path, weights_only=True)``."""
    torch.save({"spec": model.spec(), "state_dict": model.state_dict()}, path)


def load(path, map_location="cpu") -> VectorField:
    ckpt = torch.load(path, map_location=map_location, weights_only=True)
    model = build_from_spec(ckpt["spec"])
    model.load_state_dict(ckpt["state_dict"])
    return model


__all__ = ["FAMILIES", "names", "get", "supports", "build", "build_from_spec", "save", "load",
           "SymODEN", "Unstructured", "Naive", "Geometric", "HNN", "UnsupportedTask"]
