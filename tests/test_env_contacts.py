"""Fall contacts decided from geom poses (FloorContacts.of_poses) agree with MuJoCo's contact list.

The engine never reads MuJoCo's contact list on its hot path: for the shipped humanoid (a plane floor,
sphere and capsule body geoms) it repeats MuJoCo's plane-sphere test on the geom poses. These tests
hold it to the contact list, state by state, over falls and non-falls, on a flat and a tilted floor,
and check that the contact-list fallback gives the same run.
"""
import mujoco
import numpy as np
import pytest

import motions
from actors.batch import HumanoidBatch
from actors.env_config import EnvConfig


def _random_run(batch: HumanoidBatch, steps: int, seed: int = 0):
    """Yield after every control step (random actions, finished envs reset)."""
    rng = np.random.default_rng(seed)
    batch.reset_envs(np.arange(batch.num_envs))
    for _ in range(steps):
        _, terminated, truncated, _, _ = batch.step(rng.uniform(-1, 1, size=(batch.num_envs, batch.action_size)))
        yield terminated | truncated
        done = np.flatnonzero(terminated | truncated)
        if done.size:
            batch.reset_envs(done)


def _check_against_contact_list(batch: HumanoidBatch, steps: int) -> tuple[int, int]:
    contacts = no_contacts = 0
    for _ in _random_run(batch, steps):
        for i in range(batch.num_envs):
            expected = batch.floor_contacts.of_data(batch.data(i))
            assert batch.contact_fall[i] == expected, (i, expected)
            contacts += expected
            no_contacts += not expected
    return contacts, no_contacts


def test_shipped_model_uses_the_pose_test():
    batch = HumanoidBatch(EnvConfig(), 2, seed=0)
    assert batch.floor_contacts.exact_from_poses
    assert batch.floor_contacts._horizontal


def test_pose_test_equals_the_contact_list_over_falls():
    # fall_height 0 and no termination on contact: the envs roll on the floor, touching it in many ways.
    batch = HumanoidBatch(EnvConfig(fall_height=0.0, fall_on_contact=False, episode_seconds=3.0), 8, seed=3)
    contacts, no_contacts = _check_against_contact_list(batch, 150)
    assert contacts > 200 and no_contacts > 100, (contacts, no_contacts)


def test_pose_test_on_a_tilted_floor_equals_the_contact_list():
    model = motions.load_model()
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    angle = np.deg2rad(8.0)
    model.geom_quat[floor] = (np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0)  # tilted about x
    model.geom_pos[floor] = (0.0, 0.0, -0.02)
    model.geom_sameframe[floor] = 0  # the compiled floor sits in the world frame; use its own pose now
    batch = HumanoidBatch(EnvConfig(fall_height=0.0, fall_on_contact=False, episode_seconds=2.0), 6,
                          model=model, seed=4)
    assert batch.floor_contacts.exact_from_poses and not batch.floor_contacts._horizontal
    contacts, no_contacts = _check_against_contact_list(batch, 120)
    assert contacts > 50 and no_contacts > 50, (contacts, no_contacts)


def test_models_outside_the_pose_test_read_the_contact_list():
    """An ellipsoid head and hands (round, so their bounds stay valid): the pose test does not cover
    them, the engine reads contact lists instead, and a character lying on the floor still falls."""
    model = motions.load_model()
    for name in ("head", "right_hand", "left_hand"):
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        model.geom_type[g] = mujoco.mjtGeom.mjGEOM_ELLIPSOID
        model.geom_size[g] = model.geom_size[g, 0]
    batch = HumanoidBatch(EnvConfig(fall_height=0.0), 1, model=model, seed=5)
    assert not batch.floor_contacts.exact_from_poses
    qpos = batch.model.qpos0.copy()
    qpos[2] = 0.12
    qpos[3:7] = (np.cos(np.pi / 4), 0.0, -np.sin(np.pi / 4), 0.0)  # lying on its back, root above fall_height
    batch.reset_envs([0], {"qpos": qpos})
    _, terminated, _, _, unstable = batch.step(np.zeros((1, batch.action_size)))
    assert terminated[0] and not unstable[0] and batch.contact_fall[0]


@pytest.mark.parametrize("config", [EnvConfig(), EnvConfig(fall_height=0.0)], ids=["default", "contact-falls-only"])
def test_contact_list_fallback_gives_the_same_run(config):
    """The same seed with the pose test and with the contact list: identical terminations and states."""
    fast, slow = HumanoidBatch(config, 6, seed=9), HumanoidBatch(config, 6, seed=9)
    slow.floor_contacts.exact_from_poses = False
    ended = 0
    for done_fast, done_slow in zip(_random_run(fast, 80), _random_run(slow, 80)):
        np.testing.assert_array_equal(done_fast, done_slow)
        np.testing.assert_array_equal(fast.qpos, slow.qpos)
        np.testing.assert_array_equal(fast.obs, slow.obs)
        ended += int(done_fast.sum())
    assert ended >= 6
