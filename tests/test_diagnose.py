"""`phased-amp diagnose`: the separability measures it reports, and the command on the shipped policy."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from actors.batch import motion_library
from actors.env_config import EnvConfig
from learner.app.diagnose import auc_separation, probe_accuracy

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def test_column_names_cover_the_stacked_observation_without_excluded_joints():
    amp = motion_library(EnvConfig(amp_excluded_joints=("neck_x", "neck_y", "neck_z"))).amp
    names = amp.column_names
    assert len(names) == amp.size == len(set(names))
    assert names[0] == "f0.root_height" and names[len(names) // 2] == "f1.root_height"
    assert not any("neck" in n for n in names)
    assert "f1.joint_velocities.right_knee" in names and "f0.key_body_positions.head.z" in names


def test_auc_separation_is_zero_for_one_distribution_and_one_for_disjoint_ones():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(4000, 3)), rng.normal(size=(4000, 3))
    b[:, 1] += 10.0   # disjoint
    a[:, 2] = b[:, 2] = 1e-17 * rng.normal(size=4000)  # constant up to rounding
    s = auc_separation(a, b)
    assert s[0] < 0.05 and s[1] == 1.0 and s[2] == 0.0


def test_probe_accuracy_near_chance_for_one_distribution_and_high_when_separable():
    rng = np.random.default_rng(1)
    same = probe_accuracy(rng.normal(size=(1500, 8)), rng.normal(size=(1500, 8)))
    shifted = rng.normal(size=(1500, 8))
    shifted[:, 0] += 3.0
    apart = probe_accuracy(shifted, rng.normal(size=(1500, 8)))
    assert 0.3 < same < 0.7
    assert apart > 0.9


def test_diagnose_command_on_the_shipped_walk_policy(tmp_path):
    out = tmp_path / "diagnose.json"
    proc = subprocess.run([str(BIN / "phased-amp"), "diagnose", "--run", str(ROOT / "pretrained" / "walk"),
                           "--envs", "4", "--steps", "40", "--top", "5", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "most separating single columns" in proc.stdout
    result = json.loads(out.read_text())
    assert result["samples_per_side"] == 4 * 30
    for view in result["discriminator"].values():
        assert all(math.isfinite(v) for v in view.values())
        assert 0.0 <= view["agent_accuracy"] <= 1.0
    assert set(result["probe_agent_accuracy"]) >= {"all", "root_height", "joint_positions"}
    assert len(result["most_separating_columns"]) == 5
    seps = [c["separation"] for c in result["most_separating_columns"]]
    assert seps == sorted(seps, reverse=True) and 0.0 < seps[0] <= 1.0


def test_diagnose_rejects_a_folder_that_is_not_a_run(tmp_path):
    proc = subprocess.run([str(BIN / "phased-amp"), "diagnose", "--run", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "config.json" in proc.stderr and "Traceback" not in proc.stderr


def test_disc_gp_sweep_script_on_noise_free_rollouts_of_the_shipped_policy():
    """docs/scripts/disc_gp_sweep.py, behind docs/recipe.md's GP and noise-free-batch figures, still runs."""
    script = ROOT / "docs" / "scripts" / "disc_gp_sweep.py"
    proc = subprocess.run([sys.executable, str(script), str(ROOT / "pretrained" / "walk"), "--gp", "10,40",
                           "--updates", "2", "--envs", "4", "--steps", "30", "--deterministic"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [l for l in proc.stdout.splitlines() if l.startswith("GP")]
    assert [l.split(":")[0].split()[1] for l in lines] == ["10.0", "40.0"]
    for line in lines:
        acc = float(line.split("agent accuracy ")[1].split(",")[0])
        assert 0.0 <= acc <= 1.0
