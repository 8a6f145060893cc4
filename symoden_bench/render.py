"""Off-screen video of the systems: frames from ``mujoco.Renderer`` (GL backend chosen at
``import symoden_bench``, see `symoden_bench._gl`), a text overlay (time, control), an optional
translucent ghost of a second configuration (a learned model's open-loop prediction) beside the
true system, written as mp4 (imageio-ffmpeg) or gif. A video file appears only when complete.

    >>> from symoden_bench import envs, render, systems
    >>> frames = render.frames(envs.load("pendulum", "swingup"), q, ghost_q=q_pred, labels=labels)
    >>> frames = render.frames(systems.load("pendulum"), q)     # the same, through its environment
    >>> render.write_video("swingup.mp4", frames, fps=20)

The scene is the physics of the system's environment (`symoden_bench.envs`, a dm_control
`Physics` of the project's MJCF): what is drawn is what the controllers step.
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np

from symoden_bench._gl import RenderError, gl_off, hint
from symoden_bench._io import atomic_path

GHOST_ALPHA = 0.3


def _renderer(model, width: int, height: int):
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:             # no GL context: the error type depends on the backend
        if gl_off():
            raise RenderError(hint()) from None
        raise RenderError(f"{hint()} ({type(e).__name__}: {e})") from e


def label(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` (H, W, 3) uint8 with ``text`` in white on a black box, top left."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle((0, 0, 8 + 7 * len(text), 18), fill=(0, 0, 0))
    draw.text((4, 3), text, fill=(255, 255, 255))
    return np.asarray(img)


def mj_model(source):
    """The ``mujoco.MjModel`` to draw: of a dm_control environment or `Physics`
    (`symoden_bench.envs`), or of a system (`symoden_bench.systems`) through its environment's
    Physics, the same MJCF file."""
    physics = getattr(source, "physics", source)
    if hasattr(getattr(physics, "model", None), "ptr"):
        return physics.model.ptr
    from symoden_bench.envs import Physics
    return Physics.of_system(source.name).model.ptr


def frames(source, q, *, ghost_q=None, labels=None, width: int = 480, height: int = 360,
           camera: str = "front") -> np.ndarray:
    """RGB frames (T, height, width, 3) uint8 of configurations q (T, nq) of ``source`` (an
    environment, its physics, or a system: `mj_model`); ``ghost_q`` (T, nq) drawn translucent in
    the same scene; ``labels`` one string per frame, top left."""
    m = mj_model(source)
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != m.nq:
        raise ValueError(f"q must have shape (T, {m.nq}), got {q.shape}")
    if ghost_q is not None and np.shape(ghost_q) != q.shape:
        raise ValueError(f"ghost_q must have the shape of q {q.shape}, got {np.shape(ghost_q)}")
    if labels is not None and len(labels) != len(q):
        raise ValueError(f"{len(labels)} labels for {len(q)} frames")
    d, g = mujoco.MjData(m), mujoco.MjData(m)
    opt, pert = mujoco.MjvOption(), mujoco.MjvPerturb()
    out = np.empty((len(q), height, width, 3), dtype=np.uint8)
    r = _renderer(m, width, height)
    try:
        for k in range(len(q)):
            d.qpos[:] = q[k]
            mujoco.mj_forward(m, d)
            r.update_scene(d, camera=camera)
            if ghost_q is not None:
                g.qpos[:] = ghost_q[k]
                mujoco.mj_forward(m, g)
                n0 = r.scene.ngeom
                mujoco.mjv_addGeoms(m, g, opt, pert, mujoco.mjtCatBit.mjCAT_DYNAMIC, r.scene)
                for i in range(n0, r.scene.ngeom):
                    r.scene.geoms[i].rgba[3] = GHOST_ALPHA
            out[k] = r.render()
            if labels is not None:
                out[k] = label(out[k], labels[k])
    finally:
        r.close()
    return out


def write_video(path, video: np.ndarray, fps: float = 20.0) -> Path:
    """Write frames (T, H, W, 3) to ``path`` (.mp4 or .gif), atomically: a partial file is never
    left behind under the final name."""
    import imageio.v2 as imageio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"video path must end in .mp4 or .gif, got {path.name!r}")
    shapes = {np.shape(f) for f in video}
    if len(video) == 0 or len(shapes) != 1 or len(next(iter(shapes))) != 3 \
            or next(iter(shapes))[2] != 3:
        raise ValueError(f"frames must be a non-empty sequence of equal (H, W, 3) images, got "
                         f"shapes {sorted(shapes)}")
    if not path.parent.is_dir() or not os.access(path.parent, os.W_OK):
        raise OSError(f"cannot write the video {path}: {path.parent} is not a writable folder")
    options = (dict(fps=fps, codec="libx264", quality=7, macro_block_size=8) if suffix == ".mp4"
               else dict(duration=1000.0 / fps, loop=0))
    with atomic_path(path) as tmp, imageio.get_writer(tmp, **options) as writer:
        for f in video:                                   # the writer (ffmpeg) ends on error too
            writer.append_data(np.asarray(f, dtype=np.uint8))
    return path


def time_labels(t, u=None) -> list[str]:
    """'t = 1.25 s   u = +0.42' per frame (u of the step that starts at that frame)."""
    out = []
    for k, tk in enumerate(t):
        text = f"t = {tk:5.2f} s"
        if u is not None and len(u):
            uk = np.atleast_1d(u[min(k, len(u) - 1)])
            text += "   u = " + ", ".join(f"{x:+.2f}" for x in uk)
        out.append(text)
    return out


def test_trajectory(task, index: int = 0, steps: int | None = None, model=None, **size):
    """Frames of test trajectory ``index`` of ``task``'s dataset (the MuJoCo ground truth from its
    initial state under its constant u, ``steps`` of dt; default the prediction length), a trained
    ``model``'s open-loop prediction as the ghost. Returns (frames, u (nu,), steps)."""
    from symoden_bench import data, metrics
    ds = data.load(task)
    k = index
    if not 0 <= k < len(ds.test.x):
        raise ValueError(f"--index must be in 0..{len(ds.test.x) - 1}, got {k}")
    steps = steps or task.prediction_points - 1
    u = ds.test.u[k]
    q, v = task.sys.simulate(ds.test.q[k:k + 1, 0], ds.test.v[k:k + 1, 0], u[None], steps,
                             task.dt)
    ghost = None if model is None else metrics.predicted_q(model, task, q[0, 0], v[0, 0], u,
                                                           steps)
    t = task.dt * np.arange(steps + 1)
    video = frames(task.sys, q[0], ghost_q=ghost,
                   labels=time_labels(t, np.repeat(u[None], steps, 0)), **size)
    return video, u, steps
