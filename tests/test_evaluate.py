"""Pose error (motions/pose_error.py) and evaluation of policies and run folders (learner/app/evaluate.py)."""
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from actors.env import HumanoidEnv
from actors.env_config import EnvConfig
from nets.networks import ActorCritic, Discriminator, style_reward
from nets.normalizer import RunningNormalizer
from learner.amp import AMPDiscriminatorTrainer
from learner.app.checkpoint import CheckpointError, save_checkpoint, to_torch_tree
from learner.app.config import NetworkConfig, preset_config
from learner.app.evaluate import evaluate_policy, evaluate_run, load_run, untrained_policy
from learner.app.paths_figure import read_paths_data
from learner.app.stats import mean_ci
from motions.pose_error import PoseErrorMetric, quat_angle
from learner.ppo import PPO
from motions import load_clip, load_model
from motions.rotations import quat_from_axis_angle, quat_mul, yaw_quat
from offscreen import headless_env

SMALL_NET = NetworkConfig(policy_hidden=(32, 32), disc_hidden=(32, 32))


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def walk(model):
    return load_clip("walk", model)


@pytest.fixture(scope="module")
def metric(walk, model):
    return PoseErrorMetric(walk, model, substeps=4)


def _turn_and_shift(qpos, yaw, shift):
    """The same pose turned by ``yaw`` about world z (about the origin) and then translated by ``shift``."""
    q = np.array(qpos, dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    x, y = q[0], q[1]
    q[0], q[1] = c * x - s * y + shift[0], s * x + c * y + shift[1]
    q[2] += shift[2]
    q[3:7] = quat_mul(yaw_quat(yaw), q[3:7])
    return q


# ------------------------------------------------------------------------------------------- pose error

def test_grid_layout(metric, walk):
    assert metric.grid_size == (walk.num_frames - 1) * 4 + 1
    assert len(metric.body_ids) == metric.model.nbody - 2 and "pelvis" not in metric.body_names
    np.testing.assert_allclose(metric.grid_qpos[::4], walk.qpos, atol=1e-12)


def test_reference_frames_and_in_between_states_score_zero(metric, walk):
    out = metric.batch(walk.qpos)
    for key in ("position", "rotation", "joint", "total"):
        assert np.abs(out[key]).max() < 1e-7, key
    # Interpolated states a quarter, half and three quarters of the way between frames (grid points).
    times = (np.arange(walk.num_frames - 1)[:, None] + np.array([0.25, 0.5, 0.75])[None]).reshape(-1)
    qpos, _ = walk.sample_batch(times * walk.frame_dt)
    out = metric.batch(qpos)
    assert out["total"].max() < 1e-7
    # Nearest-frame search: interior states are matched to their own grid point.
    expected = np.round(times * 4).astype(int)
    interior = (expected > 4) & (expected < metric.grid_size - 5)
    np.testing.assert_array_equal(out["index"][interior], expected[interior])
    # Off-grid times are not exact but bounded by the grid spacing (1/120 s of motion).
    rng = np.random.default_rng(0)
    qpos, _ = walk.sample_batch(rng.random(50) * walk.duration)
    out = metric.batch(qpos)
    assert 0.0 < out["total"].max() < 0.02


def test_known_joint_offset(metric, walk):
    frame = 19  # mid-clip, away from the loop seam
    g = 4 * frame
    qpos = walk.qpos[frame].copy()
    qpos[7:] += 0.1
    exact = metric.error_to(qpos, g)
    assert exact["joint"] == pytest.approx(0.1, abs=1e-12)
    assert exact["rotation"] < 1e-7
    assert 0.0 < exact["position"] < 0.3
    assert exact["total"] == pytest.approx(0.7 * 0.1 + 0.1 * exact["position"] + 0.2 * exact["rotation"], abs=1e-12)
    near = metric(qpos)
    assert near["total"] <= exact["total"] + 1e-12
    assert abs(near["index"] - g) <= 4          # within one clip frame of the offset frame
    assert near["joint"] == pytest.approx(0.1, abs=0.01)
    assert near["total"] == pytest.approx(0.7 * 0.1, abs=0.03)
    # A larger single-hinge offset shows up in the joint term with weight 1/28.
    qpos = walk.qpos[frame].copy()
    qpos[7 + 3] += 0.56
    assert metric.error_to(qpos, g)["joint"] == pytest.approx(0.56 / 28, abs=1e-12)


def test_heading_and_position_invariance(metric, walk):
    rng = np.random.default_rng(1)
    for frame in (5, 17, 30):
        qpos = walk.qpos[frame].copy()
        qpos[7:] += rng.normal(0.0, 0.05, qpos.size - 7)
        qpos[3:7] = quat_mul(qpos[3:7], quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.1))  # a tilt too
        base = metric(qpos)
        assert base["total"] > 1e-3
        for yaw, shift in ((0.7, (3.0, -2.0, 0.0)), (-2.9, (-10.0, 4.0, 0.25)), (math.pi, (0.0, 0.0, 0.0))):
            moved = metric(_turn_and_shift(qpos, yaw, shift))
            for key in ("position", "rotation", "joint", "total"):
                assert moved[key] == pytest.approx(base[key], abs=1e-9), (frame, yaw, key)
            assert moved["index"] == base["index"]
        # A rotation about a horizontal axis is not a heading change: the error must grow.
        tilted = qpos.copy()
        tilted[3:7] = quat_mul(quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.4), qpos[3:7])
        assert metric(tilted)["rotation"] > base["rotation"] + 0.2


