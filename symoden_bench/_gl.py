"""MuJoCo's off-screen GL backend, chosen in this one place before anything imports mujoco
(MuJoCo reads ``MUJOCO_GL`` once, at its first import; under ``osmesa`` without libOSMesa the
import itself fails).

Order: the user's ``MUJOCO_GL`` if set; else EGL where libEGL loads (Mesa's llvmpipe renders on
any CPU); else OSMesa where libOSMesa loads; else EGL, and rendering raises `RenderError` naming
the Debian packages to install.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

PACKAGES = {"egl": "libegl1 libgl1-mesa-dri", "osmesa": "libosmesa6"}
_LIBS = {"egl": ("EGL", "libEGL.so.1"), "osmesa": ("OSMesa", "libOSMesa.so.8")}


class RenderError(RuntimeError):
    """Off-screen rendering is not possible here (no working GL backend)."""


def loads(backend: str) -> bool:
    """Whether the shared library behind ``backend`` loads in this process."""
    name, soname = _LIBS[backend]
    for candidate in (ctypes.util.find_library(name), soname):
        if candidate:
            try:
                ctypes.CDLL(candidate)
                return True
            except OSError:
                continue
    return False


_too_late = False


def choose() -> str:
    """Set ``MUJOCO_GL`` (unless the user did) and return it."""
    global _too_late
    if not os.environ.get("MUJOCO_GL"):
        # mujoco imported before us has already read the (unset) variable: its default (glfw)
        # needs a display, so off-screen rendering will fail; say so when it does
        _too_late = "mujoco" in sys.modules
        os.environ["MUJOCO_GL"] = next((b for b in ("egl", "osmesa") if loads(b)), "egl")
    return os.environ["MUJOCO_GL"]


def hint() -> str:
    """What to install for the backend in use, for error messages."""
    if _too_late:
        return ("mujoco was imported before symoden_bench, with MUJOCO_GL unset, so MuJoCo "
                "took its default GL backend (glfw, which needs a display): import symoden_bench "
                "before mujoco, or set MUJOCO_GL=egl in the environment")
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    need = PACKAGES.get(backend, PACKAGES["egl"])
    return (f"MUJOCO_GL={backend} could not create an off-screen GL context; install it with "
            f"'apt-get install -y {need}' (or 'apt-get install -y {PACKAGES['osmesa']}' and set "
            f"MUJOCO_GL=osmesa before Python starts)")
