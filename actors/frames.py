"""RGB frames of a humanoid env for ``render()``: MuJoCo's offscreen Renderer, a camera following the
character, the target marked. The OpenGL backend is MuJoCo's from ``MUJOCO_GL``, read when mujoco is first
imported; with no display and none set, motions.gl picks EGL or OSMesa when the package is imported."""
from __future__ import annotations

import os

import mujoco
import numpy as np

from motions.gl import say_gl_choice
from motions.rotations import heading_angle

RENDER_MODES = ("rgb_array",)
TARGET_RGBA = (0.9, 0.15, 0.15, 0.9)
#: The camera looks at the character from ahead and to its right (degrees from the heading).
CAMERA_AZIMUTH = 150.0


def check_render_mode(render_mode: str | None) -> str | None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode = {render_mode!r}: expected None or one of {list(RENDER_MODES)}")
    return render_mode


class FrameRenderer:
    """(height, width, 3) uint8 frames of MjData states of ``model``; the GL context is made on the first
    frame and released by :meth:`close`. The model's offscreen buffer is enlarged to the frame size if
    needed (a visual setting: the physics is unchanged)."""

    def __init__(self, model: mujoco.MjModel, width: int = 480, height: int = 360):
        for name, value in (("width", width), ("height", height)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 16:
                raise ValueError(f"render {name} = {value!r}: expected an integer >= 16 pixels")
        self.model, self.width, self.height = model, int(width), int(height)
        self._renderer: mujoco.Renderer | None = None
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._camera.distance, self._camera.elevation = 4.0, -12.0

    def frame(self, data: mujoco.MjData, target_xy: np.ndarray) -> np.ndarray:
        renderer = self._renderer or self._open()
        heading = float(heading_angle(data.qpos[3:7]))
        self._camera.lookat[:] = (data.qpos[0], data.qpos[1], 0.8)
        self._camera.azimuth = np.degrees(heading) + CAMERA_AZIMUTH
        renderer.update_scene(data, camera=self._camera)
        scene = renderer.scene
        if scene.ngeom < scene.maxgeom:
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER,
                                np.array([0.15, 0.0, 0.02]), np.array([target_xy[0], target_xy[1], 0.02]),
                                np.eye(3).ravel(), np.array(TARGET_RGBA))
            scene.ngeom += 1
        return renderer.render().copy()

    def _open(self) -> mujoco.Renderer:
        vis = self.model.vis.global_
        vis.offwidth, vis.offheight = max(vis.offwidth, self.width), max(vis.offheight, self.height)
        say_gl_choice()
        try:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        except Exception as err:  # the GL backends raise assorted types (ImportError, RuntimeError, GLError)
            raise RuntimeError(
                f"offscreen rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} ({err}); "
                "without a display set MUJOCO_GL=egl or osmesa before mujoco is first imported") from err
        return self._renderer

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
