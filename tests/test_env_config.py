"""EnvConfig: defaults, validation naming the bad field, dict round trip."""
import json
import math

import pytest

from actors.env_config import EnvConfig


def test_defaults_and_derived():
    cfg = EnvConfig()
    assert cfg.control_hz == 30 and cfg.sim_hz == 120 and cfg.substeps == 4
    assert cfg.episode_seconds == 10.0 and cfg.max_episode_steps == 300
    assert cfg.target_reached_radius == 0.5 and cfg.amp_num_frames == 2
    assert math.isclose(cfg.control_dt, 1 / 30)


def test_round_trip_through_json():
    cfg = EnvConfig(motions=("walk", "run"), sim_hz=240, target_distance=(2, 4), target_speed=1.5)
    back = EnvConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg
    assert back.motions == ("walk", "run") and back.target_distance == (2.0, 4.0)
    assert EnvConfig.from_dict({}) == EnvConfig()


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match="unknown field.*bogus"):
        EnvConfig.from_dict({"bogus": 1})


@pytest.mark.parametrize("field, value", [
    ("motions", ()),
    ("motions", ("walk", 3)),
    ("control_hz", 0),
    ("control_hz", 30.5),
    ("sim_hz", 100),            # not a multiple of 30
    ("sim_hz", 15),
    ("episode_seconds", 0.0),
    ("episode_seconds", float("nan")),
    ("default_pose_share", 1.5),
    ("fall_height", -0.1),
    ("fall_on_contact", 1),
    ("termination_grace_steps", -1),
    ("target_distance", (5.0, 1.0)),
    ("target_distance", (-1.0, 1.0)),
    ("target_distance", (1.0,)),
    ("target_angle", (0.0, float("inf"))),
    ("target_reached_radius", 0.0),
    ("target_speed", -1.0),
    ("action_scale", 0.0),
    ("pd_kp_scale", -1.0),
    ("pd_kd_scale", "x"),
    ("amp_num_frames", 0),
    ("rsi_grid_hz", 0),
    ("reset_lift_margin", -0.01),
])
def test_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=rf"EnvConfig\.{field}\b"):
        EnvConfig(**{field: value})


def test_replace_validates():
    cfg = EnvConfig()
    assert cfg.replace(sim_hz=240).substeps == 8
    with pytest.raises(ValueError, match="sim_hz"):
        cfg.replace(sim_hz=200)
