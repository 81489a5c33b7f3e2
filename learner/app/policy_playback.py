"""A run's policy acting in its env one control step at a time (deterministic actions), with the reference
clip's pose, the target markers (the current one, those reached and those replaced) and the root's trail
drawn beside it in a MuJoCo scene: what `render` films and `play` shows."""
from __future__ import annotations

import math

import mujoco
import numpy as np
import torch

from learner.app.evaluate import RunArtifacts, ended_target
from motions.rotations import heading_angle, quat_mul, yaw_quat

#: Where the reference character walks beside the policy: metres to the policy's left.
REFERENCE_OFFSET = 1.2
REFERENCE_RGBA = (0.95, 0.65, 0.25, 0.55)
TARGET_RGBA = (0.9, 0.15, 0.15, 0.9)
REACHED_RGBA = (0.15, 0.75, 0.25, 0.8)
REPLACED_RGBA = (0.55, 0.55, 0.55, 0.6)
TRAIL_RGBA = (0.2, 0.35, 0.9, 0.8)
#: Control steps between the points of the root's trail on the ground.
TRAIL_EVERY = 5


class PolicyPlayback:
    """``run``'s env with its policy acting: :meth:`reset` starts an episode, :meth:`step` takes one control
    step, :meth:`draw` adds the reference pose, the trail and the targets to a scene of the env's current state.

    ``obs`` / ``info`` are the env's latest; ``steps`` counts the episode's control steps; ``terminated``
    (fell) and ``truncated`` (time limit) are those of the latest step; ``past_targets`` holds this
    episode's earlier targets as (x, y, reached) and ``trail`` the root's ground positions every
    TRAIL_EVERY steps."""

    def __init__(self, run: RunArtifacts):
        self.run = run
        self.env = run.env
        self.control_hz = self.env.config.control_hz
        self._ref_data = mujoco.MjData(self.env.model)
        self._option, self._perturb = mujoco.MjvOption(), mujoco.MjvPerturb()

    def reset(self, seed: int | None = None, options: dict | None = None) -> None:
        """A new episode (``seed`` / ``options`` as HumanoidEnv.reset); the reference clip restarts from the
        clip time it began at."""
        self.obs, self.info = self.env.reset(seed=seed, options=options)
        self.clip = self.env.library.clips[self.info["clip_id"]]
        self.clip_t0 = self.info["clip_time"]
        self.steps = 0
        self.terminated = self.truncated = False
        self.past_targets: list[tuple[float, float, bool]] = []
        self.trail = [self.env.data.qpos[0:2].copy()]

    def step(self) -> None:
        x = self.run.obs_norm.normalize(self.obs[None])
        with torch.no_grad():
            action, _, _ = self.run.actor_critic.act(torch.as_tensor(x, dtype=torch.float32), deterministic=True)
        previous = self.info["target_xy"]
        self.obs, _, terminated, truncated, self.info = self.env.step(action[0].numpy())
        self.steps += 1
        status = ended_target(previous, self.info)
        if status is not None:
            self.past_targets.append((float(previous[0]), float(previous[1]), status == "reached"))
        if self.steps % TRAIL_EVERY == 0:
            self.trail.append(self.env.data.qpos[0:2].copy())
        self.terminated, self.truncated = bool(terminated), bool(truncated)

    def move_target(self, angle: float, distance: float) -> np.ndarray:
        """Put the target ``distance`` metres from the character in direction ``angle`` (radians from its
        heading, counter-clockwise: pi / 2 is its left); the policy sees it from the next action on.
        Returns the target's world (x, y)."""
        qpos = self.env.data.qpos
        direction = float(heading_angle(qpos[3:7])) + angle
        target = np.array([qpos[0] + distance * math.cos(direction), qpos[1] + distance * math.sin(direction)])
        self.obs = self.env.set_target(target)
        self.info["target_xy"] = target.copy()
        return target

    def draw(self, scene: mujoco.MjvScene, qpos: np.ndarray, reference: bool = True) -> None:
        """Add the reference clip's pose (when ``reference``), the root's trail, the earlier targets (green:
        reached, grey: replaced unreached) and the current target to ``scene``, placed by the policy's ``qpos``."""
        if reference:
            heading, left = heading_and_left(qpos)
            self._add_reference(self.clip_t0 + self.steps / self.control_hz, qpos, heading, left, scene)
        points = [*self.trail, qpos[0:2]]
        for a, b in zip(points[:-1], points[1:]):
            add_trail_segment(scene, a, b)
        for x, y, reached in self.past_targets:
            add_target(scene, (x, y), REACHED_RGBA if reached else REPLACED_RGBA, radius=0.1)
        add_target(scene, self.info["target_xy"])

    def _add_reference(self, t, policy_qpos, heading, left, scene) -> None:
        """The clip's pose at time ``t``: beside the policy (``left`` of it, a unit vector), turned to its
        ``heading``, tinted."""
        model, ref_data = self.env.model, self._ref_data
        qpos, _ = self.clip.sample(t)
        turn = heading - float(heading_angle(qpos[3:7]))
        ref_data.qpos[:] = qpos
        ref_data.qpos[3:7] = quat_mul(yaw_quat(np.array(turn)), qpos[3:7])
        ref_data.qpos[0:2] = policy_qpos[0:2] + REFERENCE_OFFSET * left
        mujoco.mj_kinematics(model, ref_data)
        first = scene.ngeom
        mujoco.mjv_addGeoms(model, ref_data, self._option, self._perturb, mujoco.mjtCatBit.mjCAT_DYNAMIC, scene)
        for i in range(first, scene.ngeom):
            scene.geoms[i].rgba[:] = REFERENCE_RGBA


def heading_and_left(qpos: np.ndarray) -> tuple[float, np.ndarray]:
    """The character's heading (radians) and the unit vector to its left on the ground."""
    heading = float(heading_angle(qpos[3:7]))
    return heading, np.array([-np.sin(heading), np.cos(heading)])


def add_target(scene: mujoco.MjvScene, target_xy, rgba=TARGET_RGBA, radius: float = 0.15) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER, np.array([radius, 0.0, 0.02]),
                        np.array([target_xy[0], target_xy[1], 0.02]), np.eye(3).ravel(), np.array(rgba, dtype=float))
    scene.ngeom += 1


def add_trail_segment(scene: mujoco.MjvScene, a_xy, b_xy) -> None:
    """A thin capsule on the ground from ``a_xy`` to ``b_xy`` (one piece of the root's trail)."""
    if scene.ngeom >= scene.maxgeom or np.allclose(a_xy, b_xy):
        return
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                        np.array(TRAIL_RGBA))
    mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.015, np.array([a_xy[0], a_xy[1], 0.01]),
                         np.array([b_xy[0], b_xy[1], 0.01]))
    scene.ngeom += 1
