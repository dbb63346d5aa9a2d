"""Rendering on the CPU with MuJoCo's renderer: a two-frame filmstrip and a short GIF."""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys

import pytest

PIL = pytest.importorskip("PIL", reason="rendering writes images with Pillow (extra 'render')")

needs_osmesa = pytest.mark.skipif(
    ctypes.util.find_library("OSMesa") is None,
    reason="no OSMesa GL backend for MuJoCo's CPU renderer (apt-get install -y libosmesa6)",
)


@needs_osmesa
def test_two_frame_filmstrip_and_gif(tmp_path):
    """A separate process, so that MUJOCO_GL=osmesa is set before MuJoCo is first imported."""
    strip, gif = tmp_path / "strip.png", tmp_path / "trial.gif"
    argv = [
        sys.executable, "-m", "wheelleg_mjx.render", "--policy", "regular", "--scene", "beams",
        "--max-trial-time", "0.6", "--frames", "2", "--width", "160", "--height-px", "90",
        "--filmstrip", str(strip), "--video", str(gif), "--speed", "0.5",
    ]  # fmt: skip
    env = {**os.environ, "MUJOCO_GL": "osmesa"}
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    from PIL import Image

    with Image.open(strip) as img:
        assert img.size == (2 * 160 + 4, 90)
        pixels = img.convert("L").getextrema()
        assert pixels[1] - pixels[0] > 50  # a picture, not a blank buffer
    with Image.open(gif) as video:
        assert video.n_frames == 13  # t = 0 and every 1/20 s of simulated time for 0.6 s
        assert video.size == (160, 90)


def test_bad_render_flags_exit_2(capsys):
    from wheelleg_mjx import render

    capsys.readouterr()  # the first import's notes
    for argv in (
        ["--policy", "rule", "--scene", "beams"],
        ["--policy", "rule", "--scene", "beams", "--filmstrip", "a.png", "--frames", "9"],
        ["--policy", "rule", "--scene", "beams", "--video", "a.avi"],
        ["--policy", "rule", "--scene", "beams", "--video", "a.gif", "--width", "5000"],
    ):
        with pytest.raises(SystemExit) as e:
            render.main(argv)
        assert e.value.code == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_no_gl_backend_is_a_one_line_error_before_the_trial():
    """GLFW with no display cannot open a context: render says so and exits 2 (no traceback)."""
    argv = [
        sys.executable, "-m", "wheelleg_mjx.render", "--policy", "rule", "--scene", "beams",
        "--filmstrip", "never-written.png",
    ]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "OpenGL" in lines[0], done.stderr[-2000:]
    assert "libosmesa6" in lines[0]
