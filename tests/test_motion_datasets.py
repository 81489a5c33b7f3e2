"""Motion datasets: what --motion names (shipped clips and datasets, clip files, dataset TOML files), clips of
different frame rates in one library at their weights, path speeds, the shipped `locomotion` data against its
SOURCES, the pose error over a dataset, and bad datasets refused in one line (real MuJoCo, real CLI)."""
import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from actors.batch import motion_library
from actors.env_config import EnvConfig
from motions import (DATASET_NAMES, MotionError, MotionLibrary, describe, load_clip, load_dataset, load_model,
                     resolve_motion)
from motions.clip import DATA_DIR
from motions.dataset import heading_range_deg
from motions.pose_error import PoseErrorMetric

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent / "phased-amp"
LONG = DATA_DIR / "long"


@pytest.fixture(scope="module")
def model():
    return load_model()


def _write_dataset(folder: Path, body: str, name: str = "set.toml") -> Path:
    path = folder / name
    path.write_text(body)
    return path


def test_what_motion_names_resolves_to_a_dataset(tmp_path):
    walk = resolve_motion("walk")
    assert walk.name == "walk" and [e.path for e in walk.entries] == [DATA_DIR / "humanoid3d_walk.txt"]
    loco = resolve_motion("locomotion")
    assert "locomotion" in DATASET_NAMES and loco.source == DATA_DIR / "locomotion.toml"
    assert [e.path.name for e in loco.entries][:2] == ["humanoid3d_walk.txt", "humanoid3d_long_walk1.txt"]
    assert len(loco.entries) == 7 and [e.mirror for e in loco.entries] == [True] + [False] * 6
    clip_file = resolve_motion(str(LONG / "humanoid3d_long_walk3.txt"))
    assert clip_file.name == "humanoid3d_long_walk3" and len(clip_file.entries) == 1
    own = _write_dataset(tmp_path, '[[clip]]\nfile = "a/b.txt"\nweight = 2\n', "mine.toml")
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "b.txt").write_text((DATA_DIR / "humanoid3d_jog.txt").read_text())
    spec = resolve_motion(str(own))
    assert spec.name == "mine" and spec.entries[0].path == tmp_path / "a" / "b.txt"  # relative to the file
    assert spec.entries[0].weight == 2.0 and spec.entries[0].mirror is False


def test_clips_of_different_frame_rates_mix_at_their_weights_with_per_clip_mirrors(tmp_path, model):
    path = _write_dataset(tmp_path, f'''
description = "walk mirrored, one long walk"
[[clip]]
file = "{DATA_DIR / 'humanoid3d_walk.txt'}"
weight = 1
mirror = true
[[clip]]
file = "{LONG / 'humanoid3d_long_walk3.txt'}"
weight = 3
''')
    lib = motion_library(EnvConfig(motions=(str(path),)), model)
    assert lib.clip_names == ("humanoid3d_walk", "humanoid3d_walk-mirrored", "humanoid3d_long_walk3")
    np.testing.assert_allclose(lib.weights, [0.2, 0.2, 0.6])
    assert [round(c.fps) for c in lib.clips] == [30, 30, 120]
    assert [c.name for c in lib.source_clips] == ["humanoid3d_walk", "humanoid3d_long_walk3"]
    rng = np.random.default_rng(0)
    ids, times = lib.sample_times(rng, 20_000)
    np.testing.assert_allclose(np.bincount(ids, minlength=3) / ids.size, [0.2, 0.2, 0.6], atol=0.015)
    # Demonstrations from the 120 fps clip's grid agree with its exact features, as for the 30 fps clips.
    long_ids = np.full(64, 2)
    long_times = rng.random(64) * lib.clips[2].duration
    grid = lib.amp_demos(long_ids, long_times)
    exact = lib.exact_amp_demos(long_ids, long_times)
    span = exact.max(axis=0) - exact.min(axis=0) + 1e-6
    assert (np.abs(grid - exact) / span).max() < 0.01
    # env.mirror_clips mirrors every clip on top of the dataset's own flags
    both = motion_library(EnvConfig(motions=(str(path),), mirror_clips=True), model)
    assert both.num_clips == 4


def test_each_clips_target_speed_is_its_path_speed(model):
    walk = load_clip("walk", model)
    displacement = np.linalg.norm(walk.root_drift[:2]) / walk.duration
    assert walk.speed == pytest.approx(displacement, rel=0.01)  # straight: about its displacement speed
    long1 = load_clip(LONG / "humanoid3d_long_walk1.txt", model)
    net = np.linalg.norm(long1.qpos[-1, :2] - long1.qpos[0, :2]) / long1.duration
    assert net < 0.05 and long1.speed == pytest.approx(0.92, abs=0.01)  # walks in circles, at 0.92 m/s
    lib = MotionLibrary([long1], model=model)
    assert lib.target_speed(0) == long1.speed
    assert heading_range_deg(long1) == pytest.approx(578, abs=2)
    assert heading_range_deg(walk) < 20


def test_the_shipped_locomotion_files_are_the_ones_sources_names():
    sources = (DATA_DIR / "SOURCES.md").read_text()
    rows = re.findall(r"^\| (long/\S+\.txt) \| (\d+) \| ([0-9a-f]{16}) \|", sources, flags=re.M)
    assert len(rows) == 6
    for name, size, sha16 in rows:
        data = (DATA_DIR / name).read_bytes()
        assert len(data) == int(size) and hashlib.sha256(data).hexdigest()[:16] == sha16, name
    licence = (DATA_DIR / "licenses" / "DeepMimic_LICENSE").read_text()
    assert "MIT" in licence or "Permission is hereby granted" in licence
    rows = describe(load_dataset("locomotion"))
    assert sum(r["share"] for r in rows) == pytest.approx(1.0)
    assert {round(r["heading_range_deg"]) for r in rows} >= {578, 645, 200}


