"""Clip loading, conversion and sampling against real MuJoCo and DeepMimic's own skeleton."""
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

import motions
from motions import CLIP_NAMES, MODEL_PATH, MotionClip, MotionError, load_clip, load_model

DATA = Path(motions.__file__).parent / "data"


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def clips(model):
    return {name: load_clip(name, model) for name in CLIP_NAMES}


# -- independent forward kinematics over DeepMimic's humanoid3d.txt (no motions code) ----------------

def _mat(q):
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _deepmimic_fk(skeleton, row):
    """World positions (Y-up) of every DeepMimic joint for one clip row. Columns are consumed in joint-ID
    order: spherical joints 4 (quaternion, w first), revolute joints 1 (angle about their own z)."""
    pos, rot = {}, {}
    col = 8
    for joint in sorted(skeleton, key=lambda j: j["ID"]):
        jid, parent = joint["ID"], joint["Parent"]
        if parent < 0:
            pos[jid], rot[jid] = np.asarray(row[1:4]), _mat(row[4:8])
            continue
        offset = np.array([joint["AttachX"], joint["AttachY"], joint["AttachZ"]])
        assert joint["AttachThetaX"] == joint["AttachThetaY"] == joint["AttachThetaZ"] == 0
        pos[jid] = pos[parent] + rot[parent] @ offset
        if joint["Type"] == "spherical":
            local, col = _mat(row[col:col + 4]), col + 4
        elif joint["Type"] == "revolute":
            local, col = _rot_z(row[col]), col + 1
        else:
            assert joint["Type"] == "fixed"
            local = np.eye(3)
        rot[jid] = rot[parent] @ local
    assert col == len(row)
    return {j["Name"]: pos[j["ID"]] for j in skeleton}


_MJCF_BODY = {"root": "pelvis", "chest": "torso", "neck": "head"}
for _side in ("right", "left"):
    _MJCF_BODY.update({f"{_side}_hip": f"{_side}_thigh", f"{_side}_knee": f"{_side}_shin",
                       f"{_side}_ankle": f"{_side}_foot", f"{_side}_shoulder": f"{_side}_upper_arm",
                       f"{_side}_elbow": f"{_side}_lower_arm", f"{_side}_wrist": f"{_side}_hand"})


@pytest.mark.parametrize("name", CLIP_NAMES)
def test_mujoco_bodies_match_deepmimic_forward_kinematics(model, clips, name):
    skeleton = json.loads((DATA / "humanoid3d.txt").read_text())["Skeleton"]["Joints"]
    rows = json.loads((DATA / f"humanoid3d_{name}.txt").read_text())["Frames"]
    clip = clips[name]
    assert clip.num_frames == len(rows)
    data = mujoco.MjData(model)
    assert len(_MJCF_BODY) == model.nbody - 1
    worst = 0.0
    for qpos, row in zip(clip.qpos, rows):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        for joint, p in _deepmimic_fk(skeleton, row).items():
            expected = np.array([p[0], -p[2], p[1]])  # Y-up -> Z-up
            got = data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, _MJCF_BODY[joint])]
            worst = max(worst, float(np.abs(got - expected).max()))
    assert worst < 1e-9


# -- clip facts --------------------------------------------------------------------------------------

def test_public_api(model):
    assert MODEL_PATH.is_file() and MODEL_PATH.name == "amp_humanoid.xml"
    assert (model.nq, model.nv, model.nu) == (35, 34, 28)
    assert CLIP_NAMES == ("walk", "jog", "run")
    assert motions.KEY_BODIES == ("right_hand", "left_hand", "right_foot", "left_foot", "head")
    assert issubclass(MotionError, ValueError)


