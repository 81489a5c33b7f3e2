"""MuJoCo's OpenGL backend, chosen before mujoco is imported (it reads ``MUJOCO_GL`` then): with no display
and no ``MUJOCO_GL``, the first of EGL and OSMesa that really makes a context, said at the first render."""
from __future__ import annotations

import ctypes
import logging
import os
import platform

logger = logging.getLogger(__name__)

#: The offscreen backends in the order tried, with the shared libraries each one loads.
OFFSCREEN_LIBRARIES = {"egl": ("libEGL.so.1", "libEGL.so"),
                       "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")}

# EGL and OpenGL enums (EGL 1.5 and GL headers).
_EGL_PLATFORM_DEVICE_EXT = 0x313F
_EGL_OPENGL_API = 0x30A2
#: The frame buffer MuJoCo's EGL backend asks for: RGBA8, depth 24, stencil 8, a pbuffer, desktop OpenGL.
_EGL_CONFIG = (0x3024, 8, 0x3023, 8, 0x3022, 8, 0x3021, 8, 0x3025, 24, 0x3026, 8, 0x303F, 0x308E,
               0x3033, 0x0001, 0x3040, 0x0008, 0x3038)
_GL_RGBA, _GL_UNSIGNED_BYTE = 0x1908, 0x1401

_chosen: str | None = None
#: The line saying what this process chose, until its first render logs it.
_unsaid: str | None = None


def choose_gl_backend() -> str:
    """The ``MUJOCO_GL`` mujoco will read: the user's where set; else, on Linux with no ``DISPLAY`` or
    ``WAYLAND_DISPLAY``, the first offscreen backend that works (set in the environment, so Ray workers
    inherit it); else "" (MuJoCo's default, GLFW, which windows need). Decided once per process; a
    ``PYOPENGL_PLATFORM`` the user set limits the choice to that backend."""
    global _chosen
    if _chosen is None:
        _chosen = _choose()
    return _chosen


def say_gl_choice() -> None:
    """Log, once, the backend this process chose (or that none works): the renderers call it before their
    first frame, so that a process that never renders says nothing. Silent where the user's ``MUJOCO_GL``,
    a display or the parent process decided."""
    global _unsaid
    if _unsaid is not None:
        logger.warning(_unsaid)
        _unsaid = None


def current_gl_backend() -> str:
    """The backend the imported mujoco renders with ("egl", "osmesa", "glfw", ...)."""
    import mujoco

    module = getattr(getattr(mujoco, "GLContext", None), "__module__", "") or ""
    return module.removeprefix("mujoco.") if module.count(".") == 1 else os.environ.get("MUJOCO_GL", "")


def _choose() -> str:
    global _unsaid
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if platform.system() != "Linux" or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return ""
    wanted = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    for backend, works in (("egl", _egl_works), ("osmesa", _osmesa_works)):
        if wanted in ("", backend) and works():
            os.environ["MUJOCO_GL"] = backend
            _unsaid = (f"phased-amp: no display, so MuJoCo renders offscreen with MUJOCO_GL={backend} "
                       f"(set MUJOCO_GL to choose)")
            return backend
    limited = f" for PYOPENGL_PLATFORM={wanted}" if wanted else ""
    _unsaid = (f"phased-amp: no display and neither EGL nor OSMesa makes an OpenGL context{limited}: rendering "
               "will fail (install libegl1 or libosmesa6, e.g. `make gl`, or set MUJOCO_GL)")
    return ""


def _load(backend: str) -> ctypes.CDLL | None:
    for name in OFFSCREEN_LIBRARIES[backend]:
        try:
            return ctypes.CDLL(name)
        except OSError:
            continue
    return None


