"""symoden-bench: a benchmark for learning controlled Hamiltonian dynamics (SymODEN, ICLR 2020).

Importing the package chooses MuJoCo's off-screen GL backend (``MUJOCO_GL=egl`` unless the
user set one): MuJoCo reads the variable once, when it is first imported, so it must be set
before anything imports ``mujoco``.
"""

import os as _os

_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

from symoden_bench import systems  # noqa: E402  (after MUJOCO_GL on purpose)

__all__ = ["systems", "__version__"]