@pytest.mark.parametrize("name,frames,speed", [("walk", 39, 0.98), ("jog", 26, 2.80), ("run", 25, 3.56)])
def test_clip_metadata(clips, name, frames, speed):
    clip = clips[name]
    assert clip.name == name and clip.loop
    assert clip.num_frames == frames
    assert clip.fps == pytest.approx(30.0, rel=1e-3)
    assert clip.duration == pytest.approx((frames - 1) / 30.0, rel=1e-3)
    assert clip.speed == pytest.approx(speed, abs=0.01)
    assert clip.qpos.shape == (frames, 35) and clip.qvel.shape == (frames, 34)
    assert clip.qpos.dtype == np.float64
    assert clip.root_drift[0] > 0 and abs(clip.root_drift[1]) < 1e-6 and clip.root_drift[2] == 0
    assert clip.max_clamp == 0.0
    np.testing.assert_allclose(np.linalg.norm(clip.qpos[:, 3:7], axis=1), 1.0, atol=1e-12)


def test_hinges_inside_joint_ranges(model, clips):
    low, high = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
    for clip in clips.values():
        assert (clip.qpos[:, 7:] >= low).all() and (clip.qpos[:, 7:] <= high).all()


def test_qvel_is_finite_difference_of_qpos(model, clips):
    for clip in clips.values():
        expected = np.zeros(model.nv)
        for i in range(clip.num_frames - 1):
            mujoco.mj_differentiatePos(model, expected, clip.frame_dt, clip.qpos[i], clip.qpos[i + 1])
            np.testing.assert_allclose(clip.qvel[i], expected, atol=1e-12)
        # Last frame of a looping clip: its successor is frame 1 of the next cycle.
        successor = clip.qpos[1].copy()
        successor[:3] += clip.root_drift
        mujoco.mj_differentiatePos(model, expected, clip.frame_dt, clip.qpos[-1], successor)
        np.testing.assert_allclose(clip.qvel[-1], expected, atol=1e-12)
        # Root linear velocity is the world-frame position difference.
        np.testing.assert_allclose(clip.qvel[:-1, :3], np.diff(clip.qpos[:, :3], axis=0) / clip.frame_dt,
                                   atol=1e-9)


def test_qvel_integrates_back_to_qpos(model, clips):
    clip = clips["run"]
    q = np.empty(model.nq)
    for i in range(clip.num_frames - 1):
        q[:] = clip.qpos[i]
        mujoco.mj_integratePos(model, q, clip.qvel[i], clip.frame_dt)
        np.testing.assert_allclose(q[:3], clip.qpos[i + 1, :3], atol=1e-12)
        np.testing.assert_allclose(q[7:], clip.qpos[i + 1, 7:], atol=1e-12)
        assert abs(abs(np.dot(q[3:7], clip.qpos[i + 1, 3:7])) - 1) < 1e-12


def test_sampling_at_frame_times_returns_frames(clips):
    for clip in clips.values():
        times = np.arange(clip.num_frames - 1) * clip.frame_dt
        qpos, qvel = clip.sample_batch(times)
        np.testing.assert_allclose(qpos, clip.qpos[:-1], atol=1e-12)
        np.testing.assert_allclose(qvel, clip.qvel[:-1], atol=1e-9)
        last_q, last_v = clip.sample(clip.duration - 1e-12)
        np.testing.assert_allclose(last_q, clip.qpos[-1], atol=1e-9)
        np.testing.assert_allclose(last_v, clip.qvel[-1], atol=1e-6)


def test_sampling_between_frames_interpolates(clips):
    from motions.rotations import quat_slerp
    clip = clips["jog"]
    i = 7
    qpos, qvel = clip.sample((i + 0.25) * clip.frame_dt)
    np.testing.assert_allclose(qpos[7:], 0.75 * clip.qpos[i, 7:] + 0.25 * clip.qpos[i + 1, 7:], atol=1e-12)
    np.testing.assert_allclose(qpos[:3], 0.75 * clip.qpos[i, :3] + 0.25 * clip.qpos[i + 1, :3], atol=1e-12)
    np.testing.assert_allclose(qvel, 0.75 * clip.qvel[i] + 0.25 * clip.qvel[i + 1], atol=1e-9)
    np.testing.assert_allclose(qpos[3:7], quat_slerp(clip.qpos[i, 3:7], clip.qpos[i + 1, 3:7], 0.25),
                               atol=1e-12)
    assert abs(np.linalg.norm(qpos[3:7]) - 1) < 1e-12
    # slerp keeps constant angular speed: the angle to both ends splits 1:3.
    ang = lambda a, b: 2 * math.acos(min(1.0, abs(float(np.dot(a, b)))))
    total = ang(clip.qpos[i, 3:7], clip.qpos[i + 1, 3:7])
    assert ang(clip.qpos[i, 3:7], qpos[3:7]) == pytest.approx(0.25 * total, rel=1e-6)