def test_pose_error_over_a_dataset_finds_the_nearest_state_of_any_clip(model):
    clips = [load_clip("walk", model), load_clip(LONG / "humanoid3d_long_walk3.txt", model),
             load_clip(LONG / "humanoid3d_long_walk3_mirror.txt", model)]
    metric = PoseErrorMetric(clips, model)
    # 30 fps: 3 points between frames; 120 fps: the frames alone.
    assert metric.grid_size == (clips[0].num_frames - 1) * 4 + 1 + clips[1].num_frames + clips[2].num_frames
    on_mirror = metric.grid_qpos[np.flatnonzero(metric.grid_clip == 2)[500]]
    hit = metric(on_mirror)
    assert hit["clip"] == 2 and hit["total"] == pytest.approx(0.0, abs=1e-9)
    rng = np.random.default_rng(3)
    qpos = metric.grid_qpos[rng.integers(0, metric.grid_size, 40)].copy()
    qpos[:, 7:] += rng.normal(0.0, 0.1, (40, qpos.shape[1] - 7))
    qpos[:, 3:7] += rng.normal(0.0, 0.05, (40, 4))
    qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
    out = metric.batch(qpos)
    sim = metric.features(qpos)
    for i in range(qpos.shape[0]):  # exhaustive float64 search over the whole grid
        rows = np.full(metric.grid_size, i)
        every = metric.pairwise(type(sim)(sim.positions[rows], sim.root_rotation[rows], sim.joints[rows]),
                                np.arange(metric.grid_size))["total"]
        assert out["total"][i] == pytest.approx(every.min(), abs=1e-12)


def _cli(*args, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN), *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_phased_amp_motions_lists_datasets_and_a_datasets_clips():
    listing = _cli("motions")
    assert listing.returncode == 0, listing.stderr
    loco = next(line for line in listing.stdout.splitlines() if line.startswith("locomotion"))
    assert loco.split()[1:3] == ["8", "152.7"] and "645" in loco
    clips = _cli("motions", "locomotion")
    assert clips.returncode == 0 and "humanoid3d_long_walk2_mirror" in clips.stdout
    assert re.search(r"humanoid3d_long_walk1\s+120\s+32\.79\s+0\.92\s+578", clips.stdout)


BAD_DATASETS = {
    "missing-clip": ('[[clip]]\nfile = "nowhere.txt"\n', "clip 1: clip file", "does not exist"),
    "negative-weight": ('[[clip]]\nfile = "WALK"\nweight = -1\n', "weight must be a finite number >= 0"),
    "all-zero": ('[[clip]]\nfile = "WALK"\nweight = 0\n[[clip]]\nfile = "WALK"\nweight = 0.0\n',
                 "every clip has weight 0"),
    "empty": ('description = "nothing"\n', "lists no clips"),
    "unknown-key": ('[[clip]]\nfile = "WALK"\nspeed = 2\n', "unknown key(s) ['speed']"),
    "not-toml": ('[[clip]\nfile = \n', "not valid TOML"),
    "other-skeleton": ('[[clip]]\nfile = "OTHER"\n', "must be a list of 44 numbers", "another skeleton"),
}


@pytest.mark.parametrize("case", sorted(BAD_DATASETS))
def test_a_bad_dataset_is_refused_in_one_line_before_a_run_folder_is_written(tmp_path, case, model):
    body, *fragments = BAD_DATASETS[case]
    other = json.loads((DATA_DIR / "humanoid3d_walk.txt").read_text())
    other["Frames"] = [row[:40] for row in other["Frames"]]  # a skeleton with fewer joints
    (tmp_path / "other.txt").write_text(json.dumps(other))
    body = body.replace("WALK", str(DATA_DIR / "humanoid3d_walk.txt")).replace("OTHER", "other.txt")
    path = _write_dataset(tmp_path, body, f"{case}.toml")
    with pytest.raises(MotionError) as err:
        load_dataset(str(path), model)
    assert str(path) in str(err.value) and all(f in str(err.value) for f in fragments)
    out = tmp_path / "run"
    proc = _cli("train", "--motion", path, "--iterations", "1", "--envs-per-actor", "4", "--horizon", "8",
                "--out", out)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    line = proc.stderr.strip().splitlines()[-1]
    assert str(path) in line and all(f in line for f in fragments), line
    assert not out.exists()
    listed = _cli("motions", path)
    assert listed.returncode == 2 and str(path) in listed.stderr.strip().splitlines()[-1]


def test_a_run_folder_records_the_clips_its_motions_resolved_to(tmp_path):
    from learner.app.config import preset_config
    from learner.app.run_folder import write_run_folder

    write_run_folder(tmp_path, preset_config("default", motion="locomotion"))
    record = json.loads((tmp_path / "motions.json").read_text())
    assert record["motions"] == ["locomotion"] and len(record["clips"]) == 7
    first = record["clips"][1]
    assert first["clip"] == "humanoid3d_long_walk1" and first["fps"] == pytest.approx(120.0, rel=1e-3)
    assert first["sha256"] == hashlib.sha256(Path(first["file"]).read_bytes()).hexdigest()