def test_nearest_search_matches_brute_force(metric, walk, model):
    rng = np.random.default_rng(2)
    idx = rng.integers(0, metric.grid_size, 6)
    qpos = metric.grid_qpos[idx].copy()
    qpos[:, 7:] += rng.normal(0.0, 0.08, (idx.size, qpos.shape[1] - 7))
    out = metric.batch(qpos)
    for i, q in enumerate(qpos):
        totals = [metric.error_to(q, g)["total"] for g in range(metric.grid_size)]
        assert out["index"][i] == int(np.argmin(totals))
        assert out["total"][i] == pytest.approx(min(totals), abs=1e-12)
        # single-state call, qpos + qvel call and MjData call agree with the batch
        single = metric(q)
        assert single["index"] == out["index"][i] and single["total"] == pytest.approx(out["total"][i], abs=1e-12)
        assert metric(q, np.zeros(model.nv))["total"] == pytest.approx(single["total"], abs=1e-12)
        data = mujoco.MjData(model)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        assert metric(data)["total"] == pytest.approx(single["total"], abs=1e-12)
    # small noise on a grid state: the search returns that state
    q = metric.grid_qpos[70].copy()
    q[7:] += 0.005
    assert metric(q)["index"] == 70


def test_quat_angle():
    axis = np.array([0.0, 0.6, 0.8])
    a = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.4)
    b = quat_mul(quat_from_axis_angle(axis, 0.3), a)
    assert quat_angle(a, b) == pytest.approx(0.3, abs=1e-12)
    assert quat_angle(a, -b) == pytest.approx(0.3, abs=1e-12)  # q and -q are the same rotation
    assert quat_angle(a, quat_mul(quat_from_axis_angle(axis, 1e-7), a)) == pytest.approx(1e-7, rel=1e-5)


# ------------------------------------------------------------------------------------------- evaluation

@pytest.fixture(scope="module")
def short_env():
    return HumanoidEnv(EnvConfig(episode_seconds=0.5))


def test_evaluate_untrained_policy(short_env):
    env = short_env
    policy = untrained_policy(env, SMALL_NET, seed=0)
    torch.manual_seed(0)
    disc = Discriminator(env.amp_obs_size, (32, 32))
    result = evaluate_policy(policy, env, discriminator=disc, episodes=3, seed=5)
    max_len = env.config.max_episode_steps
    assert result["episodes"] == 3 and result["seed"] == 5
    assert 0.0 <= result["fall_rate"] <= 1.0
    assert result["no_fall_share"] == pytest.approx(1.0 - result["fall_rate"])
    assert result["task_completion"] == {"targets_per_episode": result["targets_per_episode"],
                                         "no_fall_share": result["no_fall_share"]}
    assert 1.0 <= result["episode_length_mean"] <= max_len
    assert result["steps"] == pytest.approx(3 * result["episode_length_mean"])
    assert 0.0 <= result["disc_reward"] <= 1.0  # lsgan
    assert 0.0 <= result["task_reward_mean"] <= 1.0
    assert result["targets_per_episode"] >= 0.0
    for key in ("pose_error", "pose_error_position", "pose_error_rotation", "pose_error_joint"):
        assert math.isfinite(result[key]) and result[key] > 0.0, key
    assert result["pose_error_rotation"] <= math.pi
    assert result["pose_error"] == pytest.approx(0.1 * result["pose_error_position"]
                                                 + 0.2 * result["pose_error_rotation"]
                                                 + 0.7 * result["pose_error_joint"], rel=1e-9)
    # same seed, same numbers; stochastic actions differ
    assert evaluate_policy(policy, env, discriminator=disc, episodes=3, seed=5) == result
    noisy = evaluate_policy(policy, env, discriminator=disc, episodes=3, seed=5, deterministic=False)
    assert noisy["pose_error"] != result["pose_error"]
    # without a discriminator there is no style reward, the rest still works
    assert evaluate_policy(policy, env, episodes=1, seed=5)["disc_reward"] is None


