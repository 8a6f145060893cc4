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
KNOWN = ("egl", "osmesa", "glfw")
"""The GL backends of ``MUJOCO_GL`` that both MuJoCo and dm_control take on Linux (besides their
words for on and off; MuJoCo's ``glx`` is not dm_control's). Case and surrounding spaces are
the user's: the value is passed on as lower case, stripped."""
_SWITCHES = ("disable", "disabled", "off", "false", "0", "enable", "enabled", "on", "true", "1")
_OFF = "_SYMODEN_BENCH_NO_GL"      # why GL was turned off, for this process and its children


def choose() -> str:
    """Set ``MUJOCO_GL`` (unless the user did) and return it. A user's value that cannot work
    (unknown to MuJoCo, or a backend whose library does not load) would make ``import mujoco``
    fail, and with it every command: GL is then turned off (``MUJOCO_GL=disable``), with one
    line on stderr; only rendering needs it, and it raises `RenderError` saying why."""
    global _too_late
    user = os.environ.get("MUJOCO_GL", "")
    backend = user.lower().strip()
    if not backend:
        # mujoco imported before us has already read the (unset) variable: its default (glfw)
        # needs a display, so off-screen rendering will fail; say so when it does
        _too_late = "mujoco" in sys.modules
        os.environ["MUJOCO_GL"] = next((b for b in ("egl", "osmesa") if loads(b)), "egl")
    elif "mujoco" not in sys.modules and _OFF not in os.environ:
        reason = None
        if backend in _LIBS and not loads(backend):
            reason = (f"MUJOCO_GL={user}, but its library ({_LIBS[backend][1]}) does not load; "
                      f"install it with 'apt-get install -y {PACKAGES[backend]}'")
        elif backend not in (*KNOWN, *_SWITCHES):
            reason = (f"MUJOCO_GL={user.strip()} is not a GL backend MuJoCo knows with "
                      f"dm_control ({', '.join(KNOWN)}); set MUJOCO_GL=egl, or unset it to let "
                      f"symoden-bench choose")
        else:
            os.environ["MUJOCO_GL"] = backend      # 'EGL', ' egl': MuJoCo reads only 'egl'
        if reason:
            os.environ[_OFF] = reason
            os.environ["MUJOCO_GL"] = "disable"
            print(f"warning: rendering is unavailable: {reason}", file=sys.stderr)
    return os.environ["MUJOCO_GL"]


def gl_off() -> str | None:
    """Why `choose` turned GL off in this process (or its parent), or None."""
    return os.environ.get(_OFF) or None


def hint() -> str:
    """What to install for the backend in use, for error messages."""
    if os.environ.get(_OFF):
        return os.environ[_OFF]
    if _too_late:
        return ("mujoco was imported before symoden_bench, with MUJOCO_GL unset, so MuJoCo "
                "took its default GL backend (glfw, which needs a display): import symoden_bench "
                "before mujoco, or set MUJOCO_GL=egl in the environment")
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    need = PACKAGES.get(backend, PACKAGES["egl"])
    return (f"MUJOCO_GL={backend} could not create an off-screen GL context; install it with "
            f"'apt-get install -y {need}' (or 'apt-get install -y {PACKAGES['osmesa']}' and set "
            f"MUJOCO_GL=osmesa before Python starts)")
