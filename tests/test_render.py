"""`phased-amp render` writes a valid, moving video of the shipped policy offscreen (no display), and
`phased-amp export` writes a policy folder that eval and render read but resume refuses."""
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PRETRAINED = ROOT / "pretrained" / "walk"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "phased-amp"), *args], capture_output=True, text=True, timeout=300, cwd=ROOT)


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_render_writes_a_valid_moving_video(tmp_path, suffix):
    out = tmp_path / f"walk{suffix}"
    proc = _cli("render", "--run", str(PRETRAINED), "--out", str(out), "--seconds", "1", "--width", "160",
                "--height", "120", "--fps", "15")
    assert proc.returncode == 0, proc.stderr[-3000:]
    frames = iio.imread(out)
    assert frames.shape == (16, 120, 160, 3)  # 15 fps x 1 s, and the first frame
    assert frames.std() > 5  # not a blank picture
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