def test_loop_drift_is_continuous_across_the_wrap(clips):
    for clip in clips.values():
        eps = 1e-7
        before, _ = clip.sample(clip.duration - eps)
        after, _ = clip.sample(clip.duration + eps)
        assert np.abs(after[:3] - before[:3]).max() < 10 * clip.speed * eps + 1e-9
        assert after[0] > clip.qpos[-1, 0] - 1e-6  # no jump back to the start
        # Whole cycles add the drift (forwards and backwards in time) and leave the pose alone.
        t = 0.37 * clip.duration
        base_q, base_v = clip.sample(t)
        for k in (-2, 1, 3):
            q, v = clip.sample(t + k * clip.duration)
            np.testing.assert_allclose(q[:3], base_q[:3] + k * clip.root_drift, atol=1e-9)
            np.testing.assert_allclose(q[3:], base_q[3:], atol=1e-9)
            np.testing.assert_allclose(v, base_v, atol=1e-7)
        # Root x keeps increasing over several cycles.
        xs = clip.sample_batch(np.linspace(0, 4 * clip.duration, 400))[0][:, 0]
        assert (np.diff(xs) > 0).all()


def _write(path, doc):
    path.write_text(json.dumps(doc))
    return path


def _walk_doc():
    return json.loads((DATA / "humanoid3d_walk.txt").read_text())


def test_non_looping_clip_clamps(tmp_path, model):
    doc = _walk_doc()
    doc["Loop"] = "none"
    clip = load_clip(_write(tmp_path / "walk_once.txt", doc), model)
    assert clip.name == "walk_once" and not clip.loop
    q, v = clip.sample(-3.0)
    np.testing.assert_allclose(q, clip.qpos[0], atol=1e-12)
    q, v = clip.sample(clip.duration + 5.0)
    np.testing.assert_allclose(q, clip.qpos[-1], atol=1e-12)
    np.testing.assert_allclose(clip.qvel[-1], clip.qvel[-2])


def test_tiny_quaternion_deviation_is_renormalised(tmp_path, model):
    doc = _walk_doc()
    doc["Frames"][3][4:8] = [v * 1.004 for v in doc["Frames"][3][4:8]]
    clip = load_clip(_write(tmp_path / "scaled.txt", doc), model)
    np.testing.assert_allclose(clip.qpos[3], load_clip("walk", model).qpos[3], atol=1e-12)


def test_clip_arrays_are_read_only(clips):
    with pytest.raises(ValueError):
        clips["walk"].qpos[0, 0] = 1.0


def _mutate(fn):
    def make(tmp_path):
        doc = _walk_doc()
        result = fn(doc)
        return _write(tmp_path / "broken_clip.txt", doc if result is None else result)
    return make


def _raw(text):
    def make(tmp_path):
        path = tmp_path / "broken_clip.txt"
        path.write_text(text)
        return path
    return make


def _set(row, col, value):
    def fn(doc):
        doc["Frames"][row][col] = value
    return fn


def _set_quat(row, col, quat):
    def fn(doc):
        doc["Frames"][row][col:col + 4] = quat
    return fn


def _set_durations(value):
    def fn(doc):
        for row in doc["Frames"]:
            row[0] = value
    return fn


