"""Offscreen video of a run's policy beside its reference clip (MuJoCo's renderer on EGL or OSMesa, no
display needed): a tracking camera, the target markers and the root's trail, an MP4 or a GIF."""
from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import mujoco
import numpy as np

from learner.app.evaluate import load_run, with_target_timeout
from learner.app.files import write_atomic
from learner.app.policy_playback import REFERENCE_OFFSET, PolicyPlayback, heading_and_left
from motions.gl import current_gl_backend, say_gl_choice

VIDEO_SUFFIXES = (".mp4", ".gif")
#: The tracking camera looks at the characters from ahead and to their right (degrees from the heading).
CAMERA_AZIMUTH = 150.0


def render_run(run_dir: Path, out: Path, *, seconds: float | None = None, seed: int = 0, from_default_pose: bool = False,
               width: int = 480, height: int = 360, fps: int = 30, reference: bool = True,
               target_timeout: float | None = 0.0) -> dict:
    """Roll out the run's latest checkpoint (deterministic actions) for ``seconds`` (None: the run's episode
    length; less if it falls) and write every ``control_hz / fps``-th frame to ``out`` (.mp4 or .gif). The
    reference clip plays beside the policy, turned to its heading, from the clip time the episode started
    at; targets are drawn as in training, a new one where one is reached. ``target_timeout`` as in
    :func:`~learner.app.evaluate.evaluate_run`: 0 keeps a target until it is reached, None replaces it
    after the run's own ``env.target_timeout_seconds``. Returns what was rendered (frames, simulated
    seconds, fell, targets reached and replaced, the backend)."""
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{out}: the video must end in {' or '.join(VIDEO_SUFFIXES)}")
    if seconds is not None and not (seconds > 0 and np.isfinite(seconds)):
        raise ValueError("seconds must be > 0")
    if int(fps) < 1 or int(width) < 16 or int(height) < 16:
        raise ValueError("fps must be >= 1 and the frame at least 16 x 16 pixels")
    run = with_target_timeout(load_run(Path(run_dir)), target_timeout)
    if seconds is None:
        seconds = run.config.env.episode_seconds
    playback = PolicyPlayback(run)
    model = run.env.model
    control_hz = playback.control_hz
    every = max(1, round(control_hz / int(fps)))
    playback.reset(seed=int(seed), options={"default_pose": bool(from_default_pose)})
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance, camera.elevation = 4.0, -12.0
    frames = []
    max_steps = int(round(seconds * control_hz))
    say_gl_choice()
    with mujoco.Renderer(model, int(height), int(width)) as renderer:
        while True:
            data = run.env.data
            if playback.steps % every == 0:
                heading, left = heading_and_left(data.qpos)
                middle = data.qpos[0:2] + (0.5 * REFERENCE_OFFSET if reference else 0.0) * left
                camera.lookat[:] = (middle[0], middle[1], 0.8)
                camera.azimuth = np.degrees(heading) + CAMERA_AZIMUTH
                renderer.update_scene(data, camera=camera)
                playback.draw(renderer.scene, data.qpos, reference=reference)
                frames.append(renderer.render().copy())
            if playback.steps >= max_steps or playback.terminated:
                break
            playback.step()
            if playback.truncated:
                break
    _write_video(out, frames, fps=control_hz / every)
    return {"out": str(out), "frames": len(frames), "seconds": playback.steps / control_hz,
            "fell": playback.terminated,
            "targets_reached": sum(reached for _, _, reached in playback.past_targets),
            "targets_replaced": sum(not reached for _, _, reached in playback.past_targets),
            "backend": current_gl_backend(), "checkpoint": run.checkpoint.name, "from_default_pose": bool(from_default_pose)}


def _write_video(out: Path, frames: list[np.ndarray], fps: float) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    stack = np.stack(frames)
    if out.suffix.lower() == ".gif":
        data = iio.imwrite("<bytes>", stack, extension=".gif", duration=1000.0 / fps, loop=0)
    else:
        data = iio.imwrite("<bytes>", stack, extension=".mp4", fps=fps, codec="libx264", macro_block_size=8)
    write_atomic(out, data)
