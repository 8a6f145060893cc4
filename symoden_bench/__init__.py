"""symoden-bench: a benchmark for learning controlled Hamiltonian dynamics (SymODEN, ICLR 2020).

Importing the package chooses MuJoCo's off-screen GL backend (``MUJOCO_GL``: the user's if set,
else EGL, else OSMesa where only that loads; see `symoden_bench._gl`): MuJoCo reads the variable
once, when it is first imported, so it must be set before anything imports ``mujoco``.
"""

from symoden_bench import _gl

_gl.choose()

__version__ = "0.1.0"

from symoden_bench import systems  # noqa: E402  (after MUJOCO_GL on purpose)

__all__ = ["systems", "__version__"]