MALFORMED = {
    "not_json": (_raw("{this is not json"), "JSON"),
    "empty_file": (_raw(""), "JSON"),
    "top_level_list": (_mutate(lambda d: d["Frames"]), "object"),
    "missing_loop": (_mutate(lambda d: {"Frames": d["Frames"]}), "Loop"),
    "missing_frames": (_mutate(lambda d: {"Loop": "wrap"}), "Frames"),
    "bad_loop_value": (_mutate(lambda d: {**d, "Loop": "mirror"}), "Loop"),
    "bool_loop_value": (_mutate(lambda d: {**d, "Loop": True}), "Loop"),
    "frames_not_list": (_mutate(lambda d: {**d, "Frames": "abc"}), "Frames"),
    "one_frame": (_mutate(lambda d: {**d, "Frames": d["Frames"][:1]}), "at least 2"),
    "no_frames": (_mutate(lambda d: {**d, "Frames": []}), "at least 2"),
    "short_row": (_mutate(lambda d: d["Frames"].__setitem__(5, d["Frames"][5][:-1])), "44"),
    "long_row": (_mutate(lambda d: d["Frames"][5].append(0.0)), "44"),
    "row_not_list": (_mutate(lambda d: d["Frames"].__setitem__(2, 5.0)), "44"),
    "string_value": (_mutate(_set(4, 9, "0.5")), "not a number"),
    "bool_value": (_mutate(_set(4, 9, True)), "not a number"),
    "nan_value": (_mutate(_set(4, 9, float("nan"))), "not finite"),
    "inf_value": (_mutate(_set(4, 2, float("inf"))), "not finite"),
    "zero_duration": (_mutate(_set(3, 0, 0.0)), "non-positive duration"),
    "negative_duration": (_mutate(_set(0, 0, -0.0333)), "non-positive duration"),
    "uneven_durations": (_mutate(_set(3, 0, 0.05)), "uniform"),
    "zero_root_quat": (_mutate(_set_quat(2, 4, [0.0, 0.0, 0.0, 0.0])), "quaternion"),
    "zero_joint_quat": (_mutate(_set_quat(6, 21, [0.0, 0.0, 0.0, 0.0])), "quaternion"),
    "garbage_quat": (_mutate(_set_quat(6, 39, [3.0, 1.0, 2.0, 0.5])), "quaternion"),
    "slightly_too_long_quat": (_mutate(_set_quat(6, 8, [1.05, 0.0, 0.0, 0.0])), "quaternion"),
    # finite but implausible: rejected at load time, naming the frame and the field
    "huge_root_position": (_mutate(_set(4, 1, 1e308)), "frame 4: root position x"),
    "root_teleport": (_mutate(lambda d: d["Frames"][5].__setitem__(1, d["Frames"][5][1] + 50.0)),
                      "frame 4: root velocity"),
    "huge_knee_angle": (_mutate(_set(7, 20, 100.0)), "frame 7: right_knee angle"),
    "frame_time_too_long": (_mutate(_set_durations(5.0)), "frame 0: duration 5.0"),
    "frame_time_too_short": (_mutate(_set_durations(1e-6)), "frame 0: duration 1e-06"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_clip_raises_motion_error_naming_the_file(tmp_path, model, case):
    make, fragment = MALFORMED[case]
    path = make(tmp_path)
    with pytest.raises(MotionError) as info:
        load_clip(path, model)
    message = str(info.value)
    assert "broken_clip.txt" in message
    assert fragment in message


def test_missing_file_raises_motion_error(tmp_path, model):
    with pytest.raises(MotionError, match="nowhere.txt"):
        load_clip(tmp_path / "nowhere.txt", model)
    with pytest.raises(MotionError, match="sprint"):
        load_clip("sprint", model)


def test_from_qpos_validates(model):
    with pytest.raises(MotionError):
        MotionClip.from_qpos("bad", np.zeros((1, 35)), 1 / 30, True, model)
    with pytest.raises(MotionError):
        MotionClip.from_qpos("bad", np.zeros((4, 34)), 1 / 30, True, model)
    with pytest.raises(MotionError):
        MotionClip.from_qpos("bad", np.tile(model.qpos0, (3, 1)), 0.0, True, model)
    with pytest.raises(MotionError):
        MotionClip.from_qpos("bad", np.zeros((3, 35)), 1 / 30, True, model)  # zero root quaternion
    far = np.tile(model.qpos0, (3, 1))
    far[:, 0] = 2e3
    with pytest.raises(MotionError, match="frame 0: root position x"):
        MotionClip.from_qpos("far", far, 1 / 30, True, model)
    spinning = np.tile(model.qpos0, (3, 1))
    spinning[1, 7] = 10.0  # first hinge: 300 rad/s between frames 0 and 1
    with pytest.raises(MotionError, match="frame 0: .* velocity"):
        MotionClip.from_qpos("spinning", spinning, 1 / 30, True, model)


def test_lowest_geom_height_matches_floor_contacts(model, clips):
    """The helper agrees with MuJoCo's own collision distances to the floor on penetrating frames."""
    data = mujoco.MjData(model)
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    lows = []
    for qpos in clips["run"].qpos:
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        low = motions.lowest_geom_height(model, data)
        lows.append(low)
        dists = [data.contact[i].dist for i in range(data.ncon) if floor in data.contact[i].geom]
        if low < -1e-6:
            assert min(dists) == pytest.approx(low, abs=1e-6)
        # Lifted by -low, nothing is under the floor.
        data.qpos[2] = qpos[2] - min(low, 0.0)
        mujoco.mj_forward(model, data)
        assert motions.lowest_geom_height(model, data) >= -1e-9
        assert all(data.contact[i].dist >= -1e-9 for i in range(data.ncon))
    assert min(lows) == pytest.approx(-0.068, abs=0.005)


def _lowest_geom_height_per_geom(model, data):
    """The lowest character-geom point, one geom at a time (spheres, capsules, boxes exact)."""
    lowest = np.inf
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        centre_z, rot_z, size = data.geom_xpos[g, 2], data.geom_xmat[g].reshape(3, 3)[2], model.geom_size[g]
        gtype = model.geom_type[g]
        if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
            z = centre_z - size[0]
        elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
            z = centre_z - abs(rot_z[2]) * size[1] - size[0]
        elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
            z = centre_z - np.abs(rot_z) @ size
        else:
            z = centre_z - model.geom_rbound[g]
        lowest = min(lowest, float(z))
    return lowest


def test_lowest_geom_height_table_matches_the_per_geom_formula(model):
    """The tabled, vectorised lowest point (LowestGeomHeight, the env's reset lift) = the per-geom formula."""
    d = mujoco.MjData(model)
    table = motions.LowestGeomHeight(model)
    lib = motions.MotionLibrary(["walk", "run"], model=model)
    rng = np.random.default_rng(0)
    qpos, _ = lib.sample_state(rng, 20)
    for q in qpos:
        d.qpos[:] = q
        d.qpos[3:7] = rng.normal(size=4)  # arbitrary orientations too
        d.qpos[3:7] /= np.linalg.norm(d.qpos[3:7])
        mujoco.mj_kinematics(model, d)
        assert table(d) == pytest.approx(_lowest_geom_height_per_geom(model, d), abs=1e-12)
        assert motions.lowest_geom_height(model, d) == table(d)


def test_hip_flexed_past_90_degrees_uses_the_matching_euler_solution(tmp_path, model):
    """Principal XYZ angles keep |y| <= 90 deg; a 120-degree hip flexion needs the other solution."""
    doc = _walk_doc()
    half = math.radians(120.0) / 2  # MJCF +y is DeepMimic -z, so hip_y = -120 deg is +120 deg about z
    for row in doc["Frames"]:
        row[16:20] = [math.cos(half), 0.0, 0.0, math.sin(half)]
    clip = load_clip(_write(tmp_path / "high_kick.txt", doc), model)
    adr = [model.joint(f"right_hip_{axis}").qposadr[0] for axis in "xyz"]
    np.testing.assert_allclose(clip.qpos[:, adr], np.tile([0.0, -math.radians(120.0), 0.0], (39, 1)),
                               atol=1e-9)
    assert clip.max_clamp == 0.0