def test_evaluation_alternates_reference_and_default_pose_starts_and_measures_speed(short_env):
    env = short_env
    policy = untrained_policy(env, SMALL_NET, seed=0)
    result = evaluate_policy(policy, env, episodes=4, seed=2)
    assert result["starts"] == "alternate"
    ref, default = result["from_reference"], result["from_default_pose"]
    assert ref["episodes"] == default["episodes"] == 2
    assert result["fall_rate"] == pytest.approx((ref["fall_rate"] + default["fall_rate"]) / 2)
    assert result["episode_length_mean"] == pytest.approx((ref["episode_length_mean"]
                                                           + default["episode_length_mean"]) / 2)
    assert result["clip_speed"] == pytest.approx(env.library.clips[0].speed)
    assert result["speed_ratio"] == pytest.approx(result["forward_speed_mean"] / result["clip_speed"])
    # The env's own draw is still available; both kinds of start are what the halves say they are.
    assert "from_reference" not in evaluate_policy(policy, env, episodes=2, seed=2, starts="env")
    for default_pose in (False, True):
        assert env.reset(seed=3, options={"default_pose": default_pose})[1]["default_pose"] is default_pose
    with pytest.raises(ValueError, match="starts"):
        evaluate_policy(policy, env, episodes=1, starts="sometimes")


def test_forward_speed_is_the_root_velocity_along_the_heading():
    # Driving the PD targets with a walking clip's own joint angles from a clip start moves the root
    # forward, along its heading: a positive share of the clip's speed.
    env = HumanoidEnv(EnvConfig(episode_seconds=0.4))
    clip = env.library.clips[0]

    class ClipTargets(torch.nn.Module):  # a policy that outputs the clip's next joint angles
        obs_size, action_size = env.observation_size, env.action_size

        def __init__(self):
            super().__init__()
            self.t = 0.0

        def act(self, obs, deterministic=True, generator=None):
            self.t += env.config.control_dt
            return torch.as_tensor(env.action_for_targets(clip.sample(self.t)[0][7:]))[None], None, None

    result = evaluate_policy(ClipTargets(), env, episodes=1, seed=0)
    assert 0.2 < result["speed_ratio"] < 1.5, result["speed_ratio"]


def test_evaluate_policy_rejects_a_policy_of_other_sizes(short_env):
    with pytest.raises(ValueError, match="obs"):
        evaluate_policy(ActorCritic(10, short_env.action_size, (8,)), short_env, episodes=1)


def _write_run(tmp_path, episode_seconds=0.3):
    config = preset_config("default", iterations=4, actors=1, envs_per_actor=2, horizon=4, out=str(tmp_path))
    config.env = config.env.replace(episode_seconds=episode_seconds)
    config.network = SMALL_NET
    config.validate().save(tmp_path / "config.json")
    return config


