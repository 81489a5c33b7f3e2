"""`phased-amp play`: a run's policy acting in real time in MuJoCo's interactive viewer, its reference clip
beside it and a target the keyboard places."""
from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time
from pathlib import Path
from typing import Mapping, TextIO

from learner.app.config import ConfigError

# GLFW key codes, the numbers the viewer's key callback receives. The viewer itself uses every letter, the
# digits 0-5, Space, Backspace, Tab, Esc, Page Up, + / -, [ / ], the left and right arrows and F1-F5.
KEY_ENTER, KEY_INSERT, KEY_DELETE = 257, 260, 261
KEY_KP_2, KEY_KP_4, KEY_KP_6, KEY_KP_8, KEY_KP_ENTER = 322, 324, 326, 328, 335
#: How far from the character the keyboard puts the target (metres).
TARGET_DISTANCE = 3.0
#: Target keys: (where, direction from the character's heading in radians, counter-clockwise).
TARGET_KEYS = {KEY_KP_8: ("ahead", 0.0), KEY_KP_4: ("left", math.pi / 2), KEY_KP_6: ("right", -math.pi / 2),
               KEY_KP_2: ("behind", math.pi)}
KEYS_HELP = f"""\
keys (in the viewer window; MuJoCo's own keys work as usual: F1 lists them, Tab / Shift-Tab show its panels)
  keypad 8 / 4 / 6 / 2   target {TARGET_DISTANCE:g} m ahead of / left of / right of / behind the character
  Enter                  pause / resume
  Delete                 new episode (one also starts when the character falls or the time limit ends)
  Insert                 reference clip on / off"""
#: The viewer's camera: from ahead of the character and to its right, following it (as the rendered videos).
CAMERA_AZIMUTH, CAMERA_DISTANCE, CAMERA_ELEVATION = 150.0, 4.5, -15.0


