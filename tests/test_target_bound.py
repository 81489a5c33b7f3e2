"""docs/scripts/target_bound.py, behind docs/recipe.md's bound on targets per episode: the unicycle on
draws whose answer is known, and the script end to end."""
import importlib.util
import math
import subprocess
import sys
from pathlib import Path

from actors.env_config import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "scripts" / "target_bound.py"


def _bound():
    spec = importlib.util.spec_from_file_location("target_bound", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_unicycle_reaches_straight_ahead_targets_at_its_speed():
    bound = _bound()
    # 2 m ahead, 0.5 m radius: 1.5 m at 1 m/s, 46 control steps at 30 Hz (45 leave it exactly at the
    # radius): 6 targets in 300 steps, none when a 1 s timeout replaces each first.
    ahead = EnvConfig(target_distance=(2.0, 2.0), target_angle=(0.0, 0.0))
    assert bound.targets_per_episode(1.0, 90.0, ahead, 0.0, episodes=8) == 6.0
    assert bound.targets_per_episode(2.0, 90.0, ahead, 0.0, episodes=8) == 13.0  # 23 steps each
    assert bound.targets_per_episode(1.0, 90.0, ahead, 1.0, episodes=8) == 0.0
    # Behind it, turning faster reaches more; a turning circle wider than the target's distance never does.
    behind = EnvConfig(target_distance=(2.0, 2.0), target_angle=(math.pi, math.pi))
    slow, fast = (bound.targets_per_episode(1.0, w, behind, 0.0, episodes=8) for w in (60.0, 180.0))
    assert 0 < slow < fast < 6.0
    assert bound.targets_per_episode(1.0, 10.0, behind, 0.0, episodes=8) == 0.0


def test_the_script_prints_the_clips_turning_and_the_bounds():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--motion", "walk", "--speed", "0.9", "--turn-rate", "90",
                           "--timeout", "5", "--episodes", "200", "--probe"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert "walk" in out and "turn median" in out
    assert "timeout 5 s, 0.9 m/s: 90 deg/s" in out and "timeout 0 s, 0.9 m/s: 90 deg/s" in out
    assert all(f"{d:<6} 0.9 m/s" in out for d in ("ahead", "side", "behind"))