def test_evaluate_run_end_to_end(tmp_path):
    config = _write_run(tmp_path)
    env = HumanoidEnv(config.env)
    torch.manual_seed(3)
    ac = ActorCritic(env.observation_size, env.action_size, SMALL_NET.policy_hidden)
    disc = Discriminator(env.amp_obs_size, SMALL_NET.disc_hidden)
    rng = np.random.default_rng(0)
    obs_norm, amp_norm = RunningNormalizer(env.observation_size), RunningNormalizer(env.amp_obs_size)
    obs_norm.update(rng.normal(0.3, 2.0, (64, env.observation_size)))
    amp_norm.update(rng.normal(-0.2, 1.5, (64, env.amp_obs_size)))
    # The layout of Trainer.save: the PPO and AMP trainers' state dicts, numpy arrays as tensors.
    save_checkpoint(tmp_path, {
        "step": 4, "env_steps": 32, "policy_version": 4,
        "ppo": PPO(ac, config.ppo).state_dict(),
        "amp": to_torch_tree(AMPDiscriminatorTrainer(disc, config.amp).state_dict()),
        "obs_norm": to_torch_tree(obs_norm.state_dict()), "amp_norm": to_torch_tree(amp_norm.state_dict()),
        "balancer": {}, "actors": [], "rng": {}, "config": config.to_dict()})

    result = evaluate_run(tmp_path, episodes=2, seed=1)
    written = json.loads((tmp_path / "eval.json").read_text())
    assert written == json.loads(json.dumps(result))
    assert result["step"] == 4 and result["env_steps"] == 32 and result["episodes"] == 2
    assert result["checkpoint"] == "step-0000004.pt"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".eval.json")]  # no temp file left

    # The loaded objects are the saved ones: the same numbers as evaluating them directly.
    run = load_run(tmp_path)
    assert torch.equal(run.actor_critic.actor.log_std, ac.actor.log_std)
    np.testing.assert_allclose(run.amp_norm.mean, amp_norm.mean)
    direct = evaluate_policy(ac, env, obs_norm=obs_norm, discriminator=disc, amp_norm=amp_norm,
                             style_form=config.amp.form, episodes=2, seed=1)
    paths = direct.pop("episode_paths")
    for key, value in direct.items():
        assert result[key] == value, key
    # The episodes' paths go beside eval.json, not into it: a gzipped sidecar and their figure.
    assert "episode_paths" not in result and "episode_paths" not in written
    sidecar = read_paths_data(tmp_path / "eval_paths.json.gz")
    assert sidecar["episodes"] == json.loads(json.dumps(paths)) and sidecar["step"] == 4
    assert result["targets_per_episode_ci95"] == mean_ci([e["targets_reached"] for e in paths])[1]
    assert sidecar["target_reached_radius"] == config.env.target_reached_radius
    assert (tmp_path / "eval_paths.png").stat().st_size > 10_000
    # and the style reward really goes through the amp normaliser: without it the number changes
    assert evaluate_policy(ac, env, obs_norm=obs_norm, discriminator=disc, episodes=2, seed=1)["disc_reward"] \
        != pytest.approx(result["disc_reward"], abs=1e-9)
    assert style_reward(np.zeros(1), "lsgan")[0] == pytest.approx(0.75)


def test_eval_draws_the_paths_of_its_episodes_and_of_the_probe(tmp_path, capsys):
    from learner.app.cli import main

    config = _write_run(tmp_path)
    env = HumanoidEnv(config.env)
    _save_untrained(tmp_path, config, env)
    assert main(["eval", "--run", str(tmp_path), "--episodes", "2", "--directions", "2"]) == 0
    printed = capsys.readouterr().out
    assert f"{tmp_path / 'eval_paths.png'}, the probe's in {tmp_path / 'eval_probe_paths.png'}" in printed
    written = json.loads((tmp_path / "eval.json").read_text())
    probe = read_paths_data(tmp_path / "eval_paths.json.gz")["direction_probe"]
    assert set(probe) == {"ahead", "side", "behind"}
    for direction, episodes in probe.items():
        assert "episode_paths" not in written["direction_probe"][direction]
        assert len(episodes) == 2
        assert written["direction_probe"][direction]["targets_per_episode_ci95"] == mean_ci(
            [e["targets_reached"] for e in episodes])[1]
        assert sum(e["targets_reached"] for e in episodes) / 2 == written["direction_probe"][direction][
            "targets_per_episode"]
    assert (tmp_path / "eval_probe_paths.png").stat().st_size > 10_000
    # --no-paths draws nothing
    out = tmp_path / "other.json"
    assert main(["eval", "--run", str(tmp_path), "--episodes", "1", "--out", str(out), "--no-paths"]) == 0
    assert "drew" not in capsys.readouterr().out
    assert out.is_file() and not list(tmp_path.glob("other_paths*"))


