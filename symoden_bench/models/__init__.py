"""The model families by name: ``symoden``, ``unstructured``, ``dissipative`` (here), the
baselines ``naive``, ``geometric``, ``hnn``, ``lnn``, ``delan`` (package ``baselines``), and any
family installed under the entry-point group ``symoden_bench.families``.

    >>> from symoden_bench import models, tasks
    >>> model = models.build("symoden", tasks.get("pendulum-embed"))   # the paper's widths
    >>> model(x, u)                                                      # dx/dt, (B, obs_dim)
    >>> models.build("mypkg.fields:MyField", tasks.get("cartpole"))     # a family not installed

A family is a subclass of `symoden_bench.models.base.VectorField` (or `PhaseSpaceField`) that sets
``family``, ``kinds``, ``exposes`` and implements ``forward`` and ``preset``. It is found by name
(built in here, or declared by a package as ``myfam = "mypkg.fields:MyField"`` under
``[project.entry-points."symoden_bench.families"]``), or given as the ``"module:Class"`` string
itself, which registers it for this process and the processes it starts (environment variable
``SYMODEN_BENCH_FAMILIES``). The conformance tests run every registered family on every task it
supports. Building blocks: `symoden_bench.models.layers`; the paper's widths: `symoden_bench.paper`.
"""

from __future__ import annotations

import functools
import importlib
import io
import os
import sys
from importlib import metadata
from pathlib import Path

import torch

from symoden_bench.models.base import Geometry, UnsupportedTask, VectorField

GROUP = "symoden_bench.families"
"""The entry-point group that installed families are declared under."""

ENV = "SYMODEN_BENCH_FAMILIES"
"""Families announced to this process and its children: ``name=module:Class`` separated by ``;``."""


class FamilyError(ValueError):
    """A family that cannot be used: unknown, fails to import, lacks the interface or returns
    wrong shapes (one line, naming the family)."""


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


@functools.lru_cache(maxsize=1)
def _entry_points() -> tuple:
    """The installed families' entry points, read once a process (a scan of every installed
    distribution's metadata)."""
    return tuple(metadata.entry_points(group=GROUP))


def _installed() -> dict[str, str]:
    return {ep.name: ep.value for ep in _entry_points()}


def _announced() -> dict[str, str]:
    pairs = (item.partition("=") for item in os.environ.get(ENV, "").split(";") if "=" in item)
    return {name.strip(): ref.strip() for name, _, ref in pairs}


def registry() -> dict[str, str]:
    """Every family's ``"module:Class"`` by name: announced, installed, then built in (a name
    built in cannot be taken by another)."""
    return {**_announced(), **_installed(), **FAMILIES}


def origin(name: str) -> str:
    """Where family ``name`` comes from: "built in", "installed (DIST)" or "module:Class"."""
    if name in FAMILIES:
        return "built in"
    for ep in _entry_points():
        if ep.name == name:
            return f"installed ({ep.dist.name if ep.dist else 'unknown distribution'})"
    return registry()[name]


def names() -> tuple[str, ...]:
    """The registered families: the built-in ones first, in their order."""
    return tuple(dict.fromkeys([*FAMILIES, *registry()]))


def _import(name: str, ref: str) -> type[VectorField]:
    where = f"model family {name!r}" + (f" ({ref})" if ref != name else "")
    module, _, attr = ref.partition(":")
    if not module or not attr:
        raise FamilyError(f"{where}: not of the form 'module:Class'")
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())            # a module beside the user, as `python -m` finds it
    try:
        cls = getattr(importlib.import_module(module), attr)
    except Exception as e:                      # noqa: BLE001 (any import-time failure is theirs)
        raise FamilyError(f"{where} failed to import: "
                          f"{type(e).__name__}: {e}") from None
    if not (isinstance(cls, type) and issubclass(cls, VectorField)):
        raise FamilyError(f"{where} is not a subclass of "
                          f"symoden_bench.models.base.VectorField")
    if not isinstance(getattr(cls, "family", None), str) or not cls.family:
        raise FamilyError(f"{where} sets no class attribute 'family'")
    if getattr(cls.preset, "__func__", None) is VectorField.preset.__func__:
        raise FamilyError(f"{where} does not implement preset(task)")
    if cls.forward is VectorField.forward:
        raise FamilyError(f"{where} does not implement forward(x, u)")
    return cls


def resolve(name: str) -> str:
    """The registered name of family ``name``: a name as it is, or a ``"module:Class"`` string,
    which is imported, checked and announced (`ENV`) under its class's ``family``."""
    if not isinstance(name, str):
        raise FamilyError(f"a model family is a name or 'module:Class', got {name!r}")
    known = registry()
    if name in known:
        return name
    if ":" not in name:
        raise FamilyError(f"unknown model family {name!r}; known families: {', '.join(names())} "
                          f"(or 'module:Class')")
    family = _import(name, name).family
    if family in known and known[family] != name:
        raise FamilyError(f"model family {name}: its name {family!r} is already {origin(family)}'s")
    if family not in known:
        os.environ[ENV] = ";".join(filter(None, [os.environ.get(ENV, ""), f"{family}={name}"]))
    return family


