"""The model families by name: ``symoden``, ``unstructured`` (here) and the baselines ``naive``,
``geometric``, ``hnn`` (package ``baselines``).

    >>> from symoden_bench import models, tasks
    >>> model = models.build("symoden", tasks.get("pendulum-embed"))   # the paper's widths
    >>> model(x, u)                                                      # dx/dt, (B, obs_dim)

To add a family: subclass `symoden_bench.models.base.VectorField` (or `PhaseSpaceField`), set
``family``, ``kinds``, ``exposes``, implement ``forward`` and ``preset``, and add it to
``FAMILIES`` below as ``"module:Class"``; the conformance tests then run it on every task it
supports. Its building blocks are in `symoden_bench.models.layers`, the paper's widths in
`symoden_bench.paper.widths`.
"""

from __future__ import annotations

import importlib

import torch

from symoden_bench.models.base import Geometry, UnsupportedTask, VectorField

FAMILIES: dict[str, str] = {
    "symoden": "symoden_bench.models.symoden:SymODEN",
    "unstructured": "symoden_bench.models.symoden:Unstructured",
    "naive": "baselines.naive:Naive",
    "geometric": "baselines.geometric:Geometric",
    "hnn": "baselines.hnn:HNN",
    "dissipative": "symoden_bench.models.symoden:Dissipative",
    "lnn": "baselines.lnn:LNN",
    "delan": "baselines.delan:DeLaN",
}
"""Each family's class, by name, as ``"module:Class"``: imported on first use, so that a
family's module may import this package's base and layers (``baselines`` does) in any order."""


def names() -> tuple[str, ...]:
    return tuple(FAMILIES)


def get(name: str) -> type[VectorField]:
    """The class of family ``name``."""
    if name not in FAMILIES:
        raise KeyError(f"unknown model family {name!r}; known families: {', '.join(FAMILIES)}")
    module, _, cls = FAMILIES[name].partition(":")
    return getattr(importlib.import_module(module), cls)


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


def __getattr__(name: str):
    # the families' classes by their class names (models.SymODEN, models.HNN, ...)
    for family, where in FAMILIES.items():
        if where.endswith(f":{name}"):
            return get(family)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
