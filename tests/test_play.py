"""`phased-amp play`: MuJoCo's viewer shows the shipped policy, its reference clip and the target on a real X
server (Xvfb, Mesa's GL) and the keypad moves the env's target, which the policy then turns to; with no
display, an offscreen MUJOCO_GL, a display that does not open or a bad --run it says so in one line (exit 2)."""
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from imageio.v3 import imwrite

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent / "phased-amp"
PRETRAINED = ROOT / "pretrained" / "walk"
#: The last line of the keys block `play` prints once the viewer's window is up.
KEYS_END = "reference clip on / off"


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"`{name}` is missing: `make test` installs it (make xvfb: apt-get install xvfb x11-apps xdotool)")
    return path


@pytest.fixture
def xvfb_display():
    """A real X server (Xvfb, 640 x 480, 24 bits) on a free display number; yields ":N"."""
    read, write = os.pipe()
    proc = subprocess.Popen([_tool("Xvfb"), "-displayfd", str(write), "-screen", "0", "640x480x24", "-nolisten", "tcp"],
                            pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as lines:
        number = lines.readline().strip()
    if not number:
        proc.kill()
        pytest.fail("Xvfb did not start")
    yield f":{number}"
    proc.terminate()
    proc.wait(timeout=10)


def _env(display: str | None, **extra: str) -> dict:
    """This process's environment with only ``display`` (None: none) and ``extra``; the tests' own offscreen
    MUJOCO_GL left out."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    if display is not None:
        env["DISPLAY"] = display
    return env | extra


def _refused(proc: subprocess.CompletedProcess, *fragments: str) -> None:
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def _play(*args: str, env: dict, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN), "play", *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def read_xwd(data: bytes) -> np.ndarray:
    """An (height, width, 3) uint8 picture from `xwd`'s dump of a TrueColor screen (24 or 32 bits a pixel)."""
    header = struct.unpack(">25I", data[:100])
    header_size, width, height, byte_order, bits_per_pixel, bytes_per_line = (header[i] for i in (0, 4, 5, 7, 11, 12))
    masks, colours = header[14:17], header[19]
    assert bits_per_pixel in (24, 32), bits_per_pixel
    size = bits_per_pixel // 8
    rows = np.frombuffer(data, dtype=np.uint8, count=height * bytes_per_line, offset=header_size + 12 * colours)
    octets = rows.reshape(height, bytes_per_line)[:, :width * size].reshape(height, width, size).astype(np.uint32)
    order = range(size) if byte_order == 0 else range(size - 1, -1, -1)  # 0: least significant byte first
    pixels = sum(octets[..., i] << (8 * k) for k, i in enumerate(order))
    return np.stack([(pixels & m) >> (int(m).bit_length() - 8) for m in masks], axis=-1).astype(np.uint8)


def screenshot(display: str) -> np.ndarray:
    dump = subprocess.run([_tool("xwd"), "-root", "-silent", "-display", display], capture_output=True, check=True,
                          timeout=30).stdout
    return read_xwd(dump)


def picture_figures(image: np.ndarray) -> dict:
    """What tells a drawn scene from a blank screen: how many distinct colours, and how many pixels are the
    reference clip's orange, the target's red and the character's grey."""
    r, g, b = image.reshape(-1, 3).astype(int).T
    spread = np.maximum(np.maximum(r, g), b) - np.minimum(np.minimum(r, g), b)
    return {"colours": len(np.unique((r << 16) | (g << 8) | b)),
            "orange": int(np.sum((r > 140) & (r - g > 30) & (g - b > 30))),
            "red": int(np.sum((r > 120) & (g < 0.5 * r) & (b < 0.5 * r) & (np.abs(g - b) < 25))),
            "grey": int(np.sum((spread < 12) & (r > 60) & (r < 230)))}


def looks_drawn(figures: dict) -> bool:
    return figures["colours"] > 500 and figures["orange"] > 500 and figures["red"] >= 10 and figures["grey"] > 500


def _ctrl_c_as_at_a_terminal() -> None:
    """In play's process before it starts: SIGINT as a terminal delivers it. A suite started in the background
    (``cmd &`` without job control, as CI runners and nohup do) passes SIGINT on ignored, and Python then raises
    no KeyboardInterrupt for it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_play_shows_the_policy_and_the_keypad_moves_its_target(xvfb_display, tmp_path):
    # Play runs until the test has seen the scene and the keypad's target, then gets Ctrl-C: on a starved
    # machine Mesa's software GL can take many seconds to draw, which a fixed --seconds window would race.
    # --seconds only bounds a play the test failed to stop.
    env = _env(xvfb_display)
    proc = subprocess.Popen([str(BIN), "play", "--run", str(PRETRAINED), "--seconds", "300", "--seed", "1"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_ctrl_c_as_at_a_terminal)
    out: list[str] = []
    window_up, target_moved = threading.Event(), threading.Event()

    def read_stdout() -> None:
        for line in proc.stdout:
            out.append(line)
            if KEYS_END in line:
                window_up.set()
            if line.startswith("target 3 m left: ("):
                target_moved.set()
        window_up.set()  # the end of the output: play has ended, too
        target_moved.set()

    reader = threading.Thread(target=read_stdout, daemon=True)
    reader.start()
    try:
        window_up.wait(timeout=120)
        assert KEYS_END in "".join(out) and proc.poll() is None, "".join(out)
        subprocess.run([_tool("xdotool"), "key", "KP_4"], env=env, check=True, timeout=30)
        deadline = time.monotonic() + 240
        while True:  # Mesa's software GL draws a few frames a second: take the screen until the scene is there
            image = screenshot(xvfb_display)
            figures = picture_figures(image)
            if looks_drawn(figures) or proc.poll() is not None or time.monotonic() > deadline:
                break
            time.sleep(0.25)
        target_moved.wait(timeout=60)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=10)
    stderr = proc.stderr.read()
    text = "".join(out)
    imwrite(tmp_path / "play.png", image)  # kept for a look when the picture figures fail
    assert proc.returncode == 130, text + stderr[-3000:]  # ended by Ctrl-C, as a user ends it
    assert "Traceback" not in stderr, stderr[-3000:]
    assert looks_drawn(figures), (figures, tmp_path / "play.png")
    assert "keypad 8 / 4 / 6 / 2" in text and "target 3 m left: (" in text, text
    played = [line for line in text.splitlines() if line.startswith("played ")]
    assert played and " 0 control steps" not in played[0], text


def test_the_target_a_key_places_is_the_one_the_policy_sees_and_turns_to():
    from learner.app.evaluate import load_run
    from learner.app.play import TARGET_DISTANCE, TARGET_KEYS
    from learner.app.policy_playback import PolicyPlayback, heading_and_left

    run = load_run(PRETRAINED)
    playback = PolicyPlayback(run)
    target_obs = run.env.observation_layout["target"]
    turns = {}
    for where, angle in TARGET_KEYS.values():
        playback.reset(seed=0, options={"default_pose": False})
        target = playback.move_target(angle, TARGET_DISTANCE)
        np.testing.assert_allclose(run.env.target_xy, target)
        np.testing.assert_allclose(playback.obs[target_obs],
                                   [TARGET_DISTANCE * math.cos(angle), TARGET_DISTANCE * math.sin(angle)], atol=1e-5)
        previous, turned = heading_and_left(run.env.data.qpos)[0], 0.0
        for _ in range(45):  # 1.5 s
            playback.step()
            heading = heading_and_left(run.env.data.qpos)[0]
            turned += (heading - previous + math.pi) % (2 * math.pi) - math.pi
            previous = heading
        assert not playback.terminated
        np.testing.assert_allclose(playback.info["target_xy"], target)  # not reached, not replaced
        turns[where] = math.degrees(turned)
    assert turns["left"] > 20 and turns["right"] < -20, turns


def test_play_without_a_display_says_so_and_points_to_render():
    _refused(_play("--run", str(PRETRAINED), env=_env(None)), "no display", "phased-amp render")


@pytest.mark.parametrize("backend", ["egl", "osmesa"])
def test_play_refuses_an_offscreen_mujoco_gl(backend):
    _refused(_play("--run", str(PRETRAINED), env=_env(":0", MUJOCO_GL=backend)), f"MUJOCO_GL={backend}", "GLFW")


def test_play_with_a_display_that_does_not_open_says_so():
    _refused(_play("--run", str(PRETRAINED), "--seconds", "1", env=_env(":9876")), "cannot open the display :9876")


def test_play_refuses_a_bad_run_folder(tmp_path):
    _refused(_play("--run", str(tmp_path / "nothing"), env=_env(":0")), "config.json", "no such file")
