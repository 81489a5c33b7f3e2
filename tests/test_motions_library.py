"""MotionLibrary sampling (reference states, AMP demonstrations) and the benchmark entry points."""
import json
from pathlib import Path

import numpy as np
import pytest

import motions
from motions import CLIP_NAMES, MotionError, MotionLibrary, load_clip, load_model
from benchmarks.motions import run_benchmark
from motions import summarise_clips


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def lib(model):
    return MotionLibrary(list(CLIP_NAMES), model=model)


def test_description(lib):
    assert lib.clip_names == CLIP_NAMES and lib.num_clips == 3
    assert lib.amp_obs_size == 168 and lib.amp_frame_size == 84
    assert [lib.target_speed(i) for i in range(3)] == [c.speed for c in lib.clips]
    assert lib.target_speed(0) == pytest.approx(0.98, abs=0.01)


def test_demo_shapes_dtype_finite_and_determinism(lib):
    demos = lib.sample_amp_demos(np.random.default_rng(7), 1000)
    assert demos.shape == (1000, 168) and demos.dtype == np.float32
    assert np.isfinite(demos).all()
    again = lib.sample_amp_demos(np.random.default_rng(7), 1000)
    np.testing.assert_array_equal(demos, again)
    other = lib.sample_amp_demos(np.random.default_rng(8), 1000)
    assert not np.array_equal(demos, other)


def test_demos_match_exact_features(lib):
    """Grid interpolation stays within 1 % of each feature's range of the exact clip features."""
    ids, times = lib.sample_times(np.random.default_rng(11), 1500)
    exact = lib.exact_amp_demos(ids, times)
    fast = lib.amp_demos(ids, times)
    spread = np.maximum(exact.max(0) - exact.min(0), 1e-3)
    assert (np.abs(fast - exact).max(0) / spread).max() < 0.01
    # Hinge positions and velocities are piecewise linear between frames: reproduced to float32.
    f = lib.amp_frame_size
    joints = np.r_[lib.amp.layout["joint_positions"], lib.amp.layout["joint_velocities"]]
    for k in range(2):
        cols = k * f + joints
        np.testing.assert_allclose(fast[:, cols], exact[:, cols], atol=1e-4, rtol=1e-5)


def test_demo_frames_are_oldest_first_and_amp_dt_apart(lib, model):
    clip_ids = np.array([0, 1, 2, 2])
    times = np.array([0.5, 0.4, 0.01, 0.79])  # the last two cross the loop seam
    demos = lib.amp_demos(clip_ids, times)
    f = lib.amp_frame_size
    for k, offset in enumerate([-lib.amp_dt, 0.0]):
        qpos, qvel = lib.states(clip_ids, times + offset)
        frames = motions.compute_amp_features(model, qpos, qvel)
        np.testing.assert_allclose(demos[:, k * f:(k + 1) * f], frames, atol=0.02)


def test_reference_states(lib, model):
    rng = np.random.default_rng(5)
    ids, times = lib.sample_times(rng, 3000)
    assert ids.dtype == np.int64 and set(np.unique(ids)) == {0, 1, 2}
    durations = np.array([c.duration for c in lib.clips])
    assert (times >= 0).all() and (times < durations[ids]).all()
    assert times.max() > 0.95 * durations[ids].min()
    qpos, qvel = lib.states(ids[:10], times[:10])
    assert qpos.shape == (10, 35) and qvel.shape == (10, 34)
    for i in range(10):
        q, v = lib.state(ids[i], times[i])
        np.testing.assert_array_equal(qpos[i], q)
        np.testing.assert_array_equal(qvel[i], v)
        np.testing.assert_array_equal(q, lib.clips[ids[i]].sample(times[i])[0])
    q, v = lib.sample_state(np.random.default_rng(1), 4)
    assert q.shape == (4, 35) and v.shape == (4, 34)


def test_weights(model):
    lib = MotionLibrary(["walk", "run"], model=model, weights=[0.0, 2.0])
    ids, _ = lib.sample_times(np.random.default_rng(0), 500)
    assert (ids == 1).all()
    for bad in ([1.0], [-1.0, 2.0], [0.0, 0.0], [np.nan, 1.0]):
        with pytest.raises(MotionError, match="weights"):
            MotionLibrary(["walk", "run"], model=model, weights=bad)
    with pytest.raises(MotionError):
        MotionLibrary([], model=model)


def test_library_accepts_clips_paths_and_non_looping(tmp_path, model):
    doc = json.loads((Path(motions.__file__).parent / "data" / "humanoid3d_jog.txt").read_text())
    doc["Loop"] = "none"
    path = tmp_path / "jog_once.txt"
    path.write_text(json.dumps(doc))
    lib = MotionLibrary([load_clip("walk", model), str(path)], model=model, amp_num_frames=3,
                        amp_dt=1 / 60)
    assert lib.clip_names == ("walk", "jog_once") and lib.amp_obs_size == 252
    # Before the start of a non-looping clip every stacked frame is the first frame.
    demo = lib.amp_demos(np.array([1]), np.array([0.0]))[0].reshape(3, 84)
    np.testing.assert_allclose(demo, np.repeat(demo[-1:], 3, axis=0))
    assert np.isfinite(lib.sample_amp_demos(np.random.default_rng(0), 256)).all()
    with pytest.raises(MotionError, match="no_such"):
        MotionLibrary([str(tmp_path / "no_such.txt")], model=model)


def test_benchmark_and_summary():
    result = run_benchmark(seconds=0.2)
    assert all(isinstance(v, float) for v in result.values())
    for key in ("motions_amp_obs_per_s", "motions_mj_forward_per_s", "motions_amp_obs_per_mj_forward",
                "motions_target_amp_obs_per_s"):
        assert result[key] > 0
    assert result["motions_target_amp_obs_per_s"] == 50_000.0
    assert result["motions_amp_obs_per_s"] >= result["motions_target_amp_obs_per_s"]
    summary = summarise_clips()
    assert [s["name"] for s in summary] == list(CLIP_NAMES)
    assert summary[2]["frames"] == 25 and summary[2]["loop"] is True
    assert summary[2]["speed"] == pytest.approx(3.56, abs=0.01)