def test_eval_keeps_every_target_unless_told_to_use_the_training_timeout(tmp_path, capsys):
    """A run trained with env.target_timeout_seconds is scored on the task itself (targets stay until
    reached), its figure with the timeout beside it; --training-timeout scores it as it trained."""
    from learner.app.cli import main

    config = _write_run(tmp_path)
    config.env = config.env.replace(task_form="location", target_timeout_seconds=0.1, target_distance=(20.0, 30.0))
    config.validate().save(tmp_path / "config.json")
    _save_untrained(tmp_path, config, HumanoidEnv(config.env))

    def statuses(paths):
        return {t.get("status") for episode in paths for t in episode["targets"]}

    assert main(["eval", "--run", str(tmp_path), "--episodes", "2", "--directions", "1"]) == 0
    written = json.loads((tmp_path / "eval.json").read_text())
    assert written["target_timeout_seconds"] == 0.0 and written["training_target_timeout_seconds"] == 0.1
    assert written["with_training_timeout"] == {"targets_per_episode": 0.0, "fall_rate": written["fall_rate"]}
    data = read_paths_data(tmp_path / "eval_paths.json.gz")
    assert statuses(data["episodes"]) == {"open"}  # 0.3 s episodes, targets 20 m away: never replaced
    assert all(statuses(p) == {"open"} for p in data["direction_probe"].values())

    assert main(["eval", "--run", str(tmp_path), "--episodes", "2", "--training-timeout"]) == 0
    capsys.readouterr()
    written = json.loads((tmp_path / "eval.json").read_text())
    assert written["target_timeout_seconds"] == 0.1 and "with_training_timeout" not in written
    assert "replaced" in statuses(read_paths_data(tmp_path / "eval_paths.json.gz")["episodes"])


def test_render_keeps_every_target_unless_told_to_use_the_training_timeout(tmp_path):
    """render scores like eval: a run's training timeout replaces targets only with --training-timeout."""
    config = _write_run(tmp_path, episode_seconds=1.0)
    config.env = config.env.replace(task_form="location", target_timeout_seconds=0.1, target_distance=(20.0, 30.0))
    config.validate().save(tmp_path / "config.json")
    _save_untrained(tmp_path, config, HumanoidEnv(config.env))
    env = headless_env()

    def render(*flags):
        proc = subprocess.run([str(Path(sys.executable).parent / "phased-amp"), "render", "--run", str(tmp_path),
                               "--out", str(tmp_path / "v.gif"), "--seconds", "0.5", "--width", "32",
                               "--height", "32", "--fps", "10", "--from-default-pose", *flags],
                              capture_output=True, text=True, timeout=300, env=env)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc.stdout

    assert "replaced" not in render()
    assert re.search(r", [1-9]\d* replaced unreached", render("--training-timeout"))


def _save_untrained(tmp_path, config, env):
    ac = untrained_policy(env, SMALL_NET, seed=0)
    disc = Discriminator(env.amp_obs_size, SMALL_NET.disc_hidden)
    norm = lambda n: to_torch_tree(RunningNormalizer(n).state_dict())  # noqa: E731
    save_checkpoint(tmp_path, {
        "step": 2, "env_steps": 16, "policy_version": 2, "ppo": PPO(ac, config.ppo).state_dict(),
        "amp": to_torch_tree(AMPDiscriminatorTrainer(disc, config.amp).state_dict()),
        "obs_norm": norm(env.observation_size), "amp_norm": norm(env.amp_obs_size),
        "balancer": {}, "actors": [], "rng": {}, "config": config.to_dict()})


def test_corrupt_checkpoint_names_the_file(tmp_path):
    _write_run(tmp_path)
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    bad = folder / "step-0000001.pt"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(CheckpointError, match="step-0000001.pt"):
        evaluate_run(tmp_path, episodes=1)
    assert not (tmp_path / "eval.json").exists()


def test_missing_run_files_are_named(tmp_path):
    with pytest.raises(CheckpointError, match="config.json"):
        evaluate_run(tmp_path, episodes=1)
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="config.json"):
        evaluate_run(tmp_path, episodes=1)
    _write_run(tmp_path)
    with pytest.raises(CheckpointError, match="checkpoints"):
        evaluate_run(tmp_path, episodes=1)


def test_checkpoint_that_does_not_fit_the_config(tmp_path):
    config = _write_run(tmp_path)
    env = HumanoidEnv(config.env)
    ac = ActorCritic(env.observation_size, env.action_size, (16,))  # config says (32, 32)
    disc = Discriminator(env.amp_obs_size, SMALL_NET.disc_hidden)
    norm = lambda n: to_torch_tree(RunningNormalizer(n).state_dict())  # noqa: E731
    save_checkpoint(tmp_path, {
        "step": 1, "env_steps": 8, "policy_version": 1, "ppo": {"actor_critic": ac.state_dict()},
        "amp": {"discriminator": disc.state_dict()}, "obs_norm": norm(env.observation_size),
        "amp_norm": norm(env.amp_obs_size), "balancer": {}, "actors": [], "rng": {}, "config": config.to_dict()})
    with pytest.raises(CheckpointError, match=r"step-0000001\.pt.*does not fit"):
        evaluate_run(tmp_path, episodes=1)
