"""The OpenGL backend of MuJoCo's offscreen renderer: MuJoCo reads ``MUJOCO_GL`` when it is imported, so the
entry points choose it before anything imports mujoco."""
from __future__ import annotations

import ctypes.util
import os


def choose_gl_backend() -> str:
    """``MUJOCO_GL`` as set, else EGL where libEGL is found, else OSMesa (both render with no display)."""
    backend = os.environ.get("MUJOCO_GL") or ("egl" if ctypes.util.find_library("EGL") else "osmesa")
    os.environ["MUJOCO_GL"] = backend
    if backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return backend


def current_gl_backend() -> str:
    return os.environ.get("MUJOCO_GL", "")