def get(name: str) -> type[VectorField]:
    """The class of family ``name`` (a name or ``"module:Class"``)."""
    name = resolve(name)
    cls = _import(name, registry()[name])
    if cls.family != name:
        raise FamilyError(f"model family {name!r} ({registry()[name]}) calls itself "
                          f"{cls.family!r}: its class attribute 'family' must be its name")
    return cls


def supports(name: str, task) -> bool:
    """Whether family ``name`` can be built for ``task`` (a task or its name)."""
    try:
        get(name).check_supports(Geometry.of(_task(task)))
    except UnsupportedTask:
        return False
    return True


def _task(task):
    from symoden_bench import tasks
    return tasks.get(task) if isinstance(task, str) else task


def build(name: str, task, **arch) -> VectorField:
    """Family ``name`` (a name or 'module:Class') for ``task`` (a `symoden_bench.tasks.Task` or
    its name) with the paper's widths, overridden by ``arch``; checked by one forward pass."""
    task = _task(task)
    cls = get(name)
    geometry = Geometry.of(task)
    try:
        cls.check_supports(geometry)
    except UnsupportedTask as e:
        raise UnsupportedTask(f"{e} (task {task.name})") from None
    model = cls(geometry, **{**cls.preset(task), **arch})
    model.task = task.name
    _probe(model, task)
    return model


def check(name: str, task, **arch) -> None:
    """Raise what `build` would raise, without computing any weights: the model is built and
    probed on torch's meta device (shapes only), and on the CPU only where that fails (a
    family's code that needs values), so that the error is the real one."""
    try:
        with torch.device("meta"):
            build(name, task, **arch)
    except Exception:                                   # noqa: BLE001 (re-raised by the CPU build)
        build(name, task, **arch)


def _probe(model: VectorField, task) -> None:
    """One forward pass on two states: dx/dt must be (2, obs_dim), finite."""
    G = model.geometry
    p = next(model.parameters(), None)
    x = torch.zeros(2, G.obs_dim, dtype=p.dtype if p is not None else torch.float32)
    x[:, G.n:G.n + G.m] = 1.0                           # cos phi = 1 on the circle
    u = torch.zeros(2, G.nu, dtype=x.dtype)
    where = f"model family {model.family!r} on {task.name}"
    try:
        with torch.no_grad():
            out = model(x, u)
    except Exception as e:                              # noqa: BLE001
        raise FamilyError(f"{where}: forward(x, u) failed on x {tuple(x.shape)}, u "
                          f"{tuple(u.shape)}: {type(e).__name__}: {e}") from None
    if not isinstance(out, torch.Tensor) or tuple(out.shape) != (2, G.obs_dim):
        shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise FamilyError(f"{where}: forward(x, u) returned {shape}, expected (B, obs_dim) = "
                          f"(2, {G.obs_dim})")
    if out.device.type != "meta" and not torch.isfinite(out).all():
        raise FamilyError(f"{where}: forward(x, u) returned non-finite values at rest")


def build_from_spec(spec: dict) -> VectorField:
    """The model a `VectorField.spec` describes (untrained: load a state dict into it)."""
    model = get(spec["family"])(Geometry(**spec["geometry"]), **spec["arch"])
    model.task = spec.get("task")
    return model


def save(model: VectorField, path) -> None:
    """A checkpoint loadable with ``torch.load(path, weights_only=True)``; the same weights give
    the same bytes, whatever the file is called."""
    # torch.save to a path names the zip's records after the file (a temporary name when it is
    # written atomically), so the same model got a new SHA-256, and its cells a new id, each time
    buf = io.BytesIO()
    torch.save({"spec": model.spec(), "state_dict": model.state_dict()}, buf)
    Path(path).write_bytes(buf.getvalue())


def load(path, map_location="cpu") -> VectorField:
    ckpt = torch.load(path, map_location=map_location, weights_only=True)
    model = build_from_spec(ckpt["spec"])
    model.load_state_dict(ckpt["state_dict"])
    return model


__all__ = ["FAMILIES", "GROUP", "ENV", "FamilyError", "registry", "origin", "names", "resolve",
           "get", "supports", "build", "check", "build_from_spec", "save", "load",
           "SymODEN", "Unstructured", "Dissipative", "Naive", "Geometric", "HNN", "LNN", "DeLaN",
           "UnsupportedTask"]


def __getattr__(name: str):
    # the families' classes by their class names (models.SymODEN, models.HNN, ...)
    for family, where in FAMILIES.items():
        if where.endswith(f":{name}"):
            return get(family)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