def _egl_works() -> bool:
    """A display on one of EGL's devices initialises and makes an OpenGL context (the path MuJoCo's EGL
    backend takes, device displays, which need no window system)."""
    egl = _load("egl")
    if egl is None:
        return False
    c_int_p, c_void_p_p = ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(ctypes.c_void_p)
    egl.eglGetProcAddress.restype, egl.eglGetProcAddress.argtypes = ctypes.c_void_p, [ctypes.c_char_p]
    query_address = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    display_address = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if not (query_address and display_address):
        return False
    query_devices = ctypes.CFUNCTYPE(ctypes.c_uint32, ctypes.c_int32, c_void_p_p, c_int_p)(query_address)
    get_display = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint32, ctypes.c_void_p, c_int_p)(display_address)
    for name, restype, argtypes in (
            ("eglInitialize", ctypes.c_uint32, [ctypes.c_void_p, c_int_p, c_int_p]),
            ("eglChooseConfig", ctypes.c_uint32, [ctypes.c_void_p, c_int_p, c_void_p_p, ctypes.c_int32, c_int_p]),
            ("eglBindAPI", ctypes.c_uint32, [ctypes.c_uint32]),
            ("eglCreateContext", ctypes.c_void_p, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, c_int_p]),
            ("eglDestroyContext", ctypes.c_uint32, [ctypes.c_void_p, ctypes.c_void_p]),
            ("eglTerminate", ctypes.c_uint32, [ctypes.c_void_p])):
        function = getattr(egl, name)
        function.restype, function.argtypes = restype, argtypes
    count = ctypes.c_int32()
    if not query_devices(0, None, ctypes.byref(count)) or count.value < 1:
        return False
    devices = (ctypes.c_void_p * count.value)()
    if not query_devices(count.value, devices, ctypes.byref(count)):
        return False
    for device in devices[:count.value]:
        display = get_display(_EGL_PLATFORM_DEVICE_EXT, device, None)
        if display and _egl_display_makes_context(egl, display):
            return True
    return False


def _egl_display_makes_context(egl: ctypes.CDLL, display: int) -> bool:
    major, minor = ctypes.c_int32(), ctypes.c_int32()
    if not egl.eglInitialize(display, ctypes.byref(major), ctypes.byref(minor)):
        return False
    try:
        config, found = ctypes.c_void_p(), ctypes.c_int32()
        attributes = (ctypes.c_int32 * len(_EGL_CONFIG))(*_EGL_CONFIG)
        if not egl.eglChooseConfig(display, attributes, ctypes.byref(config), 1, ctypes.byref(found)):
            return False
        if found.value < 1 or not egl.eglBindAPI(_EGL_OPENGL_API):
            return False
        context = egl.eglCreateContext(display, config, None, None)
        if not context:
            return False
        egl.eglDestroyContext(display, context)
        return True
    finally:
        egl.eglTerminate(display)


def _osmesa_works() -> bool:
    """OSMesa makes an RGBA context (depth 24, stencil 8, as MuJoCo's OSMesa backend) current on a tiny
    buffer."""
    osmesa = _load("osmesa")
    if osmesa is None:
        return False
    osmesa.OSMesaCreateContextExt.restype = ctypes.c_void_p
    osmesa.OSMesaCreateContextExt.argtypes = [ctypes.c_uint32, ctypes.c_int32, ctypes.c_int32, ctypes.c_int32,
                                              ctypes.c_void_p]
    osmesa.OSMesaMakeCurrent.restype = ctypes.c_ubyte
    osmesa.OSMesaMakeCurrent.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int32,
                                         ctypes.c_int32]
    osmesa.OSMesaDestroyContext.restype, osmesa.OSMesaDestroyContext.argtypes = None, [ctypes.c_void_p]
    context = osmesa.OSMesaCreateContextExt(_GL_RGBA, 24, 8, 0, None)
    if not context:
        return False
    buffer = (ctypes.c_ubyte * (4 * 4 * 4))()
    try:
        return bool(osmesa.OSMesaMakeCurrent(context, buffer, _GL_UNSIGNED_BYTE, 4, 4))
    finally:
        osmesa.OSMesaMakeCurrent(None, None, 0, 0, 0)  # release before destroying
        osmesa.OSMesaDestroyContext(context)
