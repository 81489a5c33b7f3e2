"""The evaluation episodes seen from above: the paths evaluate_policy records (targets reached, replaced by
the timeout, open) and their figure (learner/app/paths_figure.py)."""
import gzip
import json

import numpy as np
import pytest

from actors.env import HumanoidEnv
from actors.env_config import EnvConfig
from learner.app.config import NetworkConfig
from learner.app.evaluate import evaluate_policy, untrained_policy
from learner.app.paths_figure import draw_paths, episode_title, path_files, read_paths_data, write_eval_paths

SMALL_NET = NetworkConfig(policy_hidden=(32, 32), disc_hidden=(32, 32))


def _rollout(**env_fields):
    env = HumanoidEnv(EnvConfig(episode_seconds=1.0, **env_fields))
    policy = untrained_policy(env, SMALL_NET, seed=0)
    return env, evaluate_policy(policy, env, episodes=3, seed=4, max_steps=20, measure_pose=False)


@pytest.fixture(scope="module")
def near_targets():
    """Every target within 0.3 m of the root, inside the 0.5 m reach radius: reached almost every step."""
    return _rollout(target_distance=(0.0, 0.3))


@pytest.fixture(scope="module")
def far_targets():
    """Targets 3-4 m away that time out after 0.1 s (3 control steps)."""
    return _rollout(target_distance=(3.0, 4.0), target_timeout_seconds=0.1)


def _statuses(episode):
    return [t["status"] for t in episode["targets"]]


def test_paths_count_the_reached_targets_the_eval_counts(near_targets):
    env, result = near_targets
    paths = result["episode_paths"]
    assert len(paths) == result["episodes"] == 3
    assert sum(p["steps"] for p in paths) == result["steps"]
    assert np.mean([p["targets_reached"] for p in paths]) == pytest.approx(result["targets_per_episode"])
    assert sum(p["targets_reached"] for p in paths) > 10  # reaches do happen
    for p in paths:
        statuses = _statuses(p)
        assert statuses.count("reached") == p["targets_reached"]
        assert statuses[-1] == "open" and statuses.count("open") == 1
        assert "replaced" not in statuses  # no timeout set
        assert len(p["path"]) == p["steps"] and len(p["start"]) == 2
        ended = [t["step"] for t in p["targets"][:-1]]
        assert ended == sorted(set(ended)) and all(1 <= s <= p["steps"] for s in ended)
        # each target lay within 0.3 m of the root when it was placed; a reached one within the radius then
        for t in p["targets"][:-1]:
            root = p["path"][t["step"] - 1]
            assert np.hypot(t["xy"][0] - root[0], t["xy"][1] - root[1]) < env.config.target_reached_radius
    assert [p["default_pose"] for p in paths] == [False, True, False]
    assert all(p["fell"] for p in paths if p["steps"] < 20)  # only a fall ends one before max_steps
    assert result["fall_rate"] == pytest.approx(np.mean([p["fell"] for p in paths]))


def test_a_target_moved_without_a_reach_is_a_timeout_replacement(far_targets):
    _, result = far_targets
    for p in result["episode_paths"]:
        assert p["targets_reached"] == 0
        assert _statuses(p) == ["replaced"] * (p["steps"] // 3) + ["open"]
        assert [t["step"] for t in p["targets"][:-1]] == list(range(3, p["steps"] + 1, 3))
        starts = [np.hypot(t["xy"][0] - p["start"][0], t["xy"][1] - p["start"][1]) for t in p["targets"]]
        assert max(starts) > 2.0  # far targets, not the near ones of a reach


def _green_pixels(png):
    import matplotlib.image

    rgb = matplotlib.image.imread(png)[..., :3]
    return int(((rgb[..., 1] > rgb[..., 0] + 0.15) & (rgb[..., 1] > rgb[..., 2] + 0.15)).sum())


def test_the_figure_and_its_sidecar_are_written(tmp_path, near_targets, far_targets):
    env, near = near_targets
    _, far = far_targets
    out = tmp_path / "eval.json"
    drawn = write_eval_paths(out, near["episode_paths"], run_name="tiny", step=7,
                             radius=env.config.target_reached_radius,
                             probe={"ahead": near["episode_paths"][:2], "behind": far["episode_paths"]})
    files = path_files(out)
    assert drawn == [files["figure"], files["probe_figure"]] == [tmp_path / "eval_paths.png",
                                                                   tmp_path / "eval_probe_paths.png"]
    for png in drawn:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert _green_pixels(files["figure"]) > 200  # the reached targets are drawn
    data = read_paths_data(files["data"])
    assert data["episodes"] == json.loads(json.dumps(near["episode_paths"]))
    assert data["run"] == "tiny" and data["step"] == 7 and set(data["direction_probe"]) == {"ahead", "behind"}
    assert len(gzip.decompress(files["data"].read_bytes())) > files["data"].stat().st_size  # compressed
    # drawn again without a probe: no stale probe figure is left beside it
    assert write_eval_paths(out, far["episode_paths"], run_name="tiny", step=8, radius=0.5) == [files["figure"]]
    assert not files["probe_figure"].exists()
    assert _green_pixels(files["figure"]) == 0  # nothing reached this time
    assert path_files(tmp_path / "eval-s3.json")["figure"] == tmp_path / "eval-s3_paths.png"


def test_panel_titles_and_broken_states():
    episode = {"start": [0.0, 0.0], "start_heading": 0.0, "path": [[0.1, 0.0], [None, None]],
               "targets": [{"xy": [0.2, 0.0], "status": "reached", "step": 1}, {"xy": [1.0, 1.0], "status": "open"}],
               "targets_reached": 1, "fell": True, "unstable": True, "default_pose": True, "steps": 2}
    assert episode_title(episode) == "1 target, unstable, default pose"
    assert episode_title(dict(episode, fell=False, default_pose=False, targets=[])) == "0 targets, clip start"


def test_a_blown_up_path_still_draws(tmp_path):
    episode = {"start": [0.0, 0.0], "start_heading": None, "path": [[0.1, 0.0], [None, None]],
               "targets": [{"xy": [1.0, 1.0], "status": "open"}], "targets_reached": 0, "fell": True,
               "unstable": True, "default_pose": False, "steps": 2}
    png = draw_paths([(None, [episode])], tmp_path / "p.png", title="t", radius=0.5)
    assert png.stat().st_size > 5_000
