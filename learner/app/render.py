"""Offscreen video of a run's policy beside its reference clip (MuJoCo's renderer on EGL or OSMesa, no
display needed): a tracking camera, the target marker, an MP4 or a GIF."""
from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import mujoco
import numpy as np
import torch

from learner.app.evaluate import load_run
from learner.app.files import write_atomic
from learner.app.gl import current_gl_backend
from motions.rotations import heading_angle, quat_mul, yaw_quat

VIDEO_SUFFIXES = (".mp4", ".gif")
#: Where the reference character walks beside the policy: metres to the policy's left.
REFERENCE_OFFSET = 1.2
REFERENCE_RGBA = (0.95, 0.65, 0.25, 0.55)
TARGET_RGBA = (0.9, 0.15, 0.15, 0.9)
#: The tracking camera looks at the characters from ahead and to their right (degrees from the heading).
CAMERA_AZIMUTH = 150.0


def render_run(run_dir: Path, out: Path, *, seconds: float = 8.0, seed: int = 0, from_default_pose: bool = False,
               width: int = 480, height: int = 360, fps: int = 30, reference: bool = True) -> dict:
    """Roll out the run's latest checkpoint (deterministic actions) for ``seconds`` (or until it falls)
    and write every ``control_hz / fps``-th frame to ``out`` (.mp4 or .gif). The reference clip plays
    beside the policy, turned to its heading, from the clip time the episode started at. Returns what
    was rendered (frames, simulated seconds, fell, the backend)."""
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{out}: the video must end in {' or '.join(VIDEO_SUFFIXES)}")
    if not (seconds > 0 and np.isfinite(seconds)) or int(fps) < 1 or int(width) < 16 or int(height) < 16:
        raise ValueError("seconds must be > 0, fps >= 1 and the frame at least 16 x 16 pixels")
    run = load_run(Path(run_dir))
    env = run.env
    model = env.model
    control_hz = env.config.control_hz
    every = max(1, round(control_hz / int(fps)))
    obs, info = env.reset(seed=int(seed), options={"default_pose": bool(from_default_pose)})
    clip = env.library.clips[info["clip_id"]]
    clip_t0 = info["clip_time"]
    ref_data = mujoco.MjData(model)
    option, perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance, camera.elevation = 4.0, -12.0
    frames, fell, steps = [], False, 0
    max_steps = int(round(seconds * control_hz))
    with mujoco.Renderer(model, int(height), int(width)) as renderer:
        while True:
            data = env.data
            if steps % every == 0:
                heading = float(heading_angle(data.qpos[3:7]))
                left = np.array([-np.sin(heading), np.cos(heading)])
                middle = data.qpos[0:2] + (0.5 * REFERENCE_OFFSET if reference else 0.0) * left
                camera.lookat[:] = (middle[0], middle[1], 0.8)
                camera.azimuth = np.degrees(heading) + CAMERA_AZIMUTH
                renderer.update_scene(data, camera=camera)
                scene = renderer.scene
                if reference:
                    _add_reference(model, ref_data, clip, clip_t0 + steps / control_hz, data.qpos, heading,
                                   left, option, perturb, scene)
                _add_target(scene, info["target_xy"])
                frames.append(renderer.render().copy())
            if steps >= max_steps or fell:
                break
            x = run.obs_norm.normalize(obs[None])
            with torch.no_grad():
                action, _, _ = run.actor_critic.act(torch.as_tensor(x, dtype=torch.float32), deterministic=True)
            obs, _, terminated, truncated, info = env.step(action[0].numpy())
            steps += 1
            fell = bool(terminated)
            if truncated:
                break
    _write_video(out, frames, fps=control_hz / every)
    return {"out": str(out), "frames": len(frames), "seconds": steps / control_hz, "fell": fell,
            "backend": current_gl_backend(), "checkpoint": run.checkpoint.name, "from_default_pose": bool(from_default_pose)}


def _add_reference(model, ref_data, clip, t, policy_qpos, heading, left, option, perturb, scene) -> None:
    """Add the clip's pose at time ``t`` to ``scene``: beside the policy (``left`` of it, a unit vector),
    turned to its ``heading``, tinted."""
    qpos, _ = clip.sample(t)
    turn = heading - float(heading_angle(qpos[3:7]))
    ref_data.qpos[:] = qpos
    ref_data.qpos[3:7] = quat_mul(yaw_quat(np.array(turn)), qpos[3:7])
    ref_data.qpos[0:2] = policy_qpos[0:2] + REFERENCE_OFFSET * left
    mujoco.mj_kinematics(model, ref_data)
    first = scene.ngeom
    mujoco.mjv_addGeoms(model, ref_data, option, perturb, mujoco.mjtCatBit.mjCAT_DYNAMIC, scene)
    for i in range(first, scene.ngeom):
        scene.geoms[i].rgba[:] = REFERENCE_RGBA


def _add_target(scene, target_xy) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER, np.array([0.15, 0.0, 0.02]),
                        np.array([target_xy[0], target_xy[1], 0.02]), np.eye(3).ravel(), np.array(TARGET_RGBA))
    scene.ngeom += 1


def _write_video(out: Path, frames: list[np.ndarray], fps: float) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    stack = np.stack(frames)
    if out.suffix.lower() == ".gif":
        data = iio.imwrite("<bytes>", stack, extension=".gif", duration=1000.0 / fps, loop=0)
    else:
        data = iio.imwrite("<bytes>", stack, extension=".mp4", fps=fps, codec="libx264", macro_block_size=8)
    write_atomic(out, data)
