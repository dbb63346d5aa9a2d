"""Pictures of one trial: a filmstrip PNG of a crossing (like Fig. 4) and a GIF or MP4 video.

    MUJOCO_GL=osmesa python -m wheelleg_mjx.render --policy rule --scene training --yaw 0 \\
        --filmstrip crossing.png --video crossing.gif

The trial runs in C MuJoCo exactly as :mod:`wheelleg_mjx.evaluate` runs it; the robot's state
is recorded at the video's frame rate and drawn afterwards with MuJoCo's own renderer, from a
camera that follows the chassis. Each frame shows the time and the action being held (the
paper's numbering, 1..7). MuJoCo needs an OpenGL backend: ``MUJOCO_GL=osmesa`` on a CPU
(Debian: ``apt-get install -y libosmesa6``), ``MUJOCO_GL=egl`` on a GPU machine; when unset,
this module picks ``egl`` where an NVIDIA driver is present and ``osmesa`` elsewhere. Writing
the images needs Pillow (``pip install -e ".[render]"``); MP4 also needs ``imageio[ffmpeg]``.
"""

from __future__ import annotations

import os
import pathlib

# MuJoCo reads MUJOCO_GL when it is first imported: choose before importing it.
os.environ.setdefault("MUJOCO_GL", "egl" if pathlib.Path("/dev/nvidia0").exists() else "osmesa")

import dataclasses  # noqa: E402
import sys  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from typing import Any, NamedTuple  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wheelleg_mjx import configure_jax  # noqa: E402
from wheelleg_mjx import controller as ctl  # noqa: E402
from wheelleg_mjx import evaluate as ev  # noqa: E402
from wheelleg_mjx.cli import Parser, add_set_flag  # noqa: E402
from wheelleg_mjx.serial import SerialRobot  # noqa: E402

FRAME_RANGE = (2, 8)  # filmstrip frames: the test draws 2, Fig. 4 has 5
MAX_SIZE = (960, 540)  # px: the scenes' offscreen buffer (scenes.scene_xml)


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """The follow camera: it looks at the chassis from behind and to the left."""

    distance: float = 2.2  # m
    azimuth: float = 60.0  # deg, MuJoCo's convention (90: looking along +y, from the right)
    elevation: float = -22.0  # deg
    height: float = 0.15  # m, height of the point looked at
    lead: float = 0.35  # m, how far ahead of the chassis the camera looks


class Snapshot(NamedTuple):
    """The robot's state at one video frame."""

    time: float  # s since the trial started
    qpos: np.ndarray
    action: int  # physical id held at that moment


def record(
    controller: ev.Controller,
    case: ev.Case,
    evaluator: ev.Evaluator,
    fps: float,
) -> tuple[dict[str, Any], list[Snapshot]]:
    """Run one trial and keep the state every 1/``fps`` s: (the evaluation result, frames)."""
    dt = evaluator.config.robot.timestep
    every = max(1, int(round(1.0 / (fps * dt))))
    frames: list[Snapshot] = []
    held = {"action": ctl.ADVANCE, "steps": 0}

    def on_decision(robot: SerialRobot, action: int) -> None:
        held["action"] = action
        if not frames:
            frames.append(Snapshot(0.0, robot.d.qpos.copy(), action))

    def on_step(robot: SerialRobot) -> None:
        held["steps"] += 1
        if held["steps"] % every == 0:
            frames.append(Snapshot(held["steps"] * dt, robot.d.qpos.copy(), held["action"]))

    result = evaluator.run(controller, case, on_step=on_step, on_decision=on_decision)
    return result, frames


