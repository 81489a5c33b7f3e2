"""MuJoCo's OpenGL backend as the project chooses it on import (motions.gl), in fresh processes: a working
offscreen one with no display (said once), EGL checked for real, a display or the user's choice left alone,
and Ray workers that inherit the driver's choice without saying it again."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from motions import gl
from offscreen import headless_env

ROOT = Path(__file__).resolve().parents[1]
CHOSE = "MuJoCo renders offscreen with MUJOCO_GL="
#: Renders a frame of each of two humanoid envs, then prints the variable and the backend mujoco loaded.
RENDER = ("import os\nfrom actors.env import HumanoidEnv\nfrom actors.env_config import EnvConfig\n"
          "from motions.gl import choose_gl_backend, current_gl_backend\n"
          "choose_gl_backend()\n"
          "for seed in (0, 1):\n"
          "    env = HumanoidEnv(EnvConfig(), render_mode='rgb_array', width=32, height=24)\n"
          "    env.reset(seed=seed)\n"
          "    assert env.render().std() > 5\n"
          "    env.close()\n"
          "print(os.environ.get('MUJOCO_GL'), current_gl_backend())\n")
#: glvnd reads its EGL drivers from these files: none, so EGL has no device although libEGL loads.
NO_EGL_DRIVER = {"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent/egl_vendor.json"}


def _python(code: str, **env_vars: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter with no display and no GL variable, plus ``env_vars``."""
    env = headless_env()
    env.update(PYTHONPATH=str(ROOT), **env_vars)
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120)


def _osmesa_present() -> bool:
    return gl._load("osmesa") is not None


def test_no_display_picks_a_working_offscreen_backend_and_says_it_once():
    proc = _python(RENDER)
    assert proc.returncode == 0, proc.stderr[-3000:]
    variable, loaded = proc.stdout.split()
    assert variable == loaded and loaded in ("egl", "osmesa")
    assert proc.stderr.count(CHOSE) == 1 and f"{CHOSE}{loaded} " in proc.stderr, proc.stderr
    # A process that never renders (a refused command, training) chooses as well but says nothing.
    proc = _python("import os, actors.env, learner.app.cli\nprint(os.environ['MUJOCO_GL'])\n")
    assert proc.returncode == 0 and proc.stdout.strip() == loaded and "MUJOCO_GL" not in proc.stderr, proc.stderr


def test_egl_that_cannot_make_a_context_is_not_chosen():
    """libEGL loads but has no driver: the check fails, and OSMesa renders (or one line says none works)."""
    assert gl._load("egl") is not None, "libEGL is missing: `make gl` installs it"
    proc = _python(RENDER, **NO_EGL_DRIVER)
    if _osmesa_present():
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert proc.stdout.split() == ["osmesa", "osmesa"]
        assert proc.stderr.count(CHOSE) == 1
    else:
        assert proc.returncode == 1
        assert proc.stderr.count("neither EGL nor OSMesa makes an OpenGL context") == 1, proc.stderr


def test_a_display_leaves_mujocos_default_for_windows():
    code = ("import os, motions, mujoco\nfrom motions.gl import current_gl_backend\n"
            "print(os.environ.get('MUJOCO_GL', 'unset'), current_gl_backend())\n")
    for display in ({"DISPLAY": ":99"}, {"WAYLAND_DISPLAY": "wayland-9"}):
        proc = _python(code, **display)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert proc.stdout.split() == ["unset", "glfw"] and "MUJOCO_GL" not in proc.stderr


def test_the_users_variables_are_kept():
    code = "import os, actors.env, mujoco\nprint(os.environ.get('MUJOCO_GL'), os.environ.get('PYOPENGL_PLATFORM'))\n"
    proc = _python(code, MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
    assert proc.stdout.split() == ["egl", "egl"] and "MUJOCO_GL" not in proc.stderr, proc.stderr
    if _osmesa_present():
        # PYOPENGL_PLATFORM alone limits the choice: EGL would work here, but PyOpenGL is set for OSMesa.
        proc = _python(RENDER, PYOPENGL_PLATFORM="osmesa")
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert proc.stdout.split() == ["osmesa", "osmesa"] and proc.stderr.count(CHOSE) == 1
        proc = _python(RENDER, MUJOCO_GL="osmesa", **NO_EGL_DRIVER)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert proc.stdout.split() == ["osmesa", "osmesa"] and CHOSE not in proc.stderr


def test_ray_workers_inherit_the_choice_and_do_not_repeat_it(ray_local):
    @ray_local.remote
    def choose_and_render_in_a_worker():
        import importlib
        import logging

        import motions.gl
        from actors.env import HumanoidEnv
        from actors.env_config import EnvConfig

        said = []
        handler = logging.Handler()
        handler.emit = said.append
        logging.getLogger("motions.gl").addHandler(handler)
        fresh = importlib.reload(motions.gl)  # as a new worker process imports it (a worker may be reused)
        fresh.choose_gl_backend()
        fresh.say_gl_choice()
        env = HumanoidEnv(EnvConfig(), render_mode="rgb_array", width=32, height=24)
        env.reset(seed=0)
        frame = env.render()
        env.close()
        return os.environ.get("MUJOCO_GL"), fresh.current_gl_backend(), float(np.std(frame)), len(said)

    variable, loaded, spread, said = ray_local.get(choose_and_render_in_a_worker.remote())
    assert variable == os.environ.get("MUJOCO_GL") and loaded == (variable or "glfw")
    assert spread > 5 and said == 0
