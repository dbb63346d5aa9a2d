"""The robot's MJCF and the obstacle scenes of the paper, for C MuJoCo and MJX."""

from wheelleg_mjx.model.robot import LEG_NAMES
from wheelleg_mjx.model.scenes import (
    SPECS,
    BeamsSpec,
    CylinderSpec,
    FlatSpec,
    StepSpec,
    TrainingSpec,
    batch_step_yaw,
    load_scene,
    make_spec,
    scene_xml,
    step_pose,
)

__all__ = [
    "LEG_NAMES",
    "SPECS",
    "BeamsSpec",
    "CylinderSpec",
    "FlatSpec",
    "StepSpec",
    "TrainingSpec",
    "batch_step_yaw",
    "load_scene",
    "make_spec",
    "scene_xml",
    "step_pose",
]
