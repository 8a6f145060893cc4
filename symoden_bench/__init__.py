"""symoden-bench: a benchmark for learning controlled Hamiltonian dynamics (SymODEN, ICLR 2020).

Importing the package chooses MuJoCo's off-screen GL backend (``MUJOCO_GL``: the user's if set,
else EGL, else OSMesa where only that loads; see `symoden_bench._gl`): MuJoCo reads the variable
once, when it is first imported, so it must be set before anything imports ``mujoco``.
"""

from symoden_bench import _gl

_gl.choose()

__version__ = "0.1.0"


def __getattr__(name: str):
    # ``symoden_bench.systems`` on first use, not on import: the command line's --help and the
    # results store need neither MuJoCo nor torch
    if name == "systems":
        import importlib
        return importlib.import_module("symoden_bench.systems")
    raise AttributeError(f"module 'symoden_bench' has no attribute {name!r}")


__all__ = ["systems", "__version__"]
