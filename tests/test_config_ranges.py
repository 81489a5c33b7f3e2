"""Every numeric setting has one declared range (learner/app/config_ranges.py), checked where a run's config is
validated: a huge finite value is refused naming the field, before anything runs or is written."""
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from actors.env_config import EnvConfig
from actors.vec_env import VecHumanoidEnv
from learner.app.config import ConfigError, TrainConfig, preset_config
from learner.app.config_ranges import RANGES

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
SECTIONS = ("run", "env", "network", "ppo", "amp", "balancer")


def _numeric_annotation(annotation: str) -> bool:
    return any(word in annotation for word in ("int", "float")) and "bool" not in annotation


def test_every_numeric_field_of_every_section_has_exactly_one_declared_range():
    config = preset_config("default")
    declared = set()
    for section in SECTIONS:
        for f in dataclasses.fields(getattr(config, section)):
            if _numeric_annotation(str(f.type)):
                declared.add(f"{section}.{f.name}")
    assert declared == set(RANGES)


@pytest.mark.parametrize("preset", ["default", "paper"])
def test_the_presets_lie_inside_their_ranges(preset):
    preset_config(preset)  # validates the ranges


def test_every_committed_run_config_still_loads():
    paths = [p for p in REPO.rglob("config.json") if ".venv" not in p.parts and "runs" != p.parts[-3:-2]]
    assert len(paths) >= 10
    for path in paths:
        TrainConfig.load(path)


def _huge(value):
    if isinstance(value, tuple):
        return [_huge(v) for v in value]
    return 10**30 if isinstance(value, int) else 1e308


@pytest.mark.parametrize("key", sorted(RANGES))
def test_a_huge_finite_value_is_refused_naming_the_field(key):
    section, name = key.split(".")
    value = getattr(getattr(preset_config("default"), section), name)
    huge = _huge(value if value is not None else 1.0)
    with pytest.raises(ConfigError) as err:
        preset_config("default").with_settings([f"{key}={json.dumps(huge)}"])
    assert name in str(err.value)


@pytest.mark.parametrize("setting", ["env.action_scale=1e308", "env.pd_kp_scale=1e308", "ppo.actor_lr=1e308",
                                     "amp.gp_weight=1e308", "env.episode_seconds=1e308"])
def test_train_refuses_a_huge_setting_with_one_line_writing_nothing(tmp_path, setting):
    out = tmp_path / "run"
    proc = subprocess.run([str(BIN / "phased-amp"), "train", "--set", setting, "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and setting.split("=")[0].split(".")[1] in lines[0] and "expected" in lines[0], proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("edge", [dict(pd_kp_scale=2.0, pd_kd_scale=1.0, action_scale=2.0),
                                  dict(pd_kp_scale=2.0, pd_kd_scale=10.0, action_scale=2.0),
                                  dict(pd_kp_scale=0.0, pd_kd_scale=0.5, action_scale=2.0)])
def test_the_pd_ranges_edges_stay_numerically_stable_under_random_actions(edge):
    """Uniform random actions are harsher than any policy's; MuJoCo may still reset a rare simulation
    (the env ends that episode as unstable), but the state stays finite and episodes run."""
    env = VecHumanoidEnv(EnvConfig(**edge), num_envs=16, seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    unstable, steps = 0, 200
    for _ in range(steps):
        obs, _, _, _, info = env.step(rng.uniform(-1, 1, (16, env.single_action_space.shape[0])).astype(np.float32))
        unstable += int(info["unstable"].sum())
        assert np.isfinite(obs).all()
    assert unstable <= 0.005 * 16 * steps


def test_damping_below_half_the_stiffness_is_refused():
    with pytest.raises(ValueError, match=r"pd_kp_scale = 2.0: expected <= 2 x pd_kd_scale = 1"):
        EnvConfig(pd_kp_scale=2.0, pd_kd_scale=0.5)