class FrameDrawer:
    """Draws snapshots of one scene with MuJoCo's renderer and writes the caption with Pillow."""

    def __init__(self, m: mujoco.MjModel, width: int, height: int, camera: CameraConfig):
        self.m, self.d = m, mujoco.MjData(m)
        self.renderer = mujoco.Renderer(m, height, width)
        self.camera = camera
        self.cam = mujoco.MjvCamera()
        self.cam.distance, self.cam.azimuth = camera.distance, camera.azimuth
        self.cam.elevation = camera.elevation

    def close(self) -> None:
        self.renderer.close()

    def draw(self, snap: Snapshot, caption: str) -> np.ndarray:
        """``[H, W, 3]`` uint8 image of the robot at ``snap``, captioned."""
        from PIL import Image, ImageDraw

        self.d.qpos[:] = snap.qpos
        mujoco.mj_forward(self.m, self.d)
        c = self.camera
        self.cam.lookat[:] = (snap.qpos[0] + c.lead, snap.qpos[1], c.height)
        self.renderer.update_scene(self.d, camera=self.cam)
        img = Image.fromarray(self.renderer.render())
        draw = ImageDraw.Draw(img)
        size = max(10, img.height // 18)
        font = _font(size)
        box = draw.textbbox((6, 4), caption, font=font)
        draw.rectangle((box[0] - 4, box[1] - 3, box[2] + 4, box[3] + 3), fill=(255, 255, 255))
        draw.text((6, 4), caption, fill=(20, 20, 20), font=font)
        return np.asarray(img)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has one bitmap size
        return ImageFont.load_default()


def caption(snap: Snapshot) -> str:
    """``t 12.3 s  action 5: free RR`` (the paper's action numbers)."""
    a = snap.action
    return f"t {snap.time:4.1f} s  action {a + 1}: {ctl.ACTION_NAMES[a]}"


def filmstrip_frames(frames: Sequence[Snapshot], n: int) -> list[Snapshot]:
    """``n`` snapshots evenly spaced in time from the first to the last."""
    idx = np.linspace(0, len(frames) - 1, n).round().astype(int)
    return [frames[i] for i in idx]


def filmstrip(images: Sequence[np.ndarray], columns: int | None = None) -> np.ndarray:
    """The images side by side (``columns`` per row, default all in one row), 4 px apart."""
    columns = columns or len(images)
    h, w, _ = images[0].shape
    rows = -(-len(images) // columns)
    gap = 4
    out = np.full(
        (rows * h + (rows - 1) * gap, columns * w + (columns - 1) * gap, 3), 255, np.uint8
    )
    for k, img in enumerate(images):
        r, c = divmod(k, columns)
        out[r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = img
    return out


def write_png(path: pathlib.Path, image: np.ndarray) -> None:
    """A palette PNG (the renders have few colours: a third of the RGB file's size)."""
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    img = Image.fromarray(image).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    img.save(path, optimize=True)


def write_video(path: pathlib.Path, images: Sequence[np.ndarray], fps: float) -> None:
    """An animated GIF (Pillow) or, for ``.mp4``, an H.264 video (imageio with ffmpeg)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".mp4":
        import imageio.v2 as imageio

        imageio.mimwrite(path, list(images), fps=fps, macro_block_size=1)
        return
    from PIL import Image

    frames = [
        Image.fromarray(i).quantize(colors=128, method=Image.Quantize.MEDIANCUT) for i in images
    ]
    frames[0].save(
        path,
        save_all=True,
        append_images=frames[1:],
        duration=int(round(1000 / fps)),
        loop=0,
        optimize=True,
    )


def _missing_writer(video: pathlib.Path | None) -> str | None:
    """What to install for the requested outputs, or None."""
    try:
        import PIL  # noqa: F401
    except ImportError:
        return 'writing images needs Pillow: pip install -e ".[render]"'
    if video is not None and video.suffix.lower() == ".mp4":
        try:
            import imageio.v2  # noqa: F401
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            return "MP4 needs imageio[ffmpeg] (pip install 'imageio[ffmpeg]'); or write a .gif"
    return None


def _missing_gl() -> str | None:
    """Why MuJoCo's renderer cannot open an OpenGL context here, or None.

    Probed on an empty model before the trial runs, so that a machine without a GL backend
    says so at once instead of after the simulation."""
    try:
        with warnings.catch_warnings():  # GLFW warns before it fails: the error says it all
            warnings.simplefilter("ignore")
            probe = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 16, 16)
    except Exception as e:  # noqa: BLE001 (any backend failure has the same remedy)
        text = str(e).strip()
        reason = text.splitlines()[0].split(",")[0][:120] if text else type(e).__name__
        return (
            f"MuJoCo's renderer could not open an OpenGL context with "
            f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')} ({reason}); on a CPU: "
            "apt-get install -y libosmesa6 and MUJOCO_GL=osmesa, on an NVIDIA GPU: MUJOCO_GL=egl"
        )
    probe.close()
    return None


def _parser() -> Parser:
    p = Parser(
        prog="python -m wheelleg_mjx.render",
        description="Render one trial of a policy on a scene: a filmstrip PNG and a GIF or "
        "MP4 with a follow camera and the active action on each frame.",
    )
    ev.add_policy_flags(p)
    ev.add_scene_flags(p, suite=False)
    p.add_argument("--filmstrip", type=pathlib.Path, help="PNG to write the filmstrip to")
    p.add_argument("--video", type=pathlib.Path, help="GIF or MP4 to write the video to")
    p.add_argument("--frames", type=int, default=6, help="filmstrip frames, 2-8 (default 6)")
    p.add_argument("--columns", type=int, default=None, help="filmstrip frames per row")
    p.add_argument("--fps", type=float, default=10.0, help="video frames per second (default 10)")
    p.add_argument("--speed", type=float, default=2.0, help="video time-lapse factor (default 2)")
    p.add_argument("--width", type=int, default=480, help="frame width in px (default 480)")
    p.add_argument("--height-px", type=int, default=270, help="frame height in px (default 270)")
    p.add_argument("--seed", type=int, default=0, help="the random policy's seed")
    p.add_argument(
        "--max-trial-time",
        type=float,
        default=None,
        help="seconds before the trial ends as a time-out (default: learner.eval_trial_time, 60 s)",
    )
    add_set_flag(p)
    return p


def main(argv: list[str] | None = None) -> int:
    configure_jax()
    p = _parser()
    args = p.parse_args(argv)
    try:
        if args.filmstrip is None and args.video is None:
            raise ev.UsageError("give --filmstrip PNG, --video GIF/MP4, or both")
        lo, hi = FRAME_RANGE
        if not lo <= args.frames <= hi:
            raise ev.UsageError(f"--frames must be in [{lo}, {hi}], got {args.frames}")
        if args.columns is not None and not 1 <= args.columns <= args.frames:
            raise ev.UsageError(f"--columns must be in [1, --frames], got {args.columns}")
        if not (0 < args.fps <= 60 and 0 < args.speed <= 20):
            raise ev.UsageError("--fps must be in (0, 60] and --speed in (0, 20]")
        if not (16 <= args.width <= MAX_SIZE[0] and 16 <= args.height_px <= MAX_SIZE[1]):
            raise ev.UsageError(f"frames can be at most {MAX_SIZE[0]}x{MAX_SIZE[1]} px")
        if args.video is not None and args.video.suffix.lower() not in (".gif", ".mp4"):
            raise ev.UsageError(f"--video must end in .gif or .mp4, got {args.video}")
        if (problem := _missing_writer(args.video) or _missing_gl()) is not None:
            raise ev.UsageError(problem)
        (case,) = ev.cases_from_flags(args)
        case = dataclasses.replace(case, seed=args.seed)
        factory, config, name = ev.controller_from_flags(args)
        config = ev.config_with_flags(config, args)
    except ev.UsageError as e:
        p.error(str(e))
    evaluator = ev.Evaluator(config)
    # Record at the video's rate in simulated time: --speed times faster than real time.
    result, frames = record(factory(case.seed), case, evaluator, args.fps / args.speed)
    env, _, _ = evaluator.robot(case)
    drawer = FrameDrawer(env.mj_model, args.width, args.height_px, CameraConfig())
    try:
        print(
            f"{name} on {case.label}: {result['outcome']} after {result['time_s']:.1f} s",
            file=sys.stderr,
        )
        if args.filmstrip is not None:
            picks = filmstrip_frames(frames, args.frames)
            strip = filmstrip([drawer.draw(s, caption(s)) for s in picks], args.columns)
            write_png(args.filmstrip, strip)
            print(f"wrote {args.filmstrip} ({len(picks)} frames)")
        if args.video is not None:
            write_video(args.video, [drawer.draw(s, caption(s)) for s in frames], args.fps)
            print(f"wrote {args.video} ({len(frames)} frames, {args.fps:g} fps)")
    finally:
        drawer.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