def check_viewer_environment(environ: Mapping[str, str] = os.environ) -> None:
    """ConfigError unless a display is named and MUJOCO_GL does not ask for offscreen rendering (checked
    before anything imports mujoco, which reads MUJOCO_GL)."""
    if not (environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY")):
        raise ConfigError("no display (DISPLAY and WAYLAND_DISPLAY are unset): the viewer needs one; "
                          "`phased-amp render --run RUN --out video.mp4` writes a video without")
    backend = environ.get("MUJOCO_GL", "")
    if backend.strip().lower() in ("egl", "osmesa"):
        raise ConfigError(f"MUJOCO_GL={backend} renders offscreen: the viewer needs a display and GLFW "
                          f"(unset MUJOCO_GL or set MUJOCO_GL=glfw; `phased-amp render` writes videos offscreen)")


def open_display() -> None:
    """ConfigError naming GLFW's complaint unless GLFW opens the display and makes a GL window there (the
    viewer's own start would otherwise fail in its thread and leave the command waiting)."""
    import glfw

    reporting, glfw.ERROR_REPORTING = glfw.ERROR_REPORTING, "ignore"
    try:
        if not glfw.init():
            raise ConfigError(f"cannot open the display {_display_name()}: {_glfw_error(glfw)}")
        glfw.window_hint(glfw.VISIBLE, glfw.FALSE)
        window = glfw.create_window(64, 64, "phased-amp", None, None)
        if not window:
            raise ConfigError(f"cannot make an OpenGL window on the display {_display_name()}: {_glfw_error(glfw)}")
        glfw.destroy_window(window)
        glfw.default_window_hints()
    finally:
        glfw.ERROR_REPORTING = reporting


def _display_name() -> str:
    return os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY", "")


def _glfw_error(glfw) -> str:
    code, description = glfw.get_error()
    text = description.decode(errors="replace") if isinstance(description, bytes) else description
    return text or f"GLFW error {code}"


def play_run(run_dir: Path, *, seconds: float | None = None, seed: int = 0, out: TextIO = sys.stdout,
             target_timeout: float | None = 0.0) -> dict:
    """Show the run's latest checkpoint acting (deterministic actions, one control step per
    ``1 / control_hz`` wall seconds) in MuJoCo's viewer until the window closes or ``seconds`` wall seconds
    pass; the first episode starts from ``seed``, the next ones from the env's generator. Keys: KEYS_HELP.
    ``target_timeout`` as in :func:`~learner.app.evaluate.evaluate_run` (0: a target stays until reached).
    Returns what was played (wall seconds, control steps, episodes, targets reached)."""
    import mujoco
    import mujoco.viewer

    from learner.app.evaluate import load_run, with_target_timeout
    from learner.app.policy_playback import PolicyPlayback

    run = with_target_timeout(load_run(Path(run_dir)), target_timeout)
    open_display()
    playback = PolicyPlayback(run)
    playback.reset(seed=int(seed))
    model = run.env.model
    view_data = mujoco.MjData(model)
    mujoco.mj_copyData(view_data, model, run.env.data)  # the first episode's start, for the camera's aim
    pressed: queue.SimpleQueue[int] = queue.SimpleQueue()  # filled by the viewer's thread, read here
    before = set(threading.enumerate())
    handle = mujoco.viewer.launch_passive(model, view_data, key_callback=pressed.put,
                                          show_left_ui=False, show_right_ui=False)
    viewer_threads = set(threading.enumerate()) - before
    paused, reference, interrupted = False, True, False
    episodes, targets, steps = 1, 0, 0
    period = 1.0 / playback.control_hz
    start = time.monotonic()
    try:
        _aim_camera(handle.cam, model, view_data)
        _show(handle, playback, view_data, reference)
        _show_status(handle, episodes, paused)
        shown = (episodes, paused)
        print(KEYS_HELP, file=out, flush=True)
        start = next_tick = time.monotonic()
        while handle.is_running() and (seconds is None or time.monotonic() - start < seconds):
            while not pressed.empty():
                key = pressed.get()
                if key in TARGET_KEYS:
                    where, angle = TARGET_KEYS[key]
                    x, y = playback.move_target(angle, TARGET_DISTANCE)
                    print(f"target {TARGET_DISTANCE:g} m {where}: ({x:.2f}, {y:.2f})", file=out, flush=True)
                elif key in (KEY_ENTER, KEY_KP_ENTER):
                    paused = not paused
                    print("paused" if paused else "resumed", file=out, flush=True)
                elif key == KEY_DELETE:
                    playback.reset()
                    episodes += 1
                    print(f"episode {episodes}: new episode", file=out, flush=True)
                elif key == KEY_INSERT:
                    reference = not reference
                    print(f"reference clip {'on' if reference else 'off'}", file=out, flush=True)
            if not paused:
                playback.step()
                steps += 1
                targets += int(playback.info["target_reached"])
                if playback.terminated or playback.truncated:
                    why = "fell" if playback.terminated else "reached the time limit"
                    print(f"episode {episodes}: {why} after {playback.steps / playback.control_hz:.1f} s, "
                          f"{playback.info['targets_reached']} targets reached; a new one starts", file=out, flush=True)
                    playback.reset()
                    episodes += 1
            _show(handle, playback, view_data, reference)
            if (episodes, paused) != shown:  # set_texts waits for the viewer's render loop: only on a change
                _show_status(handle, episodes, paused)
                shown = (episodes, paused)
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -period:  # too far behind (a slow frame): carry on from now rather than rush
                next_tick = time.monotonic()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        handle.close()
        for thread in viewer_threads:  # its window goes before GLFW is terminated at exit
            thread.join(timeout=10)
    wall = time.monotonic() - start
    print(f"played {wall:.1f} s: {steps} control steps ({steps / max(wall, 1e-9):.0f} per second), "
          f"{episodes} episodes, {targets} targets reached", file=out, flush=True)
    return {"seconds": wall, "steps": steps, "episodes": episodes, "targets_reached": targets,
            "interrupted": interrupted, "checkpoint": run.checkpoint.name}


def _show(handle, playback, view_data, reference: bool) -> None:
    """Hand the env's current state, the reference pose and the target to the viewer."""
    import mujoco

    data = playback.env.data
    with handle.lock():
        mujoco.mj_copyData(view_data, playback.env.model, data)
        handle.user_scn.ngeom = 0
        playback.draw(handle.user_scn, data.qpos, reference=reference)
    handle.sync()


def _show_status(handle, episodes: int, paused: bool) -> None:
    """The overlay in the window's corner (none once the window is closed)."""
    import mujoco

    if handle.is_running():
        handle.set_texts((None, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, f"episode {episodes}",
                          "paused (Enter resumes)" if paused else "playing"))


def _aim_camera(camera, model, data) -> None:
    """A tracking camera on the character's root body, looking as the rendered videos do; the mouse still
    turns and zooms it, Esc frees it."""
    import mujoco

    from learner.app.policy_playback import heading_and_left

    heading, _ = heading_and_left(data.qpos)
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = int(model.jnt_bodyid[0])
    camera.distance, camera.elevation = CAMERA_DISTANCE, CAMERA_ELEVATION
    camera.azimuth = math.degrees(heading) + CAMERA_AZIMUTH
