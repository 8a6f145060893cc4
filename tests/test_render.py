"""Off-screen video: frames that show the system, files that decode back to what was written,
a GL backend chosen in one place, and no partial file left behind."""

import os
import subprocess
import sys

import imageio.v3 as iio
import mujoco
import numpy as np
import pytest

from symoden_bench import _gl, render, systems
from symoden_bench.closedloop import record
from symoden_bench.cli import main


@pytest.fixture(scope="module")
def swing():
    return record.trajectory(record.run_scenario("pendulum-swingup"), "pendulum-swingup")


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_video_decodes_to_the_frames_written(swing, tmp_path, suffix):
    s = systems.load("pendulum")
    q = swing.q[::5]                                                 # 41 frames
    frames = render.frames(s, q, labels=render.time_labels(swing.t[::5], swing.u[::5]),
                           width=320, height=240)
    assert frames.shape == (41, 240, 320, 3) and frames.dtype == np.uint8
    path = render.write_video(tmp_path / f"swing{suffix}", frames, fps=4)
    back = iio.imread(path, index=None)
    assert back.shape[:3] == (41, 240, 320)
    assert all(f.std() > 10 for f in back)                              # not blank
    # the pendulum moves: hanging and upright frames differ where the rod is
    assert np.abs(back[0].astype(float) - back[-1].astype(float)).mean() > 1
    assert [p.name for p in tmp_path.iterdir()] == [path.name]         # no temporary left


def test_ghost_is_drawn_translucent(swing):
    s = systems.load("pendulum")
    q = swing.q[150:152]
    plain = render.frames(s, q, width=160, height=120)
    ghost = render.frames(s, q, ghost_q=q * 0, width=160, height=120)   # ghost hangs down
    assert np.abs(plain.astype(int) - ghost.astype(int)).sum() > 0


def test_bad_input_and_no_partial_file(tmp_path):
    s = systems.load("pendulum")
    with pytest.raises(ValueError, match=r"q must have shape \(T, 1\)"):
        render.frames(s, np.zeros((3, 2)))
    with pytest.raises(OSError, match="not a writable folder"):
        render.write_video(tmp_path / "missing" / "v.mp4", np.zeros((2, 16, 16, 3), np.uint8))
    with pytest.raises(ValueError, match=r"must end in .mp4 or .gif"):
        render.write_video(tmp_path / "v.avi", np.zeros((2, 16, 16, 3), np.uint8))
    bad = [np.zeros((16, 16, 3), np.uint8), np.zeros((32, 16, 3), np.uint8)]  # sizes differ
    with pytest.raises(ValueError, match="equal"):
        render.write_video(tmp_path / "v.mp4", bad)
    assert list(tmp_path.iterdir()) == []


def test_a_failure_midway_leaves_no_file(tmp_path, monkeypatch):
    import imageio.v2 as imageio
    real = imageio.get_writer

    def failing(*a, **k):
        w = real(*a, **k)
        calls = {"n": 0}
        append = w.append_data

        def append_data(f):
            calls["n"] += 1
            if calls["n"] == 3:
                raise OSError("disk full")
            append(f)
        w.append_data = append_data
        return w
    monkeypatch.setattr(imageio, "get_writer", failing)
    with pytest.raises(OSError, match="disk full"):
        render.write_video(tmp_path / "v.mp4", np.zeros((5, 16, 16, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_no_gl_names_the_packages(monkeypatch):
    def broken(*a, **k):
        raise mujoco.FatalError("gladLoadGL error")
    monkeypatch.setattr(mujoco, "Renderer", broken)
    with pytest.raises(_gl.RenderError, match="apt-get install -y libegl1 libgl1-mesa-dri"):
        render.frames(systems.load("pendulum"), np.zeros((1, 1)))


@pytest.mark.skipif(not _gl.loads("osmesa"), reason="libOSMesa is not installed (libosmesa6)")
def test_osmesa_renders_too(tmp_path):
    code = ("import symoden_bench, os, numpy as np; from symoden_bench import render, systems;"
            "f = render.frames(systems.load('acrobot'), np.array([[2.0, 1.0]] * 3), width=160,"
            " height=120); print(os.environ['MUJOCO_GL'], f.shape, round(float(f.std()), 1))")
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    env["MUJOCO_GL"] = "osmesa"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    backend, rest = out.stdout.split(" ", 1)
    assert backend == "osmesa" and "(3, 120, 160, 3)" in rest and float(rest.split()[-1]) > 10


def test_cli_control_writes_plot_and_video(tmp_path, capsys):
    plot, video = tmp_path / "c.png", tmp_path / "c.mp4"
    assert main(["control", "--scenario", "cartpole-fa-upright", "--plot", str(plot),
                 "--video", str(video)]) == 0
    out = capsys.readouterr().out
    assert "held: True" in out and "peak |u|" in out and "K_d = 3 on p" in out
    assert plot.read_bytes()[:4] == b"\x89PNG"
    assert iio.imread(video, index=None).shape[0] == 401
    assert main(["control", "--scenario", "cartpole-fa-upright", "--K-d", "4"]) == 0
    assert "K_d = 4 on p" in capsys.readouterr().out
    with pytest.raises(SystemExit):                     # no scenario for the underactuated task
        main(["control", "--task", "cartpole", "--plot", str(plot)])


def test_frames_draw_the_environments_physics():
    from symoden_bench import envs
    q = np.array([[0.3], [2.0]])
    by_system = render.frames(systems.load("pendulum"), q, width=160, height=120)
    by_env = render.frames(envs.load("pendulum", "swingup"), q, width=160, height=120)
    np.testing.assert_array_equal(by_system, by_env)
    with pytest.raises(ValueError, match=r"q must have shape \(T, 2\)"):
        render.frames(envs.load("cartpole", "swingup"), q)
