"""`phased-amp render` writes a valid, moving video of the shipped policy offscreen (no display), and
`phased-amp export` writes a policy folder that eval and render read but resume refuses."""
import re
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from offscreen import headless_env

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PRETRAINED = ROOT / "pretrained" / "walk"


def _cli(*args: str) -> subprocess.CompletedProcess:
    """The command with no display and no GL variable set: it chooses the offscreen backend itself."""
    env = headless_env()
    return subprocess.run([str(BIN / "phased-amp"), *args], capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env=env)


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_render_writes_a_valid_moving_video(tmp_path, suffix):
    out = tmp_path / f"walk{suffix}"
    proc = _cli("render", "--run", str(PRETRAINED), "--out", str(out), "--seconds", "1", "--width", "160",
                "--height", "120", "--fps", "15")
    assert proc.returncode == 0, proc.stderr[-3000:]
    backend = proc.stdout.rsplit("MUJOCO_GL=", 1)[1].rstrip(")\n")
    assert backend in ("egl", "osmesa") and f"offscreen with MUJOCO_GL={backend} " in proc.stderr
    frames = iio.imread(out)
    assert frames.shape == (16, 120, 160, 3)  # 15 fps x 1 s, and the first frame
    assert frames.std() > 5  # not a blank picture
    assert frames[:, :20].mean() > 150  # the sky above the horizon, not black
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 0.5  # the character moved
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # no temporary file left


def test_render_refuses_an_unknown_video_type(tmp_path):
    proc = _cli("render", "--run", str(PRETRAINED), "--out", str(tmp_path / "walk.avi"))
    assert proc.returncode == 2 and "must end in .mp4 or .gif" in proc.stderr
    assert not list(tmp_path.iterdir())


def test_export_writes_a_policy_that_eval_reads_and_resume_refuses(tmp_path):
    out = tmp_path / "policy"
    assert _cli("export", "--run", str(PRETRAINED), "--out", str(out)).returncode == 0
    names = {p.name for p in out.iterdir()}
    assert {"config.json", "checkpoints", "metrics.jsonl", "eval.json"} <= names
    (policy,) = (out / "checkpoints").iterdir()
    assert policy.stat().st_size < 3_000_000
    proc = _cli("eval", "--run", str(out), "--episodes", "1", "--out", str(tmp_path / "e.json"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = _cli("train", "--resume", "--out", str(out))
    assert proc.returncode == 2 and "exported policy" in proc.stderr


def test_the_sky_and_the_headlight_are_visual_only():
    """The shipped MJCF and the same MJCF without its skybox and headlight step bit for bit alike."""
    import mujoco

    from motions.model import MODEL_PATH

    shipped = MODEL_PATH.read_text()
    plain = re.sub(r'\s*<texture name="sky"[^>]*/>', "", re.sub(r"\s*<visual>.*?</visual>", "", shipped, flags=re.S))
    models = [mujoco.MjModel.from_xml_string(text) for text in (shipped, plain)]
    assert models[0].ntex == models[1].ntex + 1
    assert models[0].vis.headlight.ambient[0] > models[1].vis.headlight.ambient[0]
    datas = [mujoco.MjData(m) for m in models]
    rng = np.random.default_rng(0)
    contacts = 0
    for _ in range(300):
        ctrl = rng.uniform(-1, 1, size=models[0].nu)
        for model, data in zip(models, datas):
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data)
        contacts += datas[0].ncon
    assert contacts > 0  # the floor was touched
    np.testing.assert_array_equal(datas[0].qpos, datas[1].qpos)
    np.testing.assert_array_equal(datas[0].qvel, datas[1].qvel)


_TWO_TARGETS_SCRIPT = r"""
import json, sys
import numpy as np
from motions.gl import choose_gl_backend
choose_gl_backend()
import mujoco
from learner.app.evaluate import load_run
from learner.app.policy_playback import PolicyPlayback, REACHED_RGBA, TARGET_RGBA, TRAIL_RGBA

run = load_run(__import__("pathlib").Path(sys.argv[1]))
playback = PolicyPlayback(run)
playback.reset(seed=0, options={"default_pose": False})
first = playback.move_target(0.0, 0.0)  # on the root: reached at the next step, and a new target drawn
frames, found = [], []
camera = mujoco.MjvCamera()
camera.type = mujoco.mjtCamera.mjCAMERA_FREE
camera.distance, camera.elevation, camera.azimuth = 10.0, -89.0, 90.0
with mujoco.Renderer(run.env.model, 240, 320) as renderer:
    for _ in range(12):
        playback.step()
        camera.lookat[:] = (*(first + playback.info["target_xy"]) / 2, 0.0)  # both targets in view
        renderer.update_scene(run.env.data, camera=camera)
        playback.draw(renderer.scene, run.env.data.qpos, reference=False)
        colours = [tuple(np.round(renderer.scene.geoms[i].rgba, 2)) for i in range(renderer.scene.ngeom)]
        found.append({name: colours.count(tuple(np.round(np.array(rgba, dtype=np.float32), 2)))
                      for name, rgba in (("reached", REACHED_RGBA), ("current", TARGET_RGBA), ("trail", TRAIL_RGBA))})
        frames.append(renderer.render().astype(int))
image = frames[-1]
red = ((image[..., 0] > 150) & (image[..., 1] < 90) & (image[..., 2] < 90)).sum()
green = ((image[..., 1] > 130) & (image[..., 0] < 110) & (image[..., 2] < 120)).sum()
print(json.dumps({"past": playback.past_targets, "first": list(first), "current": list(playback.info["target_xy"]),
                  "found": found, "red_pixels": int(red), "green_pixels": int(green)}))
"""


def test_a_render_shows_the_reached_target_beside_the_current_one_and_the_trail(tmp_path):
    env = headless_env()
    proc = subprocess.run([sys.executable, "-c", _TWO_TARGETS_SCRIPT, str(PRETRAINED)], capture_output=True,
                          text=True, timeout=300, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = __import__("json").loads(proc.stdout.strip().splitlines()[-1])
    (x, y, reached), = out["past"]  # the first target, reached once; the new one is not
    assert reached and np.allclose([x, y], out["first"], atol=1e-6)
    assert not np.allclose(out["current"], out["first"])
    assert all(f["reached"] == 1 and f["current"] == 1 for f in out["found"]), out["found"]
    assert out["found"][-1]["trail"] >= 1 and out["found"][0]["trail"] == 1
    assert out["red_pixels"] > 0 and out["green_pixels"] > 0, out
