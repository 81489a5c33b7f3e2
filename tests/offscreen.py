"""The environment of a subprocess that must pick its GL backend itself: no display, no GL variable set."""
from __future__ import annotations

import os

DISPLAY_AND_GL_VARIABLES = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")


def headless_env() -> dict[str, str]:
    """This process's environment without a display or a chosen GL backend."""
    return {k: v for k, v in os.environ.items() if k not in DISPLAY_AND_GL_VARIABLES}
