"""The command lines' shared parser: bad input gets one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Sequence
from typing import Any

MAX_TRIAL_TIME_RANGE = (0.3, 3600.0)  # s: at least one decision period, at most an hour


def max_trial_time_error(seconds: float) -> str | None:
    """The one-line complaint about a ``--max-trial-time`` value, or None if it is valid."""
    lo, hi = MAX_TRIAL_TIME_RANGE
    if math.isfinite(seconds) and lo <= seconds <= hi:
        return None
    return f"--max-trial-time must be in [{lo:g}, {hi:g}] s, got {seconds}"


def temperature_error(t: float) -> str | None:
    """The one-line complaint about a ``--temperature`` value, or None if it is valid."""
    if math.isfinite(t) and t >= 0:
        return None
    return f"--temperature must be >= 0, got {t}"


def add_learner_flags(p: argparse.ArgumentParser, lp: Any) -> None:
    """``--temperature`` and ``--max-trial-time``, shared by the trainers (defaults from ``lp``,
    a :class:`wheelleg_mjx.params.LearnerParams`); check them with :func:`learner_flags_error`."""
    p.add_argument(
        "--temperature",
        type=float,
        default=lp.temperature,
        help=f"Boltzmann temperature t of eq. (6), 0 for greedy (default {lp.temperature})",
    )
    p.add_argument(
        "--max-trial-time",
        type=float,
        default=lp.max_trial_time,
        help=f"seconds before a trial ends as a time-out (default {lp.max_trial_time})",
    )


def learner_flags_error(args: argparse.Namespace) -> str | None:
    """The first problem with the flags of :func:`add_learner_flags`, or None."""
    return temperature_error(args.temperature) or max_trial_time_error(args.max_trial_time)


# Parameters that have a flag of their own, and what to use instead of --set for them.
SET_BY_FLAG = {
    "learner.temperature": "--temperature",
    "learner.max_trial_time": "--max-trial-time",
    "learner.eval_trial_time": "--eval-trial-time (train, reproduce) or --max-trial-time "
    "(evaluate, fig6, render)",
    "track.yaw": "--yaw-max (each trial draws its own step yaw)",
}
SET_SECTIONS = ("robot", "control", "learner", "track")


def add_set_flag(p: argparse.ArgumentParser) -> None:
    """``--set SECTION.NAME=VALUE``, repeatable; apply it with :func:`apply_overrides`."""
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.NAME=VALUE",
        help="change one parameter of docs/parameters.md (sections: robot, control, learner, "
        "track), e.g. --set control.k_omega=1 --set robot.wheel_mass=0.3; repeatable, "
        "recorded in the run's config",
    )


def _parse_like(default: Any, raw: str) -> Any:
    """``raw`` as a value of ``default``'s type (bool, int, str, finite float); else ValueError."""
    if isinstance(default, bool):
        words = {"true": True, "1": True, "false": False, "0": False}
        if raw.lower() not in words:
            raise ValueError(f"{raw!r} is not true or false")
        return words[raw.lower()]
    if isinstance(default, int):
        return int(raw)
    if isinstance(default, str):
        return raw
    value = float(raw)
    if not math.isfinite(value):
        raise ValueError(f"{raw!r} is not a finite number")
    return value


def apply_overrides(env_config: Any, assignments: Sequence[str]) -> Any:
    """``env_config`` (a :class:`wheelleg_mjx.env.EnvConfig`) with each ``SECTION.NAME=VALUE``
    of ``assignments`` applied, in order. ValueError with a one-line message on a malformed
    assignment, an unknown section or name, a value of the wrong type, or a robot or track
    that MuJoCo cannot compile."""
    import mujoco

    from wheelleg_mjx.model import scenes

    sections = {name: getattr(env_config, name) for name in SET_SECTIONS}
    for text in assignments:
        key, eq, raw = text.partition("=")
        key = key.strip()
        section, dot, name = key.partition(".")
        if not (eq and dot and name and raw.strip()):
            raise ValueError(f"--set {text!r}: expected SECTION.NAME=VALUE, e.g. control.k_omega=1")
        if section not in sections:
            raise ValueError(
                f"--set {text!r}: no section {section!r} (one of {', '.join(sections)})"
            )
        fields = {f.name: f for f in dataclasses.fields(sections[section])}
        if name not in fields:
            raise ValueError(
                f"--set {text!r}: {section} has no parameter {name!r} "
                "(docs/parameters.md lists them)"
            )
        if key in SET_BY_FLAG:
            raise ValueError(f"--set {text!r}: use {SET_BY_FLAG[key]}")
        try:
            value = _parse_like(fields[name].default, raw.strip())
        except ValueError as e:
            kind = {bool: "true or false", int: "an integer"}.get(
                type(fields[name].default), "a number"
            )
            raise ValueError(f"--set {text!r}: {section}.{name} takes {kind} ({e})") from None
        sections[section] = dataclasses.replace(sections[section], **{name: value})
    new = dataclasses.replace(env_config, **sections)
    if assignments:
        try:
            mujoco.MjModel.from_xml_string(scenes.scene_xml(new.track, new.robot))
        except ValueError as e:  # MuJoCo's compiler refuses the values (e.g. a negative mass)
            reason = " ".join(str(e).split())
            raise ValueError(
                f"--set: MuJoCo cannot compile the robot and track ({reason})"
            ) from None
    return new


def env_config_from_flags(env_config: Any, args: argparse.Namespace) -> Any:
    """``env_config`` with the ``--set`` assignments of :func:`add_set_flag` applied, then the
    learner flags of :func:`add_learner_flags` (which ``--set`` may not touch). ValueError with
    a one-line message on a bad assignment or a combination the config refuses."""
    env = apply_overrides(env_config, args.set)
    learner = dataclasses.replace(
        env.learner, temperature=args.temperature, max_trial_time=args.max_trial_time
    )
    return dataclasses.replace(env, learner=learner)


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (no usage dump) and exit with code 2."""

    def error(self, message: str):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def parse_sizes(text: str) -> list[int]:
    """``--sizes``: comma-separated positive batch sizes; ValueError with a one-line message."""
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--sizes must be comma-separated integers, got {text!r}") from None
    if not sizes or min(sizes) <= 0:
        raise ValueError("--sizes must be positive integers")
    return sizes


def run_record() -> dict[str, Any]:
    """Where and how a benchmark ran: the device, the date, the command and the versions."""
    import platform
    import time

    import jax
    import mujoco

    device = jax.devices()[0]
    return {
        "device": device.device_kind,
        "platform": device.platform,
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "command": " ".join(sys.argv),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "python": platform.python_version(),
    }
