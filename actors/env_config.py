"""Settings of the humanoid environment and their validation; sent to rollout actors as a plain dict."""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, Mapping

from protocol.records_io import from_plain_dict, to_plain_dict

from .task import TASK_FORMS

_FLOAT_FIELDS = ("episode_seconds", "default_pose_share", "fall_height", "target_reached_radius",
                 "target_timeout_seconds",
                 "action_scale", "pd_kp_scale", "pd_kd_scale", "reset_lift_margin")
_INT_FIELDS = ("control_hz", "sim_hz", "amp_num_frames", "termination_grace_steps", "rsi_grid_hz")
_RANGE_FIELDS = ("target_distance", "target_angle")


@dataclass(frozen=True)
class EnvConfig:
    """Settings of :class:`actors.env.HumanoidEnv` and :class:`actors.vec_env.VecHumanoidEnv`.

    motions:                 what --motion names: shipped clips or datasets, clip files or dataset .toml files
                             (reference state initialisation and the target speed v*).
    control_hz, sim_hz:      policy rate and physics rate; sim_hz must be a multiple of control_hz
                             (substeps = sim_hz // control_hz). The model's timestep becomes 1 / sim_hz.
    episode_seconds:         time limit; an episode reaching it is *truncated* (not terminated).
    default_pose_share:      fraction of resets that start from the default standing pose (random
                             heading) instead of a random reference-clip frame; in [0, 1].
    rsi_grid_hz:             reference-state starts are drawn uniformly from clip times on a grid this
                             fine (240 Hz: 4.2 ms apart), precomputed at construction so resets are cheap.
    fall_height:             the episode terminates when the root (pelvis) height drops below this (m).
    fall_on_contact:         also terminate when any body geom other than the feet touches the floor.
    termination_grace_steps: control steps after a reset during which falls are not checked (default 0:
                             a reset never starts in contact, so an early fall is a real one).
    target_distance:         (min, max) distance (m) of a new target from the root, uniform.
    target_angle:            (min, max) direction (rad) of a new target relative to the heading, uniform.
    target_reached_radius:   a target closer than this (horizontal, m) counts as reached and is resampled.
    target_speed:            v* of the task reward; None = the episode's clip speed (motions.target_speed).
    task_form:               the task reward: "amp" (the AMP paper's) or "location" (ASE's), actors/task.py.
    target_timeout_seconds:  a target not reached within this time is replaced (not counted); 0 = never.
    action_scale:            PD target = mid + action_scale * half_range * clip(a, -1, 1) per joint.
    pd_kp_scale, pd_kd_scale: multipliers on the MJCF's per-joint stiffness (kp) and damping (kv).
    amp_num_frames:          frames stacked in the AMP observation (spaced one control step apart).
    amp_excluded_joints:     hinge joints the AMP observation (the discriminator's input) leaves out, e.g.
                             the neck, which the shipped clips never move.
    mirror_clips:            add each clip's left-right mirror image to the motion library (demos and
                             reference-state starts; pose errors still compare against the clips given).
    reset_lift_margin:       after a reset the lowest geom point sits at least this high above the floor (m).
    enable_sensors:          keep the MJCF's sensors on (the env reads none; off saves ~8% physics time).
    """

    motions: tuple[str, ...] = ("walk",)
    control_hz: int = 30
    sim_hz: int = 120
    episode_seconds: float = 10.0
    default_pose_share: float = 0.1
    rsi_grid_hz: int = 240
    fall_height: float = 0.5
    fall_on_contact: bool = True
    termination_grace_steps: int = 0
    target_distance: tuple[float, float] = (1.0, 5.0)
    target_angle: tuple[float, float] = (-math.pi, math.pi)
    target_reached_radius: float = 0.5
    target_speed: float | None = None
    task_form: str = "amp"
    target_timeout_seconds: float = 0.0
    action_scale: float = 1.0
    pd_kp_scale: float = 1.0
    pd_kd_scale: float = 1.0
    amp_num_frames: int = 2
    amp_excluded_joints: tuple[str, ...] = ()
    mirror_clips: bool = False
    reset_lift_margin: float = 0.002
    enable_sensors: bool = False

    def __post_init__(self) -> None:
        # Normalise containers so from_dict(JSON) == the original (lists become tuples, ints floats).
        motions = self.motions
        if isinstance(motions, str):
            motions = (motions,)
        object.__setattr__(self, "motions", tuple(motions) if _is_seq(motions) else motions)
        if _is_seq(self.amp_excluded_joints):
            object.__setattr__(self, "amp_excluded_joints", tuple(self.amp_excluded_joints))
        for name in _RANGE_FIELDS:
            value = getattr(self, name)
            if _is_seq(value):
                object.__setattr__(self, name, tuple(float(v) if _is_real(v) else v for v in value))
        for name in _FLOAT_FIELDS:
            value = getattr(self, name)
            if _is_real(value):
                object.__setattr__(self, name, float(value))
        if _is_real(self.target_speed):
            object.__setattr__(self, "target_speed", float(self.target_speed))
        self.validate()

    # ------------------------------------------------------------------ derived
    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return self.sim_hz // self.control_hz

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz

    @property
    def max_episode_steps(self) -> int:
        """Control steps after which an episode is truncated."""
        return max(1, int(round(self.episode_seconds * self.control_hz)))

    # --------------------------------------------------------------- validation
    def validate(self) -> None:
        """Raise ValueError naming the first bad field and its value."""
        if not _is_seq(self.motions) or not self.motions:
            _bad("motions", self.motions, "a non-empty sequence of clip names or paths")
        for m in self.motions:
            if not isinstance(m, str) or not m:
                _bad("motions", self.motions, "every entry must be a non-empty string")
        if not _is_seq(self.amp_excluded_joints) or not all(isinstance(j, str) and j for j in self.amp_excluded_joints):
            _bad("amp_excluded_joints", self.amp_excluded_joints, "a sequence of joint names")
        for name in _INT_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, numbers.Integral) or isinstance(value, bool):
                _bad(name, value, "an integer")
        for name in _FLOAT_FIELDS:
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(value):
                _bad(name, value, "a finite number")
        for name in ("fall_on_contact", "enable_sensors", "mirror_clips"):
            if not isinstance(getattr(self, name), bool):
                _bad(name, getattr(self, name), "a bool")
        if self.control_hz < 1:
            _bad("control_hz", self.control_hz, ">= 1")
        if self.sim_hz < self.control_hz or self.sim_hz % self.control_hz:
            _bad("sim_hz", self.sim_hz, f"a multiple of control_hz ({self.control_hz})")
        if self.episode_seconds <= 0:
            _bad("episode_seconds", self.episode_seconds, "> 0")
        if not 0.0 <= self.default_pose_share <= 1.0:
            _bad("default_pose_share", self.default_pose_share, "in [0, 1]")
        if self.fall_height < 0:
            _bad("fall_height", self.fall_height, ">= 0")
        if self.termination_grace_steps < 0:
            _bad("termination_grace_steps", self.termination_grace_steps, ">= 0")
        for name in _RANGE_FIELDS:
            value = getattr(self, name)
            if (not _is_seq(value) or len(value) != 2 or not all(_is_real(v) and math.isfinite(v) for v in value)
                    or value[0] > value[1]):
                _bad(name, value, "a (min, max) pair of finite numbers with min <= max")
        if self.target_distance[0] < 0:
            _bad("target_distance", self.target_distance, "non-negative distances")
        if self.target_reached_radius <= 0:
            _bad("target_reached_radius", self.target_reached_radius, "> 0")
        if self.target_speed is not None and (not _is_real(self.target_speed) or not math.isfinite(self.target_speed)
                                              or self.target_speed < 0):
            _bad("target_speed", self.target_speed, "None or a finite number >= 0")
        if self.task_form not in TASK_FORMS:
            _bad("task_form", self.task_form, f"one of {TASK_FORMS}")
        if self.target_timeout_seconds < 0:
            _bad("target_timeout_seconds", self.target_timeout_seconds, ">= 0 (0 = never)")
        if self.action_scale <= 0:
            _bad("action_scale", self.action_scale, "> 0")
        for name in ("pd_kp_scale", "pd_kd_scale"):
            if getattr(self, name) < 0:
                _bad(name, getattr(self, name), ">= 0")
        if self.pd_kp_scale > 2.0 * self.pd_kd_scale:
            _bad("pd_kp_scale", self.pd_kp_scale, f"<= 2 x pd_kd_scale = {2.0 * self.pd_kd_scale:g} (with less "
                                                  f"damping than that the PD joints oscillate apart)")
        if self.rsi_grid_hz < 1:
            _bad("rsi_grid_hz", self.rsi_grid_hz, ">= 1")
        if self.amp_num_frames < 1:
            _bad("amp_num_frames", self.amp_num_frames, ">= 1")
        if self.reset_lift_margin < 0:
            _bad("reset_lift_margin", self.reset_lift_margin, ">= 0")

    # ------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (tuples become lists)."""
        return to_plain_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "EnvConfig":
        """Inverse of to_dict; unknown keys raise ValueError naming them (missing keys take defaults)."""
        return from_plain_dict(cls, data, "EnvConfig")

    def replace(self, **changes: Any) -> "EnvConfig":
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_seq(value: Any) -> bool:
    return isinstance(value, (tuple, list))


def _bad(field: str, value: Any, expected: str) -> None:
    raise ValueError(f"EnvConfig.{field} = {value!r}: expected {expected}")
