"""Closed-loop control of the true MuJoCo systems from any model, the true one or a learned
family's: scenarios, the model interface of controllers, the laws, the one episode loop, and the
control benchmark.

    >>> from symoden_bench import closedloop as C
    >>> s = C.scenarios.get("pendulum-swingup-u2")
    >>> cm = C.ControlModel.truth(s.domain)              # or C.ControlModel.learned(model, ...)
    >>> ctrl = C.SwingUpLQR(cm, u_max=2.0)               # or C.MPPICatch(cm, u_max=2.0)
    >>> ep = C.run_episodes(ctrl, s.domain, s.env_task, seeds=range(5), **s.options)
    >>> ep.reached, ep.held, ep.returns

Modules: `scenarios` (the tagged registry), `model` (`ControlModel`: what a controller may ask
of a model), the laws `shaping` (energy shaping), `swingup` (energy pumping and the LQR catch)
and `mpc` (MPPI), `episode` (the closed loop), `record` (an episode's figure and video),
`cells` (a cell, and which cells to run), `cellstore` (a cell as a record of a results store),
`table` (the benchmark in a store, the ``control-bench`` command), `page` (its report sections). The success
rule is `symoden_bench.envs.success`. python-control is imported as ``import control as ct``.
"""

import importlib

_EXPORTS = {
    "Episodes": "episode", "run_episodes": "episode", "ControlModel": "model",
    "Linearization": "model", "ModelLacks": "model", "TaskMismatch": "model",
    "domain_task": "model", "MPPI": "mpc", "MPPICatch": "mpc", "EnergyShaping": "shaping",
    "LQR": "swingup", "EnergyPump": "swingup", "SwingUpLQR": "swingup"}
"""Public names and their modules, imported when first used: `scenarios` alone (for the command
line's choices) imports neither torch nor MuJoCo."""

CONTROLLER_NAMES = ("energy-shaping", "swingup-lqr", "mppi-lqr", "policy")
"""Every controller's name (``policy``: a model-free family's own)."""


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    if name == "CONTROLLERS":
        return {"energy-shaping": __getattr__("EnergyShaping"),
                "swingup-lqr": __getattr__("SwingUpLQR"), "mppi-lqr": __getattr__("MPPICatch")}
    if name in ("scenarios", "episode", "model", "mpc", "shaping", "swingup", "record", "cells",
                "cellstore", "table", "page"):
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["CONTROLLERS", "CONTROLLER_NAMES", *_EXPORTS, "scenarios"]
